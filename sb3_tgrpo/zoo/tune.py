"""Optuna studies over MAIT's attention:Mamba layer ratio: storages, the optimisation loop and the report.

Storages (Optuna's documented routes, no home-made scheduler):

- a path ending in ``.log`` (the default, ``logs/optuna/<study>.log``): ``JournalStorage`` on a journal file, for
  one machine or several sharing an NFS folder; no server. Optuna's journal has no heartbeat, so a trial of a
  killed worker stays ``RUNNING``; the completed trials are never affected.
- ``postgresql://...``, ``mysql+pymysql://...``, ``sqlite:///...``: ``RDBStorage`` with heartbeats. A worker
  records a heartbeat every ``heartbeat_interval`` seconds; when one stops (killed, machine lost) for longer than
  ``grace_period``, the next worker to start a trial marks that trial ``FAIL`` and re-queues its parameters as a
  ``WAITING`` trial (``RetryHeartbeatStaleTrialCallback``), which the next free worker runs.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.storages import BaseStorage, JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend
from optuna.study import MaxTrialsCallback
from optuna.trial import TrialState

_RDB_SCHEMES = ("postgresql", "mysql", "sqlite", "oracle", "mssql")
#: trial states a global trial budget counts, as rl-zoo's ``--max-total-trials`` does (running ones included, so
#: N workers do not overshoot the budget by N - 1)
COUNTED_STATES = (TrialState.COMPLETE, TrialState.RUNNING, TrialState.PRUNED)


@dataclass(frozen=True)
class StudyOptions:
    """How a worker talks to a shared study.

    :param heartbeat_interval: seconds between heartbeats of a running trial (RDB storages only).
    :param grace_period: seconds without a heartbeat after which a trial counts as stale; ``None`` is Optuna's
        default (twice the interval).
    :param max_retry: how often a stale trial's parameters are re-queued; ``None`` retries without limit.
    """

    heartbeat_interval: int = 60
    grace_period: int | None = None
    max_retry: int | None = 3

    def __post_init__(self) -> None:
        if self.heartbeat_interval < 1:
            raise ValueError(f"heartbeat_interval must be >= 1 s, got {self.heartbeat_interval}")
        if self.grace_period is not None and self.grace_period <= self.heartbeat_interval:
            raise ValueError(
                f"grace_period must exceed heartbeat_interval={self.heartbeat_interval}, got {self.grace_period}"
            )
        if self.max_retry is not None and self.max_retry < 0:
            raise ValueError(f"max_retry must be >= 0 or None, got {self.max_retry}")


def default_study_name(algo: str, env_name: str) -> str:
    """``<algo>-<env>`` with the env's ``/`` made file-safe, so re-running the same command resumes the study."""
    return f"{algo}-{env_name.replace('/', '-')}"


def default_journal_path(log_folder: str | Path, study_name: str) -> Path:
    """The default journal file of a study: ``<log_folder>/optuna/<study_name>.log``."""
    return Path(log_folder) / "optuna" / f"{study_name}.log"


def make_storage(url: str | Path, options: StudyOptions | None = None) -> BaseStorage:
    """Open the storage named by ``url``.

    :param url: a journal file path ending in ``.log``, or an SQLAlchemy URL (``postgresql://user@host/db``).
    :param options: heartbeat settings for RDB storages.
    :return: a ``JournalStorage`` or an ``RDBStorage`` with heartbeats and retries of stale trials.
    :raises ValueError: naming ``url`` when it is neither.
    """
    options = options or StudyOptions()
    text = str(url)
    if text.endswith(".log"):
        path = Path(text)
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    scheme = text.split(":", 1)[0].split("+", 1)[0]
    if "://" in text and scheme in _RDB_SCHEMES:
        return RDBStorage(
            _with_postgres_driver(text),
            # a long study holds connections for hours; re-check them before use instead of failing a trial
            engine_kwargs={"pool_pre_ping": True} if scheme != "sqlite" else None,
            heartbeat_interval=options.heartbeat_interval,
            grace_period=options.grace_period,
            heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=options.max_retry),
        )
    raise ValueError(
        f"storage must be a journal file ending in '.log' or an RDB URL ({', '.join(_RDB_SCHEMES)}), got {text!r}"
    )


def _with_postgres_driver(url: str) -> str:
    """``postgresql://`` with the installed driver: SQLAlchemy 2.1 defaults to psycopg 3, armait ships psycopg2."""
    if url.startswith("postgresql://") and find_spec("psycopg") is None and find_spec("psycopg2") is not None:
        return "postgresql+psycopg2://" + url[len("postgresql://") :]
    return url


