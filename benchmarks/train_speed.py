"""Env steps per second of T-GRPO + MAIT ``learn`` (rollout + update, wall time) on the data-collection env.

    python benchmarks/train_speed.py                 # N = 50 and 100, M = 4, 3 repeats each
    python benchmarks/train_speed.py --quick         # N = 50 only, fewer steps

Two settings side by side in one run, each timed over whole rounds after a warm-up round:

- ``old``: the demo's rl-zoo settings before the learned-planner work: the paper's parallel MultiDiscrete env in a
  ``DummyVecEnv`` of 8 envs (one group of G = 8, so one instance per update), the planner's 10-layer / 0.7 MAIT with
  the per-row decoder, 4 epochs of 256-sample minibatches.
- ``default``: the shipped recipe (:mod:`armait.recipes`): sequential construction in the batched
  ``DataCollectionVecEnv`` (4 groups of G = 50, POMO starts), the CPU-sized MAIT (3 attention layers, one
  decoder layer with per-instance keys), one epoch on the whole round.

Steps are SB3's count (every sub-env step of a round). Reported: the median of the repeats and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import torch as th


def old_model(n_devices: int, seed: int) -> Any:
    from stable_baselines3.common.env_util import make_vec_env

    from envs.data_collection import UavDataCollectionEnv
    from sb3_tgrpo import TGRPO

    env = make_vec_env(
        UavDataCollectionEnv,
        n_envs=8,
        seed=seed,
        env_kwargs=dict(n_devices=n_devices, n_uavs=4, construction="parallel"),
    )
    policy_kwargs = dict(n_layers=10, attention_ratio=0.7, d_model=128, n_heads=8, static_node_features=3)
    return TGRPO(
        "MaitPolicy",
        env,
        group_size=8,
        n_steps=n_devices + 5,
        batch_size=256,
        n_epochs=4,
        learning_rate=1e-4,
        gamma=1.0,
        kl_coef=0.04,
        policy_kwargs=policy_kwargs,
        seed=seed,
        device="cpu",
    )


def default_model(n_devices: int, seed: int) -> Any:
    from armait.recipes import Recipe
    from envs.batched import DataCollectionVecEnv
    from sb3_tgrpo import TGRPO

    recipe = Recipe("bench", {"n_devices": n_devices, "n_uavs": 4})
    env = DataCollectionVecEnv(recipe.group_size * recipe.n_groups, **recipe.env_kwargs)
    env.seed(seed)
    return TGRPO(
        "MaitPolicy", env, seed=seed, device="cpu", policy_kwargs=recipe.policy_kwargs, **recipe.tgrpo_arguments()
    )


def steps_per_second(model: Any, rounds: int) -> float:
    """Wall-time env steps/s of ``rounds`` rounds of ``learn`` after one warm-up round."""
    round_steps = model.n_envs * model.n_steps  # an upper bound: learn() stops after the round that passes it
    model.learn(1)
    start_steps = model.num_timesteps
    start = time.perf_counter()
    model.learn(rounds * round_steps - round_steps // 2, reset_num_timesteps=False)
    return (model.num_timesteps - start_steps) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    sizes = [50] if args.quick else [50, 100]
    print(f"torch {th.__version__}, {args.threads} thread(s), median of {args.repeats} repeats")
    print("| N | old (steps/s) | default (steps/s) | ratio |\n|---|---|---|---|")
    for n in sizes:
        old = [steps_per_second(old_model(n, seed), 2 if args.quick else 3) for seed in range(args.repeats)]
        new = [steps_per_second(default_model(n, seed), 1 if args.quick else 2) for seed in range(args.repeats)]
        old_m, new_m = statistics.median(old), statistics.median(new)
        print(f"| {n} | {old_m:,.0f} | {new_m:,.0f} | {new_m / old_m:.1f}x |", flush=True)


if __name__ == "__main__":
    main()
