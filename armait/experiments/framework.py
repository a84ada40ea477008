"""The machinery every ``armait reproduce`` experiment shares: resumable units of work and the result files.

An experiment is a list of :class:`Unit` objects (one trained method and seed, one evaluation, one anchor solver). Each
unit writes its own small JSON file atomically (``armait.outputs.write_json``) when it finishes; a killed run restarted
with the same command skips every unit whose file exists, so at most the unit in progress is redone (a training unit
resumes from its own last chunk too). A unit may also leave files of its own beside its JSON file (a training unit's
final weights, which the evaluation units read); the unit counts as done only with them, so on a fresh clone (git keeps
no weights) the training units run again before an evaluation that needs them. A unit file records the unit's
configuration; a file written by another configuration is refused rather than silently reused. When every unit is done,
the experiment's summary is written as ``<name>.json`` (settings, machine, every unit's numbers, mean +- std over
seeds), ``<name>.md`` and ``<name>.png``.
"""

from __future__ import annotations

import io
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from armait.experiments.engines import Launcher, Unit, open_launcher, schedule
from armait.outputs import atomic_write_bytes, write_json

#: The budgets every experiment offers: ``smoke`` runs every unit and code path on tiny sizes (<= 2 min on 2 cores),
#: to check an engine, a machine or resumption end to end; its numbers mean nothing.
MODES = ("smoke", "quick", "default", "paper")


@dataclass(frozen=True)
class Experiment:
    """One ``armait reproduce`` command.

    :param name: the command's name (``table5``)
    :param title: one line for ``--help`` and the Markdown table
    :param settings: the budget and every hyperparameter of a mode, JSON-able
    :param units: the units of work of those settings and seeds, in the order they must run
    :param summarise: the summary (rows, means) from the settings and every unit's result (keyed by unit path)
    :param markdown: the Markdown report of a summary
    :param plot: the PNG figure of a summary
    :param workers: units run at once by default (``--workers`` overrides it); above 1, each unit's wall time is
        measured beside the others
    """

    name: str
    title: str
    settings: Callable[[str], dict[str, Any]]
    units: Callable[[dict[str, Any], list[int]], list[Unit]]
    summarise: Callable[[dict[str, Any], dict[str, dict[str, Any]]], dict[str, Any]]
    markdown: Callable[[dict[str, Any]], str]
    plot: Callable[[dict[str, Any]], bytes]
    workers: int = 1


#: Result entries no run can make negative: energies, times, distances, counts and shares of a limit (any entry whose
#: name ends in one of :data:`NON_NEGATIVE_SUFFIXES` too). A unit file is checked before it enters a table.
NON_NEGATIVE = frozenset(
    {
        "timesteps",
        "uncollected",
        "invalid_actions",
        "n_routes",
        "storage_use",
        "battery_use",
        "boundary_violations",
        "crash_rate",
        "length",
        "learning_rate",
    }
)
#: The unit suffixes of non-negative entries: J, Wh, s, m, MB.
NON_NEGATIVE_SUFFIXES = ("_j", "_wh", "_s", "_m", "_mb")
#: Entries that are shares: in [0, 1].
SHARES = frozenset({"crash_rate"})
#: Entries that are relative gaps of an energy to a positive reference: never below -1 (-100 %).
GAPS = frozenset({"energy_gap", "gap_to_pyvrp", "energy_gap_greedy"})


def check_numbers(value: Any, source: str, where: str = "result", key: str = "") -> None:
    """Refuse numbers of a unit's result that no run can give: any non-finite number, a negative energy, time,
    distance or count (:data:`NON_NEGATIVE`), a share above 1, a gap below -100 %.

    :param value: the result, or a part of it
    :param source: the unit file, for the message
    :param where: the dotted path of ``value`` in the result
    :param key: the entry's name (an item of a list takes its list's)
    :raises ValueError: naming the file, the entry and its value
    """
    if isinstance(value, dict):
        for name, item in value.items():
            check_numbers(item, source, f"{where}.{name}", str(name))
        return
    if isinstance(value, list):
        for k, item in enumerate(value):
            check_numbers(item, source, f"{where}[{k}]", key)
        return
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    why = ""
    if not math.isfinite(value):
        why = "not a finite number"
    elif value < 0 and (key in NON_NEGATIVE or key.endswith(NON_NEGATIVE_SUFFIXES)):
        why = "negative, which an energy, a time, a distance or a count never is"
    elif key in SHARES and value > 1:
        why = "a share above 1"
    elif key in GAPS and value < -1:
        why = "a gap below -100 %, which a positive energy never has"
    if why:
        raise ValueError(
            f"{source}: {where} is {value!r}, {why} (a damaged or edited unit file?); remove it to compute the unit "
            "again"
        )


