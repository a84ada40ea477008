"""Where a large-N ``armait train-planner`` round spends its time, and what Ray rollout workers could save of it.

    python benchmarks/rollout_share.py                       # dc200-l6 and dc500, 3 rounds each after a warm-up
    python benchmarks/rollout_share.py --recipes dc500 --rounds 2

A T-GRPO round is a rollout (the batched env's steps, and the policy's forward passes that choose the actions)
followed by one update (forward and backward over the whole round). Rollout workers (``--rollout-workers K``) would
spread the rollout over K processes, each with a copy of the policy, and leave the update where it is. By Amdahl's
law their best case is ``round / (update + rollout / K)``, before the cost of shipping the policy's weights to every
worker each round and the round's observations back, which this script measures too: a Ray task that takes the
state dict and returns a round's observation tensors. Each recipe runs from untrained weights (the time of a round
does not depend on them) with the recipe's own group size, groups and horizon; torch uses every thread it is given.

Output: one row per recipe (median of the rounds): the round's wall time, its env, rollout-policy and update shares,
the Amdahl bound for K = 2 workers, and the Ray transfer time per round.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import torch as th


def timed(owner: Any, name: str, totals: dict[str, float], key: str) -> None:
    """Wrap ``owner.name`` so that its wall time adds up in ``totals[key]``."""
    inner = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            totals[key] += time.perf_counter() - start

    setattr(owner, name, wrapper)


def round_profile(recipe_name: str, rounds: int, seed: int) -> dict[str, Any]:
    """The median round of ``rounds`` (after a warm-up round) of a recipe, split into env, rollout policy and update.

    :param recipe_name: a key of :data:`armait.recipes.RECIPES`
    :param rounds: timed rounds
    :param seed: the model's seed
    """
    from armait.recipes import RECIPES
    from armait.training import CASES
    from sb3_tgrpo import TGRPO

    recipe = RECIPES[recipe_name]
    venv = CASES[recipe.case].make_venv(recipe)
    venv.seed(seed)
    model = TGRPO(
        "MaitPolicy", venv, seed=seed, device="cpu", policy_kwargs=recipe.policy_kwargs, **recipe.tgrpo_arguments()
    )
    steps = model.n_steps * venv.num_envs
    model.learn(steps)  # warm-up: allocations, the first decode
    samples = []
    for _ in range(rounds):
        totals = {"env_s": 0.0, "update_s": 0.0}
        timed(venv, "step_wait", totals, "env_s")
        timed(model, "train", totals, "update_s")
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        round_s = time.perf_counter() - start
        del venv.step_wait, model.train  # back to the class's methods
        samples.append({"round_s": round_s, **totals, "policy_s": round_s - totals["env_s"] - totals["update_s"]})
    median = {key: statistics.median(sample[key] for sample in samples) for key in samples[0]}
    observations = model.rollout_buffer.observations
    return {
        "recipe": recipe_name,
        "n_devices": recipe.env_kwargs["n_devices"],
        "steps_per_round": steps,
        **{key: round(value, 3) for key, value in median.items()},
        "weights": {key: value.detach().clone() for key, value in model.policy.state_dict().items()},
        "observations": {key: th.as_tensor(value) for key, value in observations.items()},
    }


def ray_transfer_s(weights: dict[str, th.Tensor], observations: dict[str, th.Tensor], repeats: int) -> float:
    """Median wall time of one Ray round trip: a task receives the weights and returns a round's observations (put
    in Ray's object store beforehand, as a worker would hold them after its rollout)."""
    import ray

    @ray.remote(num_cpus=1)
    def rollout_stub(state: dict[str, th.Tensor], collected: dict[str, th.Tensor]) -> dict[str, th.Tensor]:
        del state
        return collected

    held = ray.put(observations)
    ray.get(rollout_stub.remote(weights, held))  # the worker's start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        ray.get(rollout_stub.remote(weights, held))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipes", nargs="+", default=["dc200-l6", "dc500"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (this machine has 2 cores)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    import ray

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    rows = []
    for name in args.recipes:
        profile = round_profile(name, args.rounds, seed=0)
        weights, observations = profile.pop("weights"), profile.pop("observations")
        print(f"{name}: a round of {profile['round_s']:.2f} s", flush=True)
        transfer = ray_transfer_s(weights, observations, repeats=5)
        rollout = profile["env_s"] + profile["policy_s"]
        bound = profile["round_s"] / (profile["update_s"] + rollout / 2 + transfer)
        mb = sum(t.numel() * t.element_size() for t in (*weights.values(), *observations.values())) / 2**20
        rows.append({**profile, "transfer_s": round(transfer, 3), "transfer_mb": round(mb, 1), "bound_k2": bound})
    ray.shutdown()
    print("| recipe | N | steps/round | round (s) | env | rollout policy | update | Ray transfer (s, MB) | K = 2 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        shares = [f"{100 * row[key] / row['round_s']:.0f} %" for key in ("env_s", "policy_s", "update_s")]
        print(
            f"| {row['recipe']} | {row['n_devices']} | {row['steps_per_round']:,} | {row['round_s']:.2f} | "
            f"{' | '.join(shares)} | {row['transfer_s']:.3f}, {row['transfer_mb']:.1f} | {row['bound_k2']:.2f}x |"
        )
    if args.json is not None:
        from armait.outputs import write_json

        write_json(args.json, rows)


if __name__ == "__main__":
    main()
