"""Any fleet: the shipped learned planners at fleet sizes they were not trained with (they were trained with M = 4).

    python benchmarks/fleet.py                       # N = 100, 500, 1,000 x M = 2, 4, 8, 10, 20; 3 instances each

Per (N, M) on held-out instances (seeds from 2^31 + 1000): the shipped planner for N (greedy decoding with local-search
polish), the same decomposition with nearest-neighbour tours (``sweep-tours+ls``), and PyVRP given ``--pyvrp-s``
seconds as the reference. A fleet too small to carry the data leaves devices uncollected in every planner; the table
counts them. Writes results/fleet.json and results/fleet.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch as th

from armait.evaluation import held_out_instances
from armait_envs.data_collection import UavDataCollectionEnv

RESULTS = Path(__file__).resolve().parents[1] / "results"


def main(argv: list[str] | None = None) -> int:
    from armait.checkpoints import checkpoint_for, load_planner
    from armait_envs.solvers import LocalSearchPolish, PyVrpSolver, SweepSolver

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 500, 1000])
    parser.add_argument("--fleets", type=int, nargs="+", default=[2, 4, 8, 10, 20])
    parser.add_argument("--instances", type=int, default=3)
    parser.add_argument("--pyvrp-s", type=float, default=10.0)
    parser.add_argument("--out", type=Path, default=RESULTS / "fleet")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    rows = []
    for n in args.sizes:
        learned = load_planner(checkpoint_for(n), "greedy", n_devices=n, polish=True)
        planners = {"learned:greedy+ls": learned, "sweep-tours+ls": LocalSearchPolish(SweepSolver(per_tour=True))}
        planners["pyvrp"] = PyVrpSolver(args.pyvrp_s)
        for m in args.fleets:
            env = UavDataCollectionEnv(n_devices=n, n_uavs=m)
            instances = held_out_instances(env, args.instances)
            infos = {name: [p.evaluate(env, inst, seed=0) for inst in instances] for name, p in planners.items()}
            for name, runs in infos.items():
                gaps = [100 * (a["energy_wh"] / b["energy_wh"] - 1) for a, b in zip(runs, infos["pyvrp"], strict=True)]
                rows.append(
                    {
                        "n": n,
                        "m": m,
                        "planner": name,
                        "gap_pct": statistics.mean(gaps),
                        "energy_wh": statistics.mean(info["energy_wh"] for info in runs),
                        "routes": statistics.mean(sum(1 for r in info["routes"] if r) for info in runs),
                        "uncollected": statistics.mean(info["uncollected"] for info in runs),
                        "invalid": sum(info["invalid_actions"] for info in runs),
                        "time_s": statistics.mean(info["solve_time_s"] for info in runs),
                    }
                )
                print(json.dumps(rows[-1]), flush=True)
    lines = [
        f"Held-out instances ({args.instances} per row), gap of the energy to PyVRP {args.pyvrp_s:g} s on the same "
        "instance (with uncollected devices, energies are not comparable: see the uncollected column).",
        "",
        "| N | M | planner | gap (%) | energy (Wh) | routes | uncollected | invalid actions | time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['n']} | {r['m']} | {r['planner']} | {r['gap_pct']:+.2f} | {r['energy_wh']:.2f} | {r['routes']:.1f} | "
        f"{r['uncollected']:.1f} | {r['invalid']} | {r['time_s']:.2f} |"
        for r in rows
    ]
    args.out.with_suffix(".json").write_text(
        json.dumps({"config": vars(args) | {"out": args.out.name}, "rows": rows}, indent=1) + "\n"
    )
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
