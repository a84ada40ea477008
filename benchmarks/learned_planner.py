"""The learned planner against PyVRP and the classical heuristics on held-out Case 2 instances.

    python benchmarks/learned_planner.py --sizes 50 100 500 --instances 20 --pyvrp-s 30
    python benchmarks/learned_planner.py --sizes 50 100 500 --searches      # the classical rows only
    python benchmarks/learned_planner.py --references-only --sizes 50      # only compute / cache PyVRP

Held-out instances are ``sample_instance(seed)`` with seeds from 2^31 + 1000 on: the training rounds draw seeds below
2^31 - 1 and the runs' validation sets use 2^31 .. 2^31 + 99, so none of these was seen in training. PyVRP's
energies and route lengths are cached in ``benchmarks/results/pyvrp_N<n>_<s>s.json`` (computing them is most of the
cost). Every plan is scored by the env. Reported: mean gap of energy and of route length (total horizontal length)
to PyVRP, uncollected devices, invalid actions and solve time per instance, for the heuristics (savings, nearest
neighbour, the four-tour greedy, sweep) and the learned planner's greedy decoding and each search.
``--polish`` adds rows polished by PyVRP's local search (``+ls``): the heuristics' plans, and the learned planner's
cheapest few candidates, so the learned starts are compared with the heuristic starts under the same polishing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from armait.evaluation import held_out_instances, plan_figures, pyvrp_references
from armait_envs.data_collection import UavDataCollectionEnv

RESULTS = Path(__file__).resolve().parent / "results"
SEARCHES = ("greedy", "sample", "augment", "augment-sample")


def instances(n: int, count: int) -> list[dict[str, np.ndarray]]:
    env = UavDataCollectionEnv(n_devices=n, n_uavs=4)
    return held_out_instances(env, count)


def row(name: str, runs: list[dict[str, Any]], refs: list[dict[str, Any]]) -> str:
    energy = statistics.mean(r["energy_wh"] / ref["energy_wh"] - 1 for r, ref in zip(runs, refs, strict=True))
    length = statistics.mean(r["route_length_m"] / ref["route_length_m"] - 1 for r, ref in zip(runs, refs, strict=True))
    mean_wh = statistics.mean(r["energy_wh"] for r in runs)
    return (
        f"| {name} | {100 * energy:+.2f} % | {100 * length:+.2f} % | {mean_wh:.2f}"
        f" | {statistics.mean(r['n_routes'] for r in runs):.2f} | {sum(r['uncollected'] for r in runs)} | "
        f"{sum(r['invalid_actions'] for r in runs)} | {statistics.median(r['solve_time_s'] for r in runs):.2f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 500])
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--pyvrp-s", type=float, default=30.0)
    parser.add_argument("--searches", nargs="*", default=list(SEARCHES), help="none: the classical rows only")
    parser.add_argument("--checkpoint", default=None, help="a checkpoint for every size (default: the shipped ones)")
    parser.add_argument(
        "--serve", type=int, default=None, help="--checkpoint's largest N when above its trained size (default: none)"
    )
    parser.add_argument(
        "--distance-bias", type=float, default=None, help="alpha of the distance prior (default: the checkpoint's)"
    )
    parser.add_argument("--references-only", action="store_true")
    parser.add_argument("--polish", action="store_true", help="add local-search polished (+ls) rows")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    from armait.checkpoints import checkpoint_for, load_planner
    from armait_envs.solvers import GreedySolver, LocalSearchPolish, NearestSolver, SavingsSolver, SweepSolver

    for n in args.sizes:
        refs = pyvrp_references(n, args.instances, args.pyvrp_s, RESULTS)
        if args.references_only:
            continue
        env = UavDataCollectionEnv(n_devices=n, n_uavs=4)
        held_out = instances(n, args.instances)
        path = Path(args.checkpoint) if args.checkpoint else checkpoint_for(n)
        print(
            f"\n### N = {n}, M = 4: {args.instances} held-out instances, PyVRP {args.pyvrp_s:g} s; "
            f"checkpoint {path.name}"
        )
        print(
            f"PyVRP: {statistics.mean(r['energy_wh'] for r in refs):.2f} Wh, "
            f"{statistics.mean(r['n_routes'] for r in refs):.2f} routes\n"
        )
        print(
            "| planner | energy gap | length gap | energy (Wh) | routes | uncollected (sum) | invalid (sum) "
            "| time (s, median) |"
        )
        print("|---|---|---|---|---|---|---|---|")
        rows: list[tuple[str, object]] = [
            ("savings (Clarke-Wright)", SavingsSolver()),
            ("nearest neighbour, one tour at a time", NearestSolver()),
            ("greedy4, four interleaved tours", GreedySolver()),
            ("sweep", SweepSolver()),
        ]
        classical = list(rows)
        for search in args.searches:
            planner = load_planner(path, search, n_devices=n, serve=args.serve, distance_bias=args.distance_bias)
            label = f"learned, {search}" + (f" ({planner.n_samples} samples)" if "sample" in search else "")
            rows.append((label + (f", {planner.n_starts} starts" if planner.n_starts > 1 else ""), planner))
        if args.polish:
            rows += [(f"{label} +ls", LocalSearchPolish(solver)) for label, solver in classical]
            for search in args.searches:
                planner = load_planner(
                    path, search, n_devices=n, polish=True, serve=args.serve, distance_bias=args.distance_bias
                )
                rows.append((f"learned, {search} +ls (best {planner.polish} polished)", planner))
        for label, solver in rows:
            start = time.perf_counter()
            runs = [plan_figures(solver.evaluate(env, inst, seed=0)) for inst in held_out]
            print(row(label, runs, refs) + f" <!-- {time.perf_counter() - start:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