def read_unit(path: Path) -> dict[str, Any]:
    """A unit file (``config``, ``result``, ``wall_s``), checked: its shape and its numbers (:func:`check_numbers`).

    :param path: the unit file
    :raises ValueError: naming the file and what is wrong with it
    """
    remedy = "remove it to compute the unit again"
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise ValueError(f"{path} is not a unit file (not JSON: {error}); {remedy}") from None
    if not isinstance(record, dict) or "config" not in record or not isinstance(record.get("result"), dict):
        raise ValueError(f"{path} is not a unit file: it holds no object with a config and a result; {remedy}")
    wall = record.get("wall_s")
    if not isinstance(wall, (int, float)) or isinstance(wall, bool) or not math.isfinite(wall) or wall < 0:
        raise ValueError(f"{path} is not a unit file: its wall_s is {wall!r}, not a time in seconds; {remedy}")
    check_numbers(record["result"], str(path))
    return record


def gpus_for(device: str) -> float:
    """The GPUs a training unit on ``device`` holds while it runs (:attr:`Unit.gpus`): a whole one on CUDA, since
    the units' models are small but their memory peaks are not known in advance."""
    return 1.0 if device == "cuda" else 0.0


def run_units(
    units: Sequence[Unit],
    folder: Path,
    log: Callable[[str], None] = print,
    workers: int = 1,
    launcher: Launcher | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every unit whose result file is missing; return every unit's result, keyed by its path.

    The arguments and errors are those of :func:`unit_records`.
    """
    records = unit_records(units, folder, log, workers, launcher)
    return {path: record["result"] for path, record in records.items()}


def unit_records(
    units: Sequence[Unit],
    folder: Path,
    log: Callable[[str], None] = print,
    workers: int = 1,
    launcher: Launcher | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every unit whose result file is missing; return every unit's file (``config``, ``result``, ``wall_s``),
    keyed by its path.

    :param units: the units, in order
    :param folder: where the unit files live
    :param log: receives one line per unit
    :param workers: units run at once
    :param launcher: where the units run (:mod:`armait.experiments.engines`); ``None``: in this process for one
        worker, in forked processes for more
    :raises ValueError: when a unit file holds a result of another configuration, a unit needs one that is not
        among ``units`` or comes after it, or ``workers`` is below 1
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    order = {unit.path: k for k, unit in enumerate(units)}
    for k, unit in enumerate(units):
        for need in unit.needs:
            if order.get(need, len(units)) >= k:
                raise ValueError(f"unit {unit.path} needs {need}, which is not an earlier unit")
    canonical = [json.loads(json.dumps(unit.config)) for unit in units]  # tuples become lists, as in the files
    todo = []
    records: dict[str, dict[str, Any]] = {}
    for k, (unit, config) in enumerate(zip(units, canonical, strict=True)):
        path = folder / unit.path
        if not unit.done(folder):
            todo.append(k)
            continue
        saved = read_unit(path)
        if saved["config"] != config:
            raise ValueError(
                f"{path} holds a result of another configuration; remove it or use another --out "
                f"(saved {saved.get('config')}, now {config})"
            )
        records[unit.path] = saved
        log(f"[{k + 1}/{len(units)}] {unit.path}: done before, skipped")
    if todo:
        if workers > 1:
            log(f"running {len(todo)} units, {workers} at a time")
        launcher = open_launcher("fork", workers) if launcher is None else launcher
        schedule([units[k] for k in todo], [canonical[k] for k in todo], folder, workers, launcher, log)
    for k in todo:
        records[units[k].path] = read_unit(folder / units[k].path)
    return {unit.path: records[unit.path] for unit in units}


def makespan(units: Sequence[Unit], workers: int) -> float:
    """The estimated wall time of ``units`` run in order, ``workers`` at a time (each starting when a worker is free
    and the units it needs have finished).

    :param units: the units still to run
    :param workers: units run at once
    """
    free = [0.0] * workers
    finish: dict[str, float] = {}
    for unit in units:
        k = min(range(workers), key=free.__getitem__)
        start = max([free[k], *(finish[need] for need in unit.needs if need in finish)])
        free[k] = finish[unit.path] = start + unit.estimate_s
    return max(free, default=0.0)


def mean_std(values: Sequence[float]) -> dict[str, float]:
    """Mean and sample standard deviation (0 for one value) of per-seed numbers."""
    values = [float(v) for v in values]
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"mean": statistics.fmean(values), "std": std, "n": len(values)}


def format_mean_std(stats: dict[str, float], digits: int = 2, percent: bool = False) -> str:
    """``mean +- std`` of :func:`mean_std` (as a signed percentage where ``percent``)."""
    if percent:
        return f"{100 * stats['mean']:+.{digits}f} +- {100 * stats['std']:.{digits}f} %"
    return f"{stats['mean']:.{digits}f} +- {stats['std']:.{digits}f}"


def cpu_model() -> str:
    """The CPU's model name (Linux), else ``platform.processor()``."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    """What the numbers were measured on (wall times depend on it and on the machine's load)."""
    import torch as th  # here, not above: torch takes seconds, and armait --help imports this module

    return {
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_threads": th.get_num_threads(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "torch": th.__version__,
    }


def output_stem(name: str, mode: str) -> str:
    """The result files' stem: ``<name>`` for the default budget, ``<name>-<mode>`` for the others, so a quick run
    never overwrites a default one."""
    return name if mode == "default" else f"{name}-{mode}"


def figure_png(figure: Any) -> bytes:
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    from matplotlib import pyplot as plt  # lazy: matplotlib takes seconds, and armait --help imports this module

    buffer = io.BytesIO()
    figure.tight_layout()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return buffer.getvalue()


def format_duration(seconds: float) -> str:
    """``1 h 05 min``, ``12 min``, ``40 s``."""
    if seconds >= 3600:
        return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60):02d} min"
    if seconds >= 60:
        return f"{math.ceil(seconds / 60)} min"
    return f"{seconds:.0f} s"


def report_header(summary: dict[str, Any], what: str) -> list[str]:
    """The lines every report starts with: title, command, what was run, machine, wall time.

    :param summary: the summary :func:`reproduce` writes
    :param what: one line on the budget and the methods
    """
    machine, wall = summary["machine"], summary["wall_s"]
    return [
        f"# {summary['title']}",
        "",
        f"- command: `{summary['command']}` ({summary['mode']} budget, this file written {summary['date_utc']} UTC)",
        f"- {what}",
        f"- machine: {machine['cpu']}, {machine['cpu_count']} cores, {machine['torch_threads']} torch thread(s); load "
        f"average {machine['load_average'][0]} / {machine['load_average_end'][0]} at the start / end of the "
        "invocation that wrote this file",
        f"- wall time: {wall['units_total'] / 60:.1f} min over all units ({wall['this_invocation'] / 60:.1f} min in "
        "that invocation)",
        "",
    ]


def reproduce(
    experiment: Experiment,
    mode: str,
    seeds: list[int],
    out: Path,
    command: str,
    dry_run: bool = False,
    log: Callable[[str], None] = print,
    workers: int | None = None,
    engine: str = "fork",
    ray_address: str | None = None,
    device: str = "cpu",
) -> dict[str, Any] | None:
    """Run (or resume) an experiment and write its result files.

    :param experiment: the experiment
    :param mode: one of :data:`MODES`
    :param seeds: the training seeds
    :param out: the results folder (units and their outputs under ``out/units``, training runs under ``out/runs``)
    :param command: the command line, recorded in the results
    :param dry_run: list the units and the estimated time only
    :param log: receives the progress lines
    :param workers: units run at once (default: the experiment's :attr:`Experiment.workers`)
    :param engine: where the units run (:data:`armait.experiments.engines.ENGINES`)
    :param ray_address: the Ray cluster to join (``None``: a local Ray started on demand)
    :param device: the torch device the training units use (``cpu`` or ``cuda``); it is no part of a unit's
        configuration, like the machine
    :return: the summary (``None`` for a dry run)
    """
    settings = experiment.settings(mode)
    folder = out / "units"
    settings["runs_folder"] = str(out / "runs")
    settings["units_folder"] = str(folder)
    settings["device"] = device
    units = experiment.units(settings, seeds)
    done = {unit.path for unit in units if unit.done(folder)}
    workers = experiment.workers if workers is None else workers
    estimate = makespan([unit for unit in units if unit.path not in done], workers)
    log(
        f"{experiment.name} ({mode}): {len(units)} units, {len(done)} done; estimated time of the "
        f"rest on a 2-core CPU, {workers} at a time: {format_duration(estimate)}"
    )
    if dry_run:
        for unit in units:
            log(f"  {unit.path}: ~{format_duration(unit.estimate_s)}{' (done)' if unit.path in done else ''}")
        return None
    start = time.perf_counter()
    started = machine()
    launcher = open_launcher(engine, workers, ray_address)
    try:
        records = unit_records(units, folder, log, workers, launcher)
        engine_record = launcher.describe()
    finally:
        launcher.close()
    results = {path: record["result"] for path, record in records.items()}
    summary = experiment.summarise(settings, results)
    unit_wall = {path: record["wall_s"] for path, record in records.items()}
    summary = {
        "experiment": experiment.name,
        "title": experiment.title,
        "mode": mode,
        "seeds": seeds,
        "workers": workers,
        "engine": engine_record,
        "command": command,
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "settings": settings,
        "machine": {**started, "load_average_end": [round(x, 2) for x in os.getloadavg()]},
        "wall_s": {"this_invocation": round(time.perf_counter() - start, 1), "units_total": sum(unit_wall.values())},
        "unit_wall_s": unit_wall,
        **summary,
        "units": results,
    }
    stem = output_stem(experiment.name, mode)
    write_json(out / f"{stem}.json", summary)
    atomic_write_bytes(out / f"{stem}.md", experiment.markdown(summary).encode())
    atomic_write_bytes(out / f"{stem}.png", experiment.plot(summary))
    log(f"wrote {out / stem}.json, .md, .png")
    return summary
