"""Time to quality at scale: the learned planner against PyVRP given a ladder of time limits, on held-out instances.

    python benchmarks/scale.py                  # N = 100, 500, 1,000, 2,000, 5,000 (M = 4, 4, 10, 20, 50); resumable
    python benchmarks/scale.py --quick          # one instance per size, a short ladder: a smoke run

Per instance (seeds from 2^31 + 1000, never seen in training) it runs:

- PyVRP at every limit of ``--ladder`` (the longest is the reference each gap is measured against);
- the shipped learned planner at each ``--searches`` setting, raw and polished (``+ls``), with ``--sectors`` also with
  a sector-trained policy building the sectors' tours (``learned-sectors:S``); cold PyVRP given exactly each polished
  planner's wall time on that instance (``pyvrp@same``) and PyVRP warm-started from the better of savings and
  sweep-tours within that wall time, construction included (``pyvrp-warm@same``): the equal-time comparisons;
- the anytime planner ``learned+pyvrp`` (the polished learned plan, then PyVRP from it) and ``pyvrp-warm``, each with
  a whole budget of T seconds for every T of ``--anytime``;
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
from armait_envs.data_collection import UavDataCollectionEnv

RESULTS = Path(__file__).resolve().parents[1] / "results"
#: N -> (M, held-out instances) of the full run.
SIZES = {100: (4, 3), 500: (4, 4), 1000: (10, 4), 2000: (20, 3), 5000: (50, 2)}
LADDER = (1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 120.0)
#: Budgets T of the anytime planner learned+pyvrp and of pyvrp-warm, each run beside cold PyVRP at T and at 3T.
ANYTIME = (5.0, 10.0, 20.0)


def methods(n: int, args: argparse.Namespace) -> dict[str, Any]:
    """The planners of one size, by name (PyVRP's ladder and the equal-time runs are added per instance)."""
    from armait.checkpoints import checkpoint_for, load_planner
    from armait_envs.solvers import LocalSearchPolish, SweepSolver

    path = checkpoint_for(n)
    out: dict[str, Any] = {}
    for search in args.searches:  # the N = 200 planner's own policy in the sectors too (sectors=None)
        out[f"learned:{search}"] = load_planner(path, search, n_devices=n, sectors=None)
        out[f"learned:{search}+ls"] = load_planner(path, search, n_devices=n, polish=True, sectors=None)
    if args.sectors is not None:  # the same planner with a sector-trained policy building the sectors' tours
        for search in args.searches:
            for polish in (False, True):
                name = f"learned-sectors:{search}" + ("+ls" if polish else "")
                out[name] = load_planner(path, search, n_devices=n, polish=polish, sectors=args.sectors)
    if n <= args.whole_up_to:
        out["learned-whole:greedy"] = load_planner(path, "greedy", n_devices=n, serve=n, sectors=None)
        out["learned-whole:greedy+ls"] = load_planner(path, "greedy", n_devices=n, serve=n, polish=True, sectors=None)
    out["sweep-tours"] = SweepSolver(per_tour=True)
    out["sweep-tours+ls"] = LocalSearchPolish(SweepSolver(per_tour=True))
    out["sweep+ls"] = LocalSearchPolish(SweepSolver())
    return out


def run_instance(
    n: int, m: int, k: int, done: dict[str, Any], planners: dict[str, Any], args: argparse.Namespace, save
) -> None:
    """Fill ``done`` (method -> figures) for held-out instance ``k`` of size ``n``, saving after each method."""
    from armait_envs.solvers import PyVrpSolver, WarmStartPyVrp, warm_pyvrp

    env = UavDataCollectionEnv(n_devices=n, n_uavs=m)
    instance = env.sample_instance(seed=HELD_OUT_SEED + k)
    for limit in args.ladder:
        if f"pyvrp@{limit:g}s" not in done:
            done[f"pyvrp@{limit:g}s"] = {
                **plan_figures(PyVrpSolver(limit).evaluate(env, instance, seed=0)),
                "limit_s": limit,
            }
            save()
    # PyVRP's time beyond its limit, from its shortest run: building the problem, computing its neighbourhoods and the
    # local search of its random start (real search, before its clock starts), then reading the result. The
    # equal-time cold runs take it off their limit so that their wall time matches the learned planner's.
    shortest = done[f"pyvrp@{min(args.ladder):g}s"]
    overhead = max(0.0, shortest["solve_time_s"] - shortest["limit_s"])
    for name, planner in planners.items():
        if name not in done:
            done[name] = plan_figures(planner.evaluate(env, instance, seed=0))
            save()
        if name.startswith("learned") and name.endswith("+ls") and f"pyvrp@same:{name}" not in done:
            limit = max(0.05, done[name]["solve_time_s"] - overhead)
            same = PyVrpSolver(limit).evaluate(env, instance, seed=0)
            done[f"pyvrp@same:{name}"] = {**plan_figures(same), "limit_s": limit}
            save()
        if name.startswith("learned") and name.endswith("+ls") and f"pyvrp-warm@same:{name}" not in done:
            # the fair baseline: PyVRP from the better of savings and sweep-tours, construction in the same seconds
            limit = done[name]["solve_time_s"]
            done[f"pyvrp-warm@same:{name}"] = {**plan_figures(warm_pyvrp(limit).evaluate(env, instance, seed=0))}
            done[f"pyvrp-warm@same:{name}"]["limit_s"] = limit
            save()
    anytime = planners[anytime_base(planners, args.anytime_search)]
    for limit in args.anytime if n in args.anytime_sizes else ():
        for name, solver in (
            (f"learned+pyvrp@{limit:g}s", WarmStartPyVrp([anytime], limit, name="learned+pyvrp")),
            (f"pyvrp-warm@{limit:g}s", warm_pyvrp(limit)),
            (f"pyvrp@{limit:g}s", PyVrpSolver(limit)),
            (f"pyvrp@{3 * limit:g}s", PyVrpSolver(3 * limit)),
        ):
            if name not in done:
                done[name] = {**plan_figures(solver.evaluate(env, instance, seed=0)), "limit_s": limit}
                save()


def anytime_base(planners: dict[str, Any], search: str = "greedy") -> str:
    """The learned planner the anytime ``learned+pyvrp`` runs start from: ``search`` with polish, sector-trained when
    there is one."""
    sectors = f"learned-sectors:{search}+ls"
    return sectors if sectors in planners else f"learned:{search}+ls"


def reuse_references(state: dict[str, Any], earlier: dict[str, Any], reference: str) -> None:
    """Copy ``earlier``'s reference runs into ``state`` for the held-out instances both hold (the same seeds), each
    marked with where it came from; a reference only anchors the gaps, so the machine it ran on does not matter."""
    for n_text, runs in earlier["runs"].items():
        if n_text not in state["config"]["counts"]:  # a size this run does not plan
            continue
        mine = state["runs"].setdefault(n_text, [])
        for k, run in enumerate(runs):
            if reference in run:
                while len(mine) <= k:
                    mine.append({})
                mine[k].setdefault(reference, {**run[reference], "reused_from": "an earlier benchmarks/scale.py run"})


def warm_up() -> None:
    """One small plan first, so torch's one-time set-up is not charged to the first timed instance."""
    from armait.checkpoints import checkpoint_for, load_planner

    env = UavDataCollectionEnv(n_devices=300, n_uavs=4)
    load_planner(checkpoint_for(300), "augment", n_devices=300).evaluate(env, env.sample_instance(seed=1))


def gap(run: dict[str, Any], name: str, reference: str) -> float:
    """``name``'s energy gap (%) to the reference run on one instance."""
    return 100.0 * (run[name]["energy_wh"] / run[reference]["energy_wh"] - 1.0)


def summary(state: dict[str, Any]) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
    """Per (N, method): mean gap to the reference PyVRP run, mean time, routes, uncollected; the equal-time rows; and
    the anytime rows (per N and budget T)."""
    reference = f"pyvrp@{max(state['config']['ladder']):g}s"
    rows, equal, anytime = [], [], []
    for n_text, runs in state["runs"].items():
        complete = [run for run in runs if reference in run] if n_text in state["config"]["counts"] else []
        if not complete:
            continue
        names = list(dict.fromkeys(name for run in complete for name in run if "@same:" not in name))
        for name in names:
            have = [run for run in complete if name in run]
            rows.append(
                {
                    "n": int(n_text),
                    "method": name,
                    "instances": len(have),
                    "gap_pct": statistics.mean(gap(run, name, reference) for run in have),
                    "energy_wh": statistics.mean(run[name]["energy_wh"] for run in have),
                    "time_s": statistics.mean(run[name]["solve_time_s"] for run in have),
                    "routes": statistics.mean(run[name]["n_routes"] for run in have),
                    "uncollected": sum(run[name]["uncollected"] for run in have),
                }
            )
        for name in [name for name in names if name.startswith("learned") and name.endswith("+ls")]:
            keys = (name, f"pyvrp@same:{name}", f"pyvrp-warm@same:{name}", "sweep-tours+ls")
            have = [run for run in complete if all(key in run for key in keys)]
            if not have:
                continue

            def mean(key: str, field: str = "energy_wh", have: list = have) -> float:
                return statistics.mean(run[key][field] for run in have)

            equal.append(
                {
                    "n": int(n_text),
                    "method": name,
                    "instances": len(have),
                    "time_s": mean(name, "solve_time_s"),
                    "learned_gap": statistics.mean(gap(run, name, reference) for run in have),
                    "pyvrp_gap": statistics.mean(gap(run, keys[1], reference) for run in have),
                    "warm_gap": statistics.mean(gap(run, keys[2], reference) for run in have),
                    "warm_time_s": mean(keys[2], "solve_time_s"),
                    "wins_cold": sum(run[name]["energy_wh"] < run[keys[1]]["energy_wh"] for run in have),
                    "wins_warm": sum(run[name]["energy_wh"] < run[keys[2]]["energy_wh"] for run in have),
                    # learning's share: the learned tours against nearest-neighbour tours, same sectors, same polish
                    "share_pct": 100.0 * (1.0 - mean(name) / mean(keys[3])),
                    "uncollected": sum(run[name]["uncollected"] for run in have),
                }
            )
        budgets = sorted({float(name.split("@")[1][:-1]) for name in names if name.startswith("learned+pyvrp@")})
        for limit in budgets:
            keys = {kind: f"{kind}@{limit:g}s" for kind in ("learned+pyvrp", "pyvrp-warm", "pyvrp")}
            keys["pyvrp x3"] = f"pyvrp@{3 * limit:g}s"
            have = [run for run in complete if keys["learned+pyvrp"] in run and keys["pyvrp-warm"] in run]
            if not have:
                continue
            row = {"n": int(n_text), "limit_s": limit, "instances": len(have)}
            for kind, key in keys.items():
                row[kind] = statistics.mean(gap(run, key, reference) for run in have) if key in have[0] else None
            row["time_s"] = statistics.mean(run[keys["learned+pyvrp"]]["solve_time_s"] for run in have)
            anytime.append(row)
    return rows, equal, anytime


def markdown(state: dict[str, Any]) -> str:
    rows, equal, anytime = summary(state)
    reference = f"PyVRP {max(state['config']['ladder']):g} s"
    lines = [
        "# Time to quality at scale (benchmarks/scale.py)",
        "",
        f"Held-out instances (seeds from 2^31 + 1000), gaps to {reference} on the same instance, every plan scored by "
        "the env. `learned:S` is the shipped planner with search S (sectors of one tour each above N = 200), "
        "`learned-sectors:S` the same with the sector-trained policy building the sectors' tours, `+ls` the polish by "
        "PyVRP's local search. `pyvrp@same` is cold PyVRP given the polished planner's wall time less its own set-up; "
        "`pyvrp-warm@same` is PyVRP started from the better of savings and sweep-tours, construction included in that "
        "same wall time. Learning's share is how much lower the polished learned plan is than sweep-tours+ls (the same "
        "sectors and polish with nearest-neighbour tours).",
        "",
        "## Equal time: the polished learned planner against PyVRP given its wall time",
        "",
        "| N | M | planner | instances | time (s) | learned gap | cold PyVRP gap | warm PyVRP gap | "
        "lower than cold / warm on | learning's share | uncollected |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    fleets = state["config"]["fleets"]
    for row in equal:
        lines.append(
            f"| {row['n']} | {fleets[str(row['n'])]} | {row['method']} | {row['instances']} | {row['time_s']:.2f} | "
            f"{row['learned_gap']:+.2f} % | {row['pyvrp_gap']:+.2f} % | {row['warm_gap']:+.2f} % | "
            f"{row['wins_cold']} / {row['wins_warm']} of {row['instances']} | {row['share_pct']:.2f} % | "
            f"{row['uncollected']} |"
        )
    if anytime:

        def cell(value: float | None) -> str:
            return "not run" if value is None else f"{value:+.2f} %"

        lines += [
            "",
            "## Anytime: learned+pyvrp with a budget of T seconds in all",
            "",
            "| N | M | T (s) | instances | learned+pyvrp | its wall time (s) | pyvrp-warm, T in all | cold PyVRP, T | "
            "cold PyVRP, 3T |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in anytime:
            lines.append(
                f"| {row['n']} | {fleets[str(row['n'])]} | {row['limit_s']:g} | {row['instances']} | "
                f"{cell(row['learned+pyvrp'])} | {row['time_s']:.2f} | {cell(row['pyvrp-warm'])} | "
                f"{cell(row['pyvrp'])} | {cell(row['pyvrp x3'])} |"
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

    rows, _, _ = summary(state)
    sizes = sorted({row["n"] for row in rows})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.6), squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        own = [row for row in rows if row["n"] == n]
        curves = (("pyvrp@", "black", "PyVRP"), ("pyvrp-warm@", "tab:green", "pyvrp-warm"))
        curves += (("learned+pyvrp@", "tab:red", "learned+pyvrp"),)
        for prefix, color, label in curves:
            line = sorted((row for row in own if row["method"].startswith(prefix)), key=lambda row: row["time_s"])
            ax.plot([r["time_s"] for r in line], [r["gap_pct"] for r in line], "o-", color=color, label=label, ms=3)
        styles = {"learned:": ("tab:red", "s"), "learned-whole:": ("tab:orange", "^"), "sweep": ("tab:blue", "D")}
        styles["learned-sectors:"] = ("tab:purple", "v")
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
    parser.add_argument(
        "--sectors", type=Path, default=None, help="a sector-trained checkpoint: adds the learned-sectors:S rows"
    )
    parser.add_argument(
        "--anytime", type=float, nargs="*", default=list(ANYTIME), help="budgets T (s) of learned+pyvrp and pyvrp-warm"
    )
    parser.add_argument("--anytime-sizes", type=int, nargs="*", default=[1000, 2000], help="N of the anytime runs")
    parser.add_argument(
        "--anytime-search",
        default="greedy",
        help="the search of the polished learned plan the anytime runs start from (one of --searches)",
    )
    parser.add_argument(
        "--reference-from",
        type=Path,
        default=None,
        help="an earlier run's JSON whose PyVRP reference runs (the longest of the ladder) are reused for the same "
        "held-out instances instead of being computed again",
    )
    args = parser.parse_args(argv)
    if args.anytime_search not in args.searches:
        parser.error(f"--anytime-search must be one of --searches {args.searches}, got {args.anytime_search!r}")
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
    if args.anytime_search != "greedy":  # recorded where it is not the start every earlier run used
        config["anytime_search"] = args.anytime_search
    json_path = args.out.with_suffix(".json")
    state = json.loads(json_path.read_text()) if json_path.is_file() else {"config": config, "runs": {}}
    if state["config"] != config:
        parser.error(f"{json_path} holds a run of another configuration; remove it or pass the same arguments")
    # Methods added to a run reuse its PyVRP ladder; a sector checkpoint's rows are its own, so a run keeps one.
    sectors = None if args.sectors is None else str(args.sectors)
    if state.setdefault("sectors", sectors) != sectors and sectors is not None:
        parser.error(f"{json_path} holds learned-sectors rows of {state['sectors']!r}; pass that --sectors file")
    if args.reference_from is not None:
        reuse_references(state, json.loads(args.reference_from.read_text()), f"pyvrp@{max(args.ladder):g}s")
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
