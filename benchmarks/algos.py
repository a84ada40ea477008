"""T-GRPO against SB3's PPO and A2C at equal env steps: final return, wall time per env step, memory.

Every (env, algorithm, seed) run is a fresh process, so its peak resident memory is its own; runs go one after
another with one torch thread each (the ratios are meant to be compared within one invocation).

    .venv/bin/python benchmarks/algos.py            # 5 seeds, CartPole-v1 and Pendulum-v1, 100k steps each
    .venv/bin/python benchmarks/algos.py --quick    # 2 seeds, 10k steps: a smoke run

``ppo_matched`` is PPO with T-GRPO's optimisation settings (learning rate, epochs, minibatch, clip range, network,
n_envs): the wall-time ratio against it isolates the cost of the critic. ``ppo`` and ``a2c`` use rl-zoo3-style tuned
hyperparameters (without state-dependent exploration and normalisation, to keep the runs comparable).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from armait.outputs import write_json

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TGRPO_SETTINGS: dict[str, dict[str, Any]] = {
    "CartPole-v1": dict(
        n_envs=8, group_size=4, n_steps=500, learning_rate=3e-4, n_epochs=10, batch_size=256, clip_range=0.2,
        kl_coef=0.2, gamma=0.99,
    ),
    # Pendulum: a fixed 200-step episode where per-step rewards matter: process supervision, large learning rate.
    "Pendulum-v1": dict(
        n_envs=16, group_size=8, n_steps=200, learning_rate=3e-3, n_epochs=10, batch_size=256, clip_range=0.2,
        kl_coef=0.0, gamma=0.99, process=True,
    ),
}  # fmt: skip

BASELINE_SETTINGS: dict[str, dict[str, dict[str, Any]]] = {
    "CartPole-v1": {
        "ppo": dict(
            n_envs=8, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20, learning_rate=1e-3,
            clip_range=0.2,
        ),
        "a2c": dict(n_envs=8, ent_coef=0.0),
    },
    "Pendulum-v1": {
        "ppo": dict(
            n_envs=4, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10, learning_rate=1e-3, clip_range=0.2,
        ),
        "a2c": dict(
            n_envs=8, n_steps=8, gae_lambda=0.9, gamma=0.9, learning_rate=7e-4, use_rms_prop=False,
        ),
    },
}  # fmt: skip


def settings(env_id: str, algo: str) -> dict[str, Any]:
    """Constructor keyword arguments (plus ``n_envs``) of one algorithm on one env."""
    if algo == "tgrpo":
        return dict(TGRPO_SETTINGS[env_id])
    if algo == "ppo_matched":
        tgrpo = TGRPO_SETTINGS[env_id]
        return dict(
            n_envs=tgrpo["n_envs"], n_steps=256, learning_rate=tgrpo["learning_rate"], n_epochs=tgrpo["n_epochs"],
            batch_size=tgrpo["batch_size"], clip_range=tgrpo["clip_range"], gamma=tgrpo["gamma"],
        )  # fmt: skip
    return dict(BASELINE_SETTINGS[env_id][algo])


def _model_bytes(model: Any) -> int:
    """Bytes of the trainable parameters and the optimizer state (what the critic adds to)."""
    import torch as th

    total = sum(p.numel() * p.element_size() for p in model.policy.parameters())
    for state in model.policy.optimizer.state.values():
        total += sum(v.numel() * v.element_size() for v in state.values() if isinstance(v, th.Tensor))
    return total


def run_one(env_id: str, algo: str, seed: int, total_steps: int, eval_episodes: int) -> dict[str, Any]:
    """Train one model and evaluate it (deterministic actions) on a separately seeded env."""
    import torch as th
    from stable_baselines3 import A2C, PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_tgrpo import TGRPO

    th.set_num_threads(1)
    kwargs = settings(env_id, algo)
    n_envs = kwargs.pop("n_envs")
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    algo_class = {"tgrpo": TGRPO, "ppo": PPO, "ppo_matched": PPO, "a2c": A2C}[algo]
    model = algo_class("MlpPolicy", env, seed=seed, policy_kwargs=dict(net_arch=[64, 64]), **kwargs)
    start = time.perf_counter()
    model.learn(total_steps)
    wall = time.perf_counter() - start
    eval_env = make_vec_env(env_id, n_envs=1, seed=10_000 + seed)
    mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=eval_episodes, deterministic=True)
    return dict(
        env=env_id, algo=algo, seed=seed, steps=int(model.num_timesteps), wall_s=wall,
        us_per_step=1e6 * wall / model.num_timesteps, final_return=float(mean_return),
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, model_kb=_model_bytes(model) / 1024,
    )  # fmt: skip


def _run_in_fresh_process(args: tuple) -> dict[str, Any]:
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(run_one, args)


def summarise(results: list[dict[str, Any]]) -> str:
    """A markdown table: mean and std over seeds, and the wall time per step relative to PPO."""
    lines = [
        "| env | algo | seeds | steps | final return (mean +- std) | us / env step (median) | vs ppo | vs ppo_matched "
        "| peak RSS MB | params+optim KB |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    keyed: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in results:
        keyed.setdefault((row["env"], row["algo"]), []).append(row)
    for (env_id, algo), rows in keyed.items():
        returns = [r["final_return"] for r in rows]
        per_step = statistics.median(r["us_per_step"] for r in rows)
        ratios = []
        for reference in ("ppo", "ppo_matched"):
            ref_rows = keyed.get((env_id, reference))
            ref = statistics.median(r["us_per_step"] for r in ref_rows) if ref_rows else None
            ratios.append(f"{per_step / ref:.2f}" if ref else "-")
        std = statistics.stdev(returns) if len(returns) > 1 else 0.0
        lines.append(
            f"| {env_id} | {algo} | {len(rows)} | {statistics.mean(r['steps'] for r in rows):.0f} "
            f"| {statistics.mean(returns):.1f} +- {std:.1f} | {per_step:.0f} | {ratios[0]} | {ratios[1]} "
            f"| {max(r['peak_rss_mb'] for r in rows):.0f} | {statistics.mean(r['model_kb'] for r in rows):.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="2 seeds, 10k steps and 5 eval episodes per run (overrides --seeds, --steps, --eval-episodes)",
    )
    parser.add_argument("--seeds", type=int, default=5, help="seeds per (env, algorithm)")
    parser.add_argument("--steps", type=int, default=100_000, help="env steps per run")
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "Pendulum-v1"], choices=sorted(TGRPO_SETTINGS))
    parser.add_argument("--algos", nargs="+", default=["tgrpo", "ppo", "ppo_matched", "a2c"])
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None, help="write the raw results as JSON")
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.steps, args.eval_episodes = 2, 10_000, 5
    for name in ("seeds", "steps", "eval_episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    results = []
    for env_id in args.envs:
        for seed in range(args.seeds):
            for algo in args.algos:  # interleaved, so a load change on the machine hits every algorithm alike
                row = _run_in_fresh_process((env_id, algo, seed, args.steps, args.eval_episodes))
                print(json.dumps(row), flush=True)
                results.append(row)
    print(summarise(results))
    if args.out is not None:
        write_json(args.out, results)


if __name__ == "__main__":
    main()
