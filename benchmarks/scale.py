"""Time to quality at scale: the learned planner against PyVRP given a ladder of time limits, on held-out instances.

    python benchmarks/scale.py                  # N = 500, 1,000, 2,000, 5,000 (M = 4, 10, 20, 50); resumable
    python benchmarks/scale.py --quick          # one instance per size, a short ladder: a smoke run

Per instance (seeds from 2^31 + 1000, never seen in training) it runs:

- PyVRP at every limit of ``--ladder`` (the longest is the reference each gap is measured against);
- the shipped learned planner at each ``--searches`` setting, raw and polished (``+ls``), and PyVRP given exactly the
  polished planner's wall time on that instance (``pyvrp@same``: the equal-time comparison);
- ablations: ``sweep-tours+ls`` (the learned planner's own decomposition and polish with nearest-neighbour tours
  instead of the policy: what learning adds), ``sweep+ls`` (one sector per UAV), and at N <= ``--whole-up-to`` the
  policy on the whole instance (``learned-whole``: what the decomposition adds).

Every plan is scored by the env. Writes results/scale.json (every run's energy, wall time, routes, uncollected),
results/scale.md and results/scale.png (energy gap against wall time per instance). Torch and PyVRP run on one thread
each; run it on an otherwise idle machine, or with at most one other single-threaded job, as docs/scale.md records.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch as th

from armait.evaluation import HELD_OUT_SEED, plan_figures
from envs.data_collection import UavDataCollectionEnv

RESULTS = Path(__file__).resolve().parents[1] / "results"
#: N -> (M, held-out instances) of the full run.
SIZES = {500: (4, 4), 1000: (10, 4), 2000: (20, 3), 5000: (50, 2)}
LADDER = (1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 120.0)


def methods(n: int, args: argparse.Namespace) -> dict[str, Any]:
    """The planners of one size, by name (PyVRP's ladder and the equal-time runs are added per instance)."""
    from armait.checkpoints import checkpoint_for, load_planner
    from envs.solvers import LocalSearchPolish, SweepSolver

    path = checkpoint_for(n)
    out: dict[str, Any] = {}
    for search in args.searches:
        out[f"learned:{search}"] = load_planner(path, search, n_devices=n)
        out[f"learned:{search}+ls"] = load_planner(path, search, n_devices=n, polish=True)
    if n <= args.whole_up_to:
        out["learned-whole:greedy"] = load_planner(path, "greedy", n_devices=n, serve=n)
        out["learned-whole:greedy+ls"] = load_planner(path, "greedy", n_devices=n, serve=n, polish=True)
    out["sweep-tours"] = SweepSolver(per_tour=True)
    out["sweep-tours+ls"] = LocalSearchPolish(SweepSolver(per_tour=True))
    out["sweep+ls"] = LocalSearchPolish(SweepSolver())
    return out


def run_instance(
    n: int, m: int, k: int, done: dict[str, Any], planners: dict[str, Any], args: argparse.Namespace, save
) -> None:
    """Fill ``done`` (method -> figures) for held-out instance ``k`` of size ``n``, saving after each method."""
    from envs.solvers import PyVrpSolver

    env = UavDataCollectionEnv(n_devices=n, n_uavs=m)
    instance = env.sample_instance(seed=HELD_OUT_SEED + k)
    for limit in args.ladder:
        if f"pyvrp@{limit:g}s" not in done:
            done[f"pyvrp@{limit:g}s"] = {
                **plan_figures(PyVrpSolver(limit).evaluate(env, instance, seed=0)),
                "limit_s": limit,
            }
            save()
    # PyVRP's time beyond its limit (building the problem, reading the result), from its shortest run: the equal-time
    # runs take it off their limit so that their wall time matches the learned planner's.
    shortest = done[f"pyvrp@{min(args.ladder):g}s"]
    overhead = max(0.0, shortest["solve_time_s"] - shortest["limit_s"])
    for name, planner in planners.items():
        if name not in done:
            done[name] = plan_figures(planner.evaluate(env, instance, seed=0))
            save()
        if name.startswith("learned:") and name.endswith("+ls") and f"pyvrp@same:{name}" not in done:
            limit = max(0.05, done[name]["solve_time_s"] - overhead)
            same = PyVrpSolver(limit).evaluate(env, instance, seed=0)
            done[f"pyvrp@same:{name}"] = {**plan_figures(same), "limit_s": limit}
            save()


def warm_up() -> None:
    """One small plan first, so torch's one-time set-up is not charged to the first timed instance."""
    from armait.checkpoints import checkpoint_for, load_planner

    env = UavDataCollectionEnv(n_devices=300, n_uavs=4)
    load_planner(checkpoint_for(300), "augment", n_devices=300).evaluate(env, env.sample_instance(seed=1))


def summary(state: dict[str, Any]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per (N, method): mean gap to the reference PyVRP run, mean time, routes, uncollected; and the equal-time rows."""
    reference = f"pyvrp@{max(state['config']['ladder']):g}s"
    rows, equal = [], []
    for n_text, runs in state["runs"].items():
        complete = [run for run in runs if reference in run]
        if not complete:
            continue
        names = [name for name in complete[0] if not name.startswith("pyvrp@same:")]
        for name in names:
            have = [run for run in complete if name in run]
            gaps = [100.0 * (run[name]["energy_wh"] / run[reference]["energy_wh"] - 1.0) for run in have]
            rows.append(
                {
                    "n": int(n_text),
                    "method": name,
                    "instances": len(have),
                    "gap_pct": statistics.mean(gaps),
                    "energy_wh": statistics.mean(run[name]["energy_wh"] for run in have),
                    "time_s": statistics.mean(run[name]["solve_time_s"] for run in have),
                    "routes": statistics.mean(run[name]["n_routes"] for run in have),
                    "uncollected": sum(run[name]["uncollected"] for run in have),
                }
            )
        for name in [name for name in names if name.startswith("learned:") and name.endswith("+ls")]:
            pairs = [(run[name], run[f"pyvrp@same:{name}"]) for run in complete if f"pyvrp@same:{name}" in run]
            equal.append(
                {
                    "n": int(n_text),
                    "method": name,
                    "instances": len(pairs),
                    "time_s": statistics.mean(a["solve_time_s"] for a, _ in pairs),
                    "pyvrp_time_s": statistics.mean(b["solve_time_s"] for _, b in pairs),
                    "learned_wh": statistics.mean(a["energy_wh"] for a, _ in pairs),
                    "pyvrp_wh": statistics.mean(b["energy_wh"] for _, b in pairs),
                    "wins": sum(a["energy_wh"] < b["energy_wh"] for a, b in pairs),
                    "uncollected": sum(a["uncollected"] for a, _ in pairs),
                }
            )
    return rows, equal


def markdown(state: dict[str, Any]) -> str:
    rows, equal = summary(state)
    reference = f"PyVRP {max(state['config']['ladder']):g} s"
    lines = [
        "# Time to quality at scale (benchmarks/scale.py)",
        "",
        f"Held-out instances (seeds from 2^31 + 1000), gaps to {reference} on the same instance, every plan scored by "
        "the env. `learned:S` is the shipped planner with search S (sectors of one tour each above N = 200), `+ls` "
        "its polish by PyVRP's local search; `pyvrp@same` is PyVRP given the polished planner's own wall time.",
        "",
        "## Equal time: the polished learned planner against PyVRP given its wall time",
        "",
        "| N | M | planner | instances | learned time (s) | PyVRP time (s) | learned (Wh) | PyVRP same time (Wh) | "
        "learned lower on | uncollected |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    fleets = state["config"]["fleets"]
    for row in equal:
        lines.append(
            f"| {row['n']} | {fleets[str(row['n'])]} | {row['method']} | {row['instances']} | {row['time_s']:.2f} | "
            f"{row['pyvrp_time_s']:.2f} | {row['learned_wh']:.2f} | {row['pyvrp_wh']:.2f} | "
            f"{row['wins']} of {row['instances']} | "
            f"{row['uncollected']} |"
        )
    lines += [
        "",
        "## Every method",
        "",
        "| N | M | method | instances | gap (%) | energy (Wh) | time (s) | routes | uncollected |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['n']} | {fleets[str(row['n'])]} | {row['method']} | {row['instances']} | {row['gap_pct']:+.2f} | "
            f"{row['energy_wh']:.2f} | {row['time_s']:.2f} | {row['routes']:.1f} | {row['uncollected']} |"
        )
    return "\n".join(lines) + "\n"


def plot(state: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, _ = summary(state)
    sizes = sorted({row["n"] for row in rows})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.6), squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        own = [row for row in rows if row["n"] == n]
        ladder = sorted((row for row in own if row["method"].startswith("pyvrp@")), key=lambda row: row["time_s"])
        ax.plot([r["time_s"] for r in ladder], [r["gap_pct"] for r in ladder], "o-", color="black", label="PyVRP")
        styles = {"learned:": ("tab:red", "s"), "learned-whole:": ("tab:orange", "^"), "sweep": ("tab:blue", "D")}
        for row in own:
            for prefix, (color, marker) in styles.items():
                if row["method"].startswith(prefix):
                    filled = row["method"].endswith("+ls")
                    ax.scatter(
                        row["time_s"],
                        row["gap_pct"],
                        color=color if filled else "none",
                        edgecolors=color,
                        marker=marker,
                        s=40,
                        zorder=3,
                    )
                    ax.annotate(
                        row["method"],
                        (row["time_s"], row["gap_pct"]),
                        fontsize=6,
                        xytext=(3, 3),
                        textcoords="offset points",
                    )
        ax.set_xscale("log")
        ax.set_ylim(min(-1.0, min(r["gap_pct"] for r in own) - 0.5), min(20.0, max(r["gap_pct"] for r in own) + 1))
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_title(f"N = {n}, M = {state['config']['fleets'][str(n)]}")
        ax.set_xlabel("wall time per instance (s)")
        ax.set_ylabel(f"energy gap to PyVRP {max(state['config']['ladder']):g} s (%)")
    axes[0][0].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one instance per size, ladder 1, 2, 5 s")
    parser.add_argument("--sizes", type=int, nargs="+", default=sorted(SIZES), choices=sorted(SIZES))
    parser.add_argument("--searches", nargs="+", default=["greedy", "augment"])
    parser.add_argument("--ladder", type=float, nargs="+", default=list(LADDER), help="PyVRP time limits (s)")
    parser.add_argument("--whole-up-to", type=int, default=1000, help="largest N of the learned-whole ablation")
    parser.add_argument("--out", type=Path, default=RESULTS / "scale")
    args = parser.parse_args(argv)
    if args.quick:
        args.ladder = [1.0, 2.0, 5.0]
        args.out = args.out.with_name(args.out.name + "-quick")
    counts = {n: 1 if args.quick else SIZES[n][1] for n in args.sizes}
    config = {
        "ladder": args.ladder,
        "searches": args.searches,
        "counts": {str(n): c for n, c in counts.items()},
        "fleets": {str(n): SIZES[n][0] for n in args.sizes},
        "whole_up_to": args.whole_up_to,
    }
    json_path = args.out.with_suffix(".json")
    state = json.loads(json_path.read_text()) if json_path.is_file() else {"config": config, "runs": {}}
    if state["config"] != config:
        parser.error(f"{json_path} holds a run of another configuration; remove it or pass the same arguments")
    th.set_num_threads(1)
    warm_up()

    def save() -> None:
        from armait.outputs import write_json

        write_json(json_path, state)

    for n in args.sizes:
        runs = state["runs"].setdefault(str(n), [])
        planners = methods(n, args)
        for k in range(counts[n]):
            if k == len(runs):
                runs.append({})
            start = time.perf_counter()
            run_instance(n, SIZES[n][0], k, runs[k], planners, args, save)
            print(f"N = {n}, instance {k}: {time.perf_counter() - start:.0f} s", flush=True)
    args.out.with_suffix(".md").write_text(markdown(state))
    plot(state, args.out.with_suffix(".png"))
    print(markdown(state))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
