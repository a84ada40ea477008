"""Sequential vs parallel construction at equal wall time: T-GRPO + the CPU MAIT on Case 2, N = 50, M = 4.

    python benchmarks/construction_modes.py --minutes 5

- ``sequential``: the learned planner's recipe (``armait.recipes.RECIPES["dc50"]``): one UAV flies its whole route,
  then the next (``Discrete``), 4 groups of G = 50 with POMO starts in the batched env.
- ``parallel``: the paper's ``MultiDiscrete`` formulation (every UAV picks a stop each step) in a ``DummyVecEnv`` of
  8 groups of G = 8 (no forced starts: the first action is a joint one), the same policy and update settings.

Each trains for ``--minutes`` of wall time; then its greedy plans on the 10 validation instances of
:func:`armait.training.validation_instances` are priced by the env against PyVRP (``--pyvrp-s``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback


class WallClock(BaseCallback):
    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.deadline = time.perf_counter() + seconds

    def _on_step(self) -> bool:
        return time.perf_counter() < self.deadline


def greedy_energy(model, env_kwargs, instance, construction: str) -> float:
    from armait_envs.data_collection import UavDataCollectionEnv

    env = UavDataCollectionEnv(construction=construction, **env_kwargs)
    obs, _ = env.reset(options={"instance": instance})
    done, info = False, {}
    while not done:
        obs, _, done, _, info = env.step(model.predict(obs, deterministic=True)[0])
    return float(info["energy_j"] + info["penalty_j"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--pyvrp-s", type=float, default=2.0)
    parser.add_argument("--modes", nargs="+", default=["sequential", "parallel"])
    args = parser.parse_args()
    th.set_num_threads(1)
    from stable_baselines3.common.env_util import make_vec_env

    from armait.recipes import get_recipe
    from armait.scenarios.data_collection import reference_energies
    from armait.training import validation_instances
    from armait_envs.batched import DataCollectionVecEnv
    from armait_envs.data_collection import UavDataCollectionEnv
    from sb3_tgrpo import TGRPO

    recipe = get_recipe("dc50")
    held_out = validation_instances(recipe)
    refs = reference_energies(recipe, held_out, args.pyvrp_s)
    for mode in args.modes:
        arguments = recipe.tgrpo_arguments()
        if mode == "sequential":
            env = DataCollectionVecEnv(recipe.group_size * recipe.n_groups, **recipe.env_kwargs)
            env.seed(0)
        else:
            arguments.update(group_size=8, distinct_first_actions=False, n_steps=recipe.n_devices + 2)
            env = make_vec_env(
                UavDataCollectionEnv, n_envs=64, seed=0, env_kwargs=dict(construction="parallel", **recipe.env_kwargs)
            )
        model = TGRPO("MaitPolicy", env, seed=0, device="cpu", policy_kwargs=recipe.policy_kwargs, **arguments)
        start = time.perf_counter()
        model.learn(10**9, callback=WallClock(60 * args.minutes))
        wall = time.perf_counter() - start
        energies = [greedy_energy(model, recipe.env_kwargs, instance, mode) for instance in held_out]
        gaps = [energy / ref - 1 for energy, ref in zip(energies, refs, strict=True)]
        print(
            f"| {mode} | {wall / 60:.1f} | {model.num_timesteps:,} | {100 * statistics.mean(gaps):+.1f} % | "
            f"{100 * float(np.median(gaps)):+.1f} % |",
            flush=True,
        )


if __name__ == "__main__":
    main()