def run_study(
    study: optuna.Study,
    objective: Callable[[optuna.Trial], float],
    n_trials: int,
    max_total_trials: int | None = None,
    n_jobs: int = 1,
) -> None:
    """Run this worker's share of a study.

    :param study: the (possibly shared) study.
    :param objective: the trial objective.
    :param n_trials: trials for this worker.
    :param max_total_trials: a budget for the whole study, over all workers; takes precedence over ``n_trials``.
    :param n_jobs: threads in this worker.
    """
    if max_total_trials is None:
        study.optimize(objective, n_trials=n_trials, n_jobs=n_jobs, gc_after_trial=True)
        return
    if len(study.get_trials(deepcopy=False, states=COUNTED_STATES)) >= max_total_trials:
        return
    study.optimize(
        objective,
        n_jobs=n_jobs,
        callbacks=[MaxTrialsCallback(max_total_trials, states=COUNTED_STATES)],
        gc_after_trial=True,
    )


def write_report(study: optuna.Study, out_dir: str | Path, stem: str) -> dict[str, Path]:
    """Write the study's trials (CSV), a summary with the best trial (JSON and Markdown) and, when the study
    tunes ``attention_ratio``, a PNG of the objective against it.

    :param study: the study.
    :param out_dir: folder of the report files.
    :param stem: file name without extension.
    :return: the written files by kind (``csv``, ``json``, ``md`` and possibly ``png``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    trials = study.get_trials(deepcopy=False)
    complete = [trial for trial in trials if trial.state == TrialState.COMPLETE]
    best = study.best_trial if complete else None
    summary: dict[str, Any] = {
        "study_name": study.study_name,
        "direction": study.direction.name.lower(),
        "n_trials": len(trials),
        "states": {state.name: sum(trial.state == state for trial in trials) for state in TrialState},
        "best_trial": None
        if best is None
        else {"number": best.number, "value": best.value, "params": best.params, "user_attrs": best.user_attrs},
        "command": " ".join(sys.orig_argv),
    }
    paths = {"csv": out_dir / f"{stem}.csv", "json": out_dir / f"{stem}.json", "md": out_dir / f"{stem}.md"}
    study.trials_dataframe().to_csv(paths["csv"])
    paths["json"].write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if any("attention_ratio" in trial.params for trial in complete):
        paths["png"] = out_dir / f"{stem}.png"
        plot_objective_vs_ratio(complete, best, paths["png"], title=study.study_name)
    paths["md"].write_text(_markdown(summary, paths))
    return paths


def _markdown(summary: dict[str, Any], paths: dict[str, Path]) -> str:
    lines = [f"# Study `{summary['study_name']}`", ""]
    states = ", ".join(f"{count} {name.lower()}" for name, count in summary["states"].items() if count)
    lines += [
        f"{summary['n_trials']} trials ({states or 'none'}); objective: {summary['direction']} mean eval reward.",
        "",
    ]
    best = summary["best_trial"]
    if best is None:
        lines += ["No trial has completed yet.", ""]
    else:
        lines += [
            f"Best trial: #{best['number']}, objective {best['value']:.6g}.",
            "",
            "| parameter | value |",
            "|---|---|",
        ]
        lines += [
            f"| {name} | {value:.6g} |" if isinstance(value, float) else f"| {name} | {value} |"
            for name, value in best["params"].items()
        ]
        lines.append("")
    if "png" in paths:
        lines += [f"![objective vs attention_ratio]({paths['png'].name})", ""]
    lines += [f"Trials: `{paths['csv'].name}`. Command: `{summary['command']}`", ""]
    return "\n".join(lines)


def plot_objective_vs_ratio(
    complete: list[optuna.trial.FrozenTrial], best: optuna.trial.FrozenTrial | None, path: Path, title: str
) -> None:
    """Scatter the completed trials' objective against attention_ratio, with the per-ratio mean and the best trial.

    :param complete: completed trials that sampled ``attention_ratio``.
    :param best: the best trial, highlighted.
    :param path: the PNG to write.
    :param title: the figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = [
        (round(trial.params["attention_ratio"], 1), trial.value)
        for trial in complete
        if "attention_ratio" in trial.params
    ]
    ratios = np.array([ratio for ratio, _ in points])
    values = np.array([value for _, value in points], dtype=float)
    figure, axes = plt.subplots(figsize=(6, 4))
    axes.scatter(ratios, values, s=18, alpha=0.6, label="trials")
    grid = np.unique(ratios)
    axes.plot(grid, [values[ratios == ratio].mean() for ratio in grid], "-o", lw=1.2, ms=3, label="mean per ratio")
    if best is not None and "attention_ratio" in best.params:
        axes.scatter(
            [best.params["attention_ratio"]],
            [best.value],
            marker="*",
            s=160,
            c="red",
            zorder=5,
            label=f"best (#{best.number})",
        )
    axes.set_xlim(-0.05, 1.05)
    axes.set_xlabel("attention_ratio (share of attention layers; 0 = all Mamba-2)")
    axes.set_ylabel("objective (mean eval reward)")
    axes.set_title(title)
    axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
