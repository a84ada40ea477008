"""Greedy decoding of a planner under the pointer's distance prior, for a grid of alpha, on validation instances.

    python benchmarks/distance_prior.py --sizes 50 100 200 500 --instances 40 --alphas 0 0.25 0.5 1 2 3

The prior reshapes the pointer logits to ``u - alpha log d`` (:class:`armait_policies.heads.PointerHead`); it has no
weights, so any alpha applies to a trained checkpoint. This is how the shipped checkpoints' alpha was chosen: on the
validation instances (``sample_instance`` seeds from 2^31 on, as the training runs' validation sets), never on the
held-out instances that ``benchmarks/learned_planner.py`` reports (seeds from 2^31 + 1000 on). Each row: the mean
greedy energy, and the mean per-instance ratio to the sweep heuristic's energy and to the planner without the prior.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch as th

from armait.evaluation import validation_instances
from armait_envs.data_collection import UavDataCollectionEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 500])
    parser.add_argument("--instances", type=int, default=40)
    parser.add_argument("--alphas", type=float, nargs="+", default=[0.0, 0.25, 0.5, 1.0, 2.0, 3.0])
    parser.add_argument("--checkpoint", default=None, help="a checkpoint for every size (default: the shipped ones)")
    parser.add_argument("--serve", type=int, default=None, help="--checkpoint's largest N above its trained size")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    from armait.checkpoints import checkpoint_for, load_planner
    from armait_envs.solvers import SweepSolver

    alphas = sorted(set(args.alphas) | {0.0})
    for n in args.sizes:
        env = UavDataCollectionEnv(n_devices=n, n_uavs=4)
        validation = validation_instances(env, args.instances)
        sweep = [SweepSolver().evaluate(env, instance, seed=0)["energy_j"] for instance in validation]
        path = Path(args.checkpoint) if args.checkpoint else checkpoint_for(n)
        print(f"\n### N = {n}, M = 4: {args.instances} validation instances; checkpoint {path.name}\n")
        print("| alpha | greedy energy (Wh) | vs sweep | vs alpha = 0 | uncollected (sum) | invalid (sum) | time (s) |")
        print("|---|---|---|---|---|---|---|")
        plain: list[float] = []
        for alpha in alphas:
            planner = load_planner(path, "greedy", n_devices=n, serve=args.serve, distance_bias=alpha)
            start = time.perf_counter()
            infos = [planner.evaluate(env, instance, seed=0) for instance in validation]
            energy = [float(info["energy_j"]) for info in infos]
            plain = plain or energy  # alpha = 0 comes first
            to_sweep = statistics.mean(e / s - 1 for e, s in zip(energy, sweep, strict=True))
            to_plain = statistics.mean(e / p - 1 for e, p in zip(energy, plain, strict=True))
            print(
                f"| {alpha:g} | {statistics.mean(energy) / 3600:.2f} | {100 * to_sweep:+.2f} % "
                f"| {100 * to_plain:+.2f} %"
                f" | {sum(int(i['uncollected']) for i in infos)} | {sum(int(i['invalid_actions']) for i in infos)}"
                f" | {time.perf_counter() - start:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
