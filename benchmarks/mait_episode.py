"""Wall time of one full greedy episode under MaitPolicy, per encoding mode (``cached``, ``uncached``, ``per_step``).

- ``--env data_collection`` (default): ``armait/UavDataCollection-v0`` at the paper's N = 500 devices, M = 4 UAVs
  with the 15-layer hybrid at attention ratio 0.3 (d = 128, 8 heads). The policy is untrained, and an untrained
  greedy policy could send every UAV home at once; to time a full route instead, the benchmark removes the depot
  from a UAV's mask while it still has a feasible device (a harness choice; the episode then runs until no UAV can
  reach another device).
- ``--env mec``: ``armait/UavMec-v0`` at N = 100 UEs, M = 4 UAVs, 60 slots with the 10-layer 0.7 hybrid.

Every mode runs the same episode (same seed). The cache of ``cached`` mode is cleared at each episode start, so
each timed episode pays its own encoder pass. The table reports the median over ``--runs`` episodes of the total
wall time (policy + env) and of the policy's share.

Usage::

    python benchmarks/mait_episode.py --runs 5 --threads 1
    python benchmarks/mait_episode.py --env mec --runs 5 --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch as th

from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv
from armait_policies import MaitPolicy

MODES = ("cached", "uncached", "per_step")
Observation = dict[str, np.ndarray]


def route_until_exhausted(obs: Observation) -> Observation:
    """Forbid the depot to a UAV while it has a feasible device, so the greedy episode is a full-length route."""
    mask = obs["action_mask"].copy()
    has_device = mask[:, 1:].any(axis=1)
    mask[has_device, 0] = 0.0
    return {**obs, "action_mask": mask}


def run_episode(
    policy: MaitPolicy, env: gym.Env, seed: int, prepare: Callable[[Observation], Observation]
) -> tuple[float, float, int]:
    """One greedy episode; returns (total seconds, policy seconds, decision steps)."""
    obs, _ = env.reset(seed=seed)
    policy.features_extractor.clear_cache()
    policy_time, steps, done = 0.0, 0, False
    start = time.perf_counter()
    while not done:
        tick = time.perf_counter()
        action, _ = policy.predict(prepare(obs), deterministic=True)
        policy_time += time.perf_counter() - tick
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        steps += 1
    return time.perf_counter() - start, policy_time, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", choices=("data_collection", "mec"), default="data_collection")
    parser.add_argument("--n-nodes", type=int, default=None, help="devices / UEs (default 500 / 100)")
    parser.add_argument("--n-uavs", type=int, default=4)
    parser.add_argument("--n-layers", type=int, default=None, help="default 15 / 10")
    parser.add_argument("--attention-ratio", type=float, default=None, help="default 0.3 / 0.7")
    parser.add_argument("--d-model", type=int, default=128)
    parser.add_argument("--runs", type=int, default=5, help="episodes per mode (the median is reported)")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    th.set_num_threads(args.threads)
    if args.env == "data_collection":
        n_nodes = args.n_nodes or 500
        env: gym.Env = UavDataCollectionEnv(n_devices=n_nodes, n_uavs=args.n_uavs)
        n_layers, ratio, static = args.n_layers or 15, args.attention_ratio or 0.3, UavDataCollectionEnv
        prepare = route_until_exhausted
    else:
        n_nodes = args.n_nodes or 100
        env = UavMecEnv(n_ues=n_nodes, n_uavs=args.n_uavs)
        n_layers, ratio, static = args.n_layers or 10, args.attention_ratio or 0.7, UavMecEnv

        def prepare(obs: Observation) -> Observation:
            return obs

    print(
        f"env={args.env} N={n_nodes} M={args.n_uavs} layers={n_layers} ratio={ratio} d={args.d_model} "
        f"threads={args.threads} runs={args.runs} torch={th.__version__}"
    )
    print(f"{'mode':>9} | {'episode s (median)':>18} | {'policy s':>8} | {'ms/step':>7} | steps")
    for mode in args.modes:
        th.manual_seed(args.seed)
        policy = MaitPolicy(
            env.observation_space,
            env.action_space,
            lambda _: 0.0,
            d_model=args.d_model,
            n_layers=n_layers,
            attention_ratio=ratio,
            encoding=mode,
            static_node_features=static.N_STATIC_NODE_FEATURES,
        )
        policy.set_training_mode(False)
        run_episode(policy, env, args.seed, prepare)  # warm-up (allocator, first-call overheads)
        totals, policy_times, steps = [], [], 0
        for _ in range(args.runs):
            total, policy_time, steps = run_episode(policy, env, args.seed, prepare)
            totals.append(total)
            policy_times.append(policy_time)
        median_policy = statistics.median(policy_times)
        print(
            f"{mode:>9} | {statistics.median(totals):18.3f} | {median_policy:8.3f} | "
            f"{1e3 * median_policy / steps:7.1f} | {steps:5d}"
        )


if __name__ == "__main__":
    main()
