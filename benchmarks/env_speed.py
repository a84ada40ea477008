"""Env steps per second of the armait environments (median of several runs).

    python benchmarks/env_speed.py            # both envs, N = 100 and 500
    python benchmarks/env_speed.py --quick    # fewer steps

Actions come from a pre-drawn pool (masked-random for the discrete env, uniform for the continuous env), so the
figure is the env's own cost, resets included.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import armait_envs  # noqa: F401


def masked_choice(rng: np.random.Generator) -> Callable[[dict, gym.Env], np.ndarray]:
    def act(obs: dict, env: gym.Env) -> np.ndarray:
        mask = obs["action_mask"]
        scores = rng.random(mask.shape) * mask
        scores[:, 0] *= 0.02  # rarely end a route early
        return scores.argmax(axis=1)

    return act


def uniform_choice(rng: np.random.Generator) -> Callable[[dict, gym.Env], np.ndarray]:
    def act(obs: dict, env: gym.Env) -> np.ndarray:
        space = env.action_space
        return rng.uniform(space.low, space.high).astype(space.dtype)

    return act


CASES = [
    ("armait/UavDataCollection-v0", {"n_devices": 100, "n_uavs": 4}, masked_choice),
    ("armait/UavDataCollection-v0", {"n_devices": 500, "n_uavs": 4}, masked_choice),
    ("armait/UavMec-v0", {"n_ues": 100, "n_uavs": 4}, uniform_choice),
    ("armait/UavMec-v0", {"n_ues": 200, "n_uavs": 4}, uniform_choice),
]


def steps_per_second(env_id: str, kwargs: dict, chooser, n_steps: int, seed: int) -> float:
    env = gym.make(env_id, **kwargs).unwrapped
    act = chooser(np.random.default_rng(seed))
    obs, _ = env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(n_steps):
        obs, _, terminated, truncated, _ = env.step(act(obs, env))
        if terminated or truncated:
            obs, _ = env.reset()
    return n_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    n_steps, repeats = (500, 3) if args.quick else (args.steps, args.repeats)
    print("| env | kwargs | steps/s (median) | min | max |")
    print("|---|---|---|---|---|")
    for env_id, kwargs, chooser in CASES:
        runs = [steps_per_second(env_id, kwargs, chooser, n_steps, seed) for seed in range(repeats)]
        print(f"| {env_id} | {kwargs} | {statistics.median(runs):,.0f} | {min(runs):,.0f} | {max(runs):,.0f} |")


if __name__ == "__main__":
    main()
