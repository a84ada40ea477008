"""Env steps per second of T-GRPO + MAIT ``learn`` (rollout + update, wall time) on the data-collection env.

    python benchmarks/train_speed.py                 # N = 50 and 100, M = 4, 3 repeats each
    python benchmarks/train_speed.py --quick         # N = 50 only, fewer steps
    python benchmarks/train_speed.py --scenario mec  # Case 1: N = 100 UEs, M = 4, 60 slots

Two settings side by side in one run, each timed over whole rounds after a warm-up round:

- ``old``: the demo's rl-zoo settings before the learned-planner work: the paper's parallel MultiDiscrete env in a
  ``DummyVecEnv`` of 8 envs (one group of G = 8, so one instance per update), the planner's 10-layer / 0.7 MAIT with
  the per-row decoder, 4 epochs of 256-sample minibatches.
- ``default``: the shipped recipe (:mod:`armait.recipes`): sequential construction in the batched
  ``DataCollectionVecEnv`` (4 groups of G = 50, POMO starts), the CPU-sized MAIT (3 attention layers, one
  decoder layer with per-instance keys), one epoch on the whole round.

With ``--scenario mec`` (Case 1, the continuous env):

- ``old``: the Table II/III path as it was before they moved onto this recipe (issue 24): T-GRPO with its rl-zoo config
  (8 ``UavMecEnv`` in a ``DummyVecEnv``, 4 epochs of 480 samples) and the budget's 4-layer MAIT, whose dynamic UE
  features are added to the stop tokens (``node_state="features"``), so the decoder re-projects every UE each step;
- ``default``: the continuous planner's recipe (``mec100-continuous``): the batched ``MecVecEnv`` of geofenced
  displacement actions, ``mait-mec-continuous`` (UE encodings once per instance, the slot's tasks as pair features),
  two epochs per round of balanced minibatches (equal instance blocks), the decoder layers through ``torch.compile``;
- ``eager``: the same with the decoder run eagerly (``compile_decoder`` off);
- ``previous``: the recipe as it was before those two (eager, uniform random minibatches), on today's env and
  decoder code.

Steps are SB3's count (every sub-env step of a round). Reported: the median of the repeats and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import torch as th

EAGER = "policy.extractor_kwargs={'node_state': 'pairs', 'compile_decoder': False}"
#: The Case 1 recipe and what it was before its compiled decoder and balanced minibatches, as ``--set`` overrides of
#: ``mec100-continuous``.
MEC_VARIANTS: dict[str, tuple[str, ...]] = {
    "default": (),
    "eager": (EAGER,),
    "previous": (EAGER, "tgrpo.balanced_batches=False"),
}


def old_model(n_devices: int, seed: int) -> Any:
    from stable_baselines3.common.env_util import make_vec_env

    from armait_envs.data_collection import UavDataCollectionEnv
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
    from armait_envs.batched import DataCollectionVecEnv
    from sb3_tgrpo import TGRPO

    recipe = Recipe("bench", {"n_devices": n_devices, "n_uavs": 4})
    env = DataCollectionVecEnv(recipe.group_size * recipe.n_groups, **recipe.env_kwargs)
    env.seed(seed)
    return TGRPO(
        "MaitPolicy", env, seed=seed, device="cpu", policy_kwargs=recipe.policy_kwargs, **recipe.tgrpo_arguments()
    )


def old_mec_model(seed: int) -> Any:
    """The Table II/III path as it was measured (its rl-zoo config and budget before issue 24), written out here
    since the experiments no longer build it."""
    from stable_baselines3.common.env_util import make_vec_env

    import armait_envs  # noqa: F401 - registers armait/UavMec-v0
    from armait_policies.architectures import load_architecture_rules
    from sb3_tgrpo import TGRPO

    env = make_vec_env("armait/UavMec-v0", n_envs=8, seed=seed, env_kwargs={"n_ues": 100, "n_uavs": 4, "n_slots": 60})
    settings = {"group_size": 4, "n_steps": 60, "batch_size": 480, "n_epochs": 4, "learning_rate": 1e-4}
    settings.update(gamma=1.0, clip_range=0.2, kl_coef=0.04)
    policy = load_architecture_rules().policy_kwargs("mait-64-4-0.7")
    return TGRPO("MaitPolicy", env, seed=seed, device="cpu", policy_kwargs=policy, **settings)


def default_mec_model(seed: int, overrides: tuple[str, ...] = ()) -> Any:
    """The ``mec100-continuous`` recipe's model, with ``--set`` style ``overrides``."""
    from armait.recipes import get_recipe
    from armait.training import CASES
    from sb3_tgrpo import TGRPO

    recipe = get_recipe("mec100-continuous").with_overrides(list(overrides))
    env = CASES[recipe.case].make_venv(recipe)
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
    parser.add_argument("--scenario", choices=("data_collection", "mec"), default="data_collection")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    if args.scenario == "mec":
        print(f"torch {th.__version__}, {args.threads} thread(s), median of {args.repeats} repeats")
        rounds = 1 if args.quick else 2
        old = [steps_per_second(old_mec_model(seed), rounds) for seed in range(args.repeats)]
        speeds = {
            name: statistics.median(
                steps_per_second(default_mec_model(seed, overrides), rounds) for seed in range(args.repeats)
            )
            for name, overrides in MEC_VARIANTS.items()
        }
        old_m = statistics.median(old)
        print("| N, M, T | old (steps/s) | " + " | ".join(f"{name} (steps/s) | / old" for name in speeds) + " |")
        print("|---|---|" + "---|---|" * len(speeds))
        cells = " | ".join(f"{speed:,.0f} | {speed / old_m:.1f}x" for speed in speeds.values())
        print(f"| 100, 4, 60 | {old_m:,.0f} | {cells} |", flush=True)
        return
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
