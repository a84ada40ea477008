"""Estimated wall time of each ``armait reproduce`` experiment with more workers: one 2-core machine, 16-core nodes.

    python benchmarks/cluster_estimate.py                         # the paper scale, seeds 0 1 2
    python benchmarks/cluster_estimate.py --mode default --workers 1 2 16

The estimate is the one ``armait reproduce --dry-run`` prints: every unit's ``estimate_s`` (training steps over the
env steps/s measured on the 2-core reference machine, which the paper-scale budgets extrapolate to their policy
sizes; evaluations likewise), scheduled in order on the first free worker once the units it needs are done
(:func:`armait.experiments.framework.makespan`). One worker is one core running one unit with one torch thread, as
``reproduce`` runs them, so a 16-core node is 16 workers. It assumes every worker is as fast as a core of the
reference machine and ignores Ray's start-up and per-task costs (about a second a task), which are small beside units
of minutes to hours. Output: a Markdown table of the estimated wall time per experiment and worker count.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from armait.experiments import NAMES, experiments
from armait.experiments.framework import format_duration, makespan


def estimates(mode: str, seeds: list[int], workers: list[int]) -> dict[str, list[float]]:
    """Per experiment, the estimated wall time in seconds for each worker count."""
    folder = Path(tempfile.mkdtemp())  # an empty results folder: every unit still to run
    table = {}
    for name in NAMES:
        experiment = experiments()[name]
        settings = experiment.settings(mode)
        settings.update(runs_folder=str(folder / "runs"), units_folder=str(folder / "units"), device="cpu")
        units = experiment.units(settings, seeds)
        table[name] = [makespan(units, count) for count in workers]
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", default="paper", choices=("smoke", "quick", "default", "paper"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 16, 64, 256])
    args = parser.parse_args()
    table = estimates(args.mode, args.seeds, args.workers)
    print("| experiment | " + " | ".join(f"{count} worker{'s' * (count > 1)}" for count in args.workers) + " |")
    print("|---|" + "---|" * len(args.workers))
    for name, times in table.items():
        print(f"| {name} | " + " | ".join(format_duration(seconds) for seconds in times) + " |")


if __name__ == "__main__":
    main()
