"""Choose between a run's checkpoints on more validation instances than its curve used, before any held-out test.

    python benchmarks/select_checkpoint.py --recipe dcsec-l6 runs/dcsec-l6/planner.pt runs/dcsec-l6/best.pt

A run's curve prices 10 validation instances per chunk, and its lowest point is partly that sample's luck. This
plans ``--instances`` further validation instances of the recipe's env (seeds from 2^31 + 100: past the curve's own,
never the held-out seeds of 2^31 + 1000 on) with every checkpoint, greedy decoding, and prints each one's mean energy
and its mean ratio to the first. Writes ``--out`` (JSON) when given.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import torch as th

from armait.evaluation import VALIDATION_SEED
from armait.outputs import write_json
from armait_envs.contract import EPISODE_ENERGY_KEY

#: The first seed of these instances: after the curve's ``n_validation`` (at most 1,000) instances' seeds.
FIRST_SEED = VALIDATION_SEED + 100


def main(argv: list[str] | None = None) -> int:
    from armait.checkpoints import load_planner
    from armait.recipes import get_recipe
    from armait.training import CASES

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", required=True, help="the recipe whose validation env the checkpoints are priced on")
    parser.add_argument("checkpoints", type=Path, nargs="+")
    parser.add_argument("--instances", type=int, default=50)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    recipe = get_recipe(args.recipe)
    env = CASES[recipe.case].validation_env(recipe)
    instances = [env.sample_instance(seed=FIRST_SEED + k) for k in range(args.instances)]
    energies = {}
    for path in args.checkpoints:
        planner = load_planner(path, "greedy", n_devices=recipe.env_kwargs["n_devices"])
        energies[str(path)] = [
            float(planner.evaluate(env, instance, seed=0)[EPISODE_ENERGY_KEY]) for instance in instances
        ]
    first = np.array(next(iter(energies.values())))
    result = {"recipe": recipe.name, "first_seed": FIRST_SEED, "instances": args.instances, "checkpoints": {}}
    for path, values in energies.items():
        ratio = np.array(values) / first - 1.0
        result["checkpoints"][path] = {
            "mean_energy_j": statistics.mean(values),
            "mean_ratio_to_first_pct": 100.0 * float(ratio.mean()),
            "lower_than_first_on": int((ratio < 0).sum()),
        }
        print(f"{path}: mean {statistics.mean(values) / 3600:.3f} Wh, {100 * ratio.mean():+.2f} % to the first")
    if args.out is not None:
        write_json(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
