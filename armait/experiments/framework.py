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
import multiprocessing
import multiprocessing.connection
import os
import platform
import statistics
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from armait.outputs import atomic_write_bytes, write_json

#: The budgets every experiment offers: ``tiny`` is the test suite's (hidden from ``--help``).
MODES = ("tiny", "quick", "default", "paper")


@dataclass(frozen=True)
class Unit:
    """One resumable piece of work.

    :param path: the unit's JSON file, relative to the units folder (``train/mait-s0.json``)
    :param config: what the unit computes (JSON-able); a file holding another config is refused on resume
    :param run: computes the unit's result (JSON-able)
    :param estimate_s: rough wall time on the 2-core reference machine, for ``--dry-run`` and ``--paper-scale``
    :param outputs: further files the unit writes (relative to the units folder) before it returns; the unit counts as
        done only when they exist too
    :param needs: the paths of the units whose files this one reads (an evaluation needs its training unit); with
        several workers it starts only once they are done
    """

    path: str
    config: dict[str, Any]
    run: Callable[[], dict[str, Any]]
    estimate_s: float
    outputs: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()

    def done(self, folder: Path) -> bool:
        """Whether the unit's result file and every output are in ``folder``."""
        return all((folder / name).is_file() for name in (self.path, *self.outputs))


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


def run_unit(unit: Unit, config: Any, folder: Path) -> float:
    """Compute one unit and write its result file; return its wall time.

    :param unit: the unit
    :param config: its configuration as JSON reads it back
    :param folder: where the unit files live
    """
    start = time.perf_counter()
    result = unit.run()
    wall_s = round(time.perf_counter() - start, 2)
    write_json(folder / unit.path, {"config": config, "result": result, "wall_s": wall_s})
    return wall_s


def work_in_child(unit: Unit, config: Any, folder: Path, parent: int) -> None:
    """A worker process's body: :func:`run_unit`, ending the process if its parent goes away (a killed command must
    not leave units running that a restarted one would start again)."""

    def exit_with_parent() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=exit_with_parent, daemon=True).start()
    run_unit(unit, config, folder)


def run_in_workers(units: Sequence[Unit], configs: Sequence[Any], folder: Path, workers: int, log: Callable) -> None:
    """Run ``units`` in up to ``workers`` forked processes at once, in order, each once the units it needs are done.

    Fork, not spawn: a unit's ``run`` is a closure over the experiment's settings. A child that fails, or an
    interrupt, stops the others; each resumes from its last saved chunk when the command runs again.

    :raises RuntimeError: naming the unit whose process failed
    """
    context = multiprocessing.get_context("fork")
    waiting = list(range(len(units)))
    running: dict[int, Any] = {}
    by_path = {unit.path: unit for unit in units}
    try:
        while waiting or running:
            for k in list(waiting):
                if len(running) == workers:
                    break
                if all(by_path[need].done(folder) for need in units[k].needs if need in by_path):
                    arguments = (units[k], configs[k], folder, os.getpid())
                    running[k] = context.Process(target=work_in_child, args=arguments, name=units[k].path)
                    running[k].start()
                    waiting.remove(k)
            if not running:
                raise RuntimeError(f"unit {units[waiting[0]].path} needs units that finished without their files")
            multiprocessing.connection.wait([process.sentinel for process in running.values()])
            for k, process in list(running.items()):
                if process.is_alive():
                    continue
                process.join()
                del running[k]
                if process.exitcode != 0:
                    raise RuntimeError(f"unit {units[k].path} failed (its process exited with code {process.exitcode})")
                log(f"{units[k].path}: {json.loads((folder / units[k].path).read_text())['wall_s']:.1f} s")
    finally:
        for process in running.values():
            process.terminate()
            process.join()


def run_units(
    units: Sequence[Unit], folder: Path, log: Callable[[str], None] = print, workers: int = 1
) -> dict[str, dict[str, Any]]:
    """Run every unit whose result file is missing; return every unit's result, keyed by its path.

    The arguments and errors are those of :func:`unit_records`.
    """
    return {path: record["result"] for path, record in unit_records(units, folder, log, workers).items()}


def unit_records(
    units: Sequence[Unit], folder: Path, log: Callable[[str], None] = print, workers: int = 1
) -> dict[str, dict[str, Any]]:
    """Run every unit whose result file is missing; return every unit's file (``config``, ``result``, ``wall_s``),
    keyed by its path.

    :param units: the units, in order
    :param folder: where the unit files live
    :param log: receives one line per unit
    :param workers: units run at once (above 1: in forked processes, see :func:`run_in_workers`)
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
        saved = json.loads(path.read_text())
        if saved.get("config") != config:
            raise ValueError(
                f"{path} holds a result of another configuration; remove it or use another --out "
                f"(saved {saved.get('config')}, now {config})"
            )
        records[unit.path] = saved
        log(f"[{k + 1}/{len(units)}] {unit.path}: done before, skipped")
    if workers == 1:
        for k in todo:
            log(f"[{k + 1}/{len(units)}] {units[k].path}: {run_unit(units[k], canonical[k], folder):.1f} s")
    else:
        log(f"running {len(todo)} units, {workers} at a time")
        run_in_workers([units[k] for k in todo], [canonical[k] for k in todo], folder, workers, log)
    for k in todo:
        records[units[k].path] = json.loads((folder / units[k].path).read_text())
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
    import torch as th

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
    from matplotlib import pyplot as plt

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
    :return: the summary (``None`` for a dry run)
    """
    settings = experiment.settings(mode)
    folder = out / "units"
    settings["runs_folder"] = str(out / "runs")
    settings["units_folder"] = str(folder)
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
    records = unit_records(units, folder, log, workers)
    results = {path: record["result"] for path, record in records.items()}
    summary = experiment.summarise(settings, results)
    unit_wall = {path: record["wall_s"] for path, record in records.items()}
    summary = {
        "experiment": experiment.name,
        "title": experiment.title,
        "mode": mode,
        "seeds": seeds,
        "workers": workers,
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
