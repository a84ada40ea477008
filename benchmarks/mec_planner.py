"""The learned Case 1 planners against the MEC baselines on held-out instances (issues 10 and 24).

    python benchmarks/mec_planner.py --instances 20
    python benchmarks/mec_planner.py --checkpoint runs/mec100/planner.pt --instances 10
    python benchmarks/mec_planner.py --n-ues 200          # the paper's Case 1 text: 200 UEs (trained at 100)
    python benchmarks/mec_planner.py --continuous rl=runs/mec-rl/planner.pt --continuous bc=runs/mec-bc/planner.pt

Rows: ``learned`` (the move-choice planner ``--checkpoint``, default ``mec100.pt``), the priced non-learned rows
(its one-step pricing expert, ``grid-priced``, the continuous planner's priced search over a fixed grid of 33 moves,
and ``uniform-priced``, the same search over hovering and 31 uniform random moves; :mod:`armait_envs.mec_search`),
the baselines, and per continuous checkpoint (``--continuous LABEL=PATH``, default the shipped
``mec100-continuous.pt``) its ``"priced"`` and ``"priced+grid"`` searches and its mean moves alone.
``priced, untrained`` is the same search over a freshly initialised policy of the first continuous checkpoint's
architecture (torch seed 0): what the search does without learning. A planner that cannot fly the env (more UAVs
than it was trained with, say) is a row with its refusal.

Held-out instances are ``UavMecEnv().sample_instance(seed)`` with seeds from 2^31 + 1000 on (training rounds draw
seeds below 2^31 - 1, the run's validation set 2^31 .. 2^31 + 99). Every episode is scored by the env. Reported per
planner: mean episode UE energy, its mean per-instance gap to ``greedy_move`` (negative: less energy), the same gap
to the strongest non-learned row (the lowest mean energy among the priced and classical rows, named in the header)
and the instances below it, boundary violations per episode and the decision time per episode. The figures go to
stdout (a markdown table) and to ``benchmarks/results/mec_planner_N<n_ues>.json`` (``..._M<n_uavs>.json`` when M is
not 4).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import torch as th

from armait.evaluation import held_out_instances
from armait.mec_continuous import MecContinuousPlanner, make_continuous_policy
from armait.mec_planner import MecLearnedPlanner
from armait.outputs import write_json
from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import MEC_BASELINES
from armait_envs.mec_search import ABLATION_BASELINES, PRICED_BASELINES

RESULTS = Path(__file__).resolve().parent / "results"
CHECKPOINTS = Path(__file__).resolve().parents[1] / "armait" / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINTS / "mec100.pt"
DEFAULT_CONTINUOUS = CHECKPOINTS / "mec100-continuous.pt"


def continuous_planners(entries: list[str]) -> dict[str, MecContinuousPlanner]:
    """Per ``LABEL=PATH`` entry its priced, priced+grid and mean-only planners, then the priced search over an
    untrained policy."""
    if not entries:
        entries = [f"continuous={DEFAULT_CONTINUOUS}"] if DEFAULT_CONTINUOUS.is_file() else []
    planners = {}
    for entry in entries:
        label, sep, path = entry.partition("=")
        if not sep:
            raise SystemExit(f"--continuous expects LABEL=PATH, got {entry!r}")
        planners[f"{label} (priced)"] = MecContinuousPlanner.load(path)
        planners[f"{label} (priced+grid)"] = MecContinuousPlanner.load(path, search="priced+grid")
        planners[f"{label}, mean only"] = MecContinuousPlanner.load(path, search="mean")
    if planners:
        first = next(iter(planners.values()))
        th.manual_seed(0)
        untrained = make_continuous_policy(first.env_kwargs, first.metadata["policy_kwargs"])
        planners["priced, untrained"] = MecContinuousPlanner(untrained, first.env_kwargs, first.metadata)
    return planners


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--n-ues", type=int, default=None, help="UEs per instance (default: the checkpoint's)")
    parser.add_argument("--n-uavs", type=int, default=None, help="UAVs (default: the checkpoint's)")
    parser.add_argument("--continuous", action="append", default=[], metavar="LABEL=PATH")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    learned = MecLearnedPlanner.load(args.checkpoint)
    sizes = {"n_ues": args.n_ues, "n_uavs": args.n_uavs}
    env = UavMecEnv(**{**learned.env_kwargs, **{key: value for key, value in sizes.items() if value is not None}})
    instances = held_out_instances(env, args.instances)
    planners = {"learned": learned}
    non_learned = {
        name: factory() for name, factory in {**PRICED_BASELINES, **MEC_BASELINES, **ABLATION_BASELINES}.items()
    }
    planners.update(non_learned)
    planners.update(continuous_planners(args.continuous))
    table: dict[str, dict] = {}
    runs = {}
    for name, planner in planners.items():
        refusal = planner.mismatches(env.config) if hasattr(planner, "mismatches") else []
        if refusal:
            table[name] = {"refused": "; ".join(refusal)}
            continue
        runs[name] = [planner.evaluate(env, inst, seed=0) for inst in instances]

    def energies(name: str) -> np.ndarray:
        return np.array([info["episode_energy_j"] for info in runs[name]])

    reference, static = energies("greedy_move"), np.minimum(energies("hover"), energies("kmeans_hover"))
    # Every claim is stated against the strongest row that learns nothing (issue 36).
    strongest = min(non_learned, key=lambda name: energies(name).mean())
    best = energies(strongest)
    for name, infos in runs.items():
        energy = np.array([info["episode_energy_j"] for info in infos])
        table[name] = {
            "energy_j": float(energy.mean()),
            "gap_to_greedy_move": float(np.mean(energy / reference - 1.0)),
            "instances_below_greedy_move": int((energy < reference).sum()),
            "gap_to_strongest_non_learned": float(np.mean(energy / best - 1.0)),
            "instances_below_strongest_non_learned": int((energy < best).sum()),
            "instances_below_hover_and_kmeans_hover": int((energy < static).sum()),
            "boundary_violations": statistics.mean(info["episode_boundary_violations"] for info in infos),
            "time_s": statistics.median(info["solve_time_s"] for info in infos),
        }
    print(f"{args.instances} held-out instances of {env.n_ues} UEs and {env.n_uavs} UAVs\n")
    print(
        f"| planner | energy (J) | vs greedy_move | below greedy_move | vs {strongest} | below {strongest} | "
        "below both hovers | boundary viol. | time (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, row in table.items():
        if "refused" in row:
            print(f"| {name} | refused: {row['refused']} | | | | | | | |")
            continue
        print(
            f"| {name} | {row['energy_j']:,.0f} | {100 * row['gap_to_greedy_move']:+.2f} % | "
            f"{row['instances_below_greedy_move']}/{args.instances} | "
            f"{100 * row['gap_to_strongest_non_learned']:+.2f} % | "
            f"{row['instances_below_strongest_non_learned']}/{args.instances} | "
            f"{row['instances_below_hover_and_kmeans_hover']}/{args.instances} | {row['boundary_violations']:.2f} | "
            f"{row['time_s']:.2f} |"
        )
    RESULTS.mkdir(exist_ok=True)
    payload = {
        "checkpoint": args.checkpoint.name,
        "continuous": args.continuous or [DEFAULT_CONTINUOUS.name],
        "instances": args.instances,
        "n_ues": env.n_ues,
        "n_uavs": env.n_uavs,
        "strongest_non_learned": strongest,
        "rows": table,
    }
    suffix = "" if env.n_uavs == 4 else f"_M{env.n_uavs}"
    write_json(RESULTS / f"mec_planner_N{env.n_ues}{suffix}.json", payload)


if __name__ == "__main__":
    main()
