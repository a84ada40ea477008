"""Optuna studies over MAIT's attention:Mamba layer ratio: storages, the optimisation loop and the report.

Storages (Optuna's documented routes, no home-made scheduler):

- a path ending in ``.log`` (the default, ``logs/optuna/<study>.log``): ``JournalStorage`` on a journal file, for
  one machine or several sharing an NFS folder; no server. Optuna's journal has no heartbeat, so a trial of a
  killed worker stays ``RUNNING``; the completed trials are never affected.
- ``postgresql://...`` (armait ships its driver, psycopg2), ``sqlite:///...``, and the other SQLAlchemy URLs
  (``mysql+pymysql://...`` once its driver is installed: ``pip install pymysql``): ``RDBStorage`` with heartbeats. A
  worker
  records a heartbeat every ``heartbeat_interval`` seconds; when one stops (killed, machine lost) for longer than
  ``grace_period``, the next worker to start a trial marks that trial ``FAIL`` and re-queues its parameters as a
  ``WAITING`` trial (``RetryHeartbeatStaleTrialCallback``), which the next free worker runs. This is the storage
  for studies shared by workers that may die: nothing is lost and no one has to clean up.

The storage comes from ``--storage``, else from the ``ARMAIT_STORAGE`` environment variable (which keeps a database
password off the command line), else the default journal. Every URL this module writes or prints has its password
redacted (:mod:`armait_rag.redact`). A value with ``scheme://`` is always an RDB URL, even one ending in ``.log``.

A study knows its problem: the first worker records the env id, the env kwargs and the budget in the study's user
attribute ``armait_problem`` (:func:`study_problem`), and a worker with another problem is refused, naming the study
and each difference (:func:`check_study_problem`), so that a study never ranks trials of two problems. Study names are
names (:func:`check_study_name`), never paths: the default journal is ``<log folder>/optuna/<name>.log``.

Workers started together on one new study all join it (:func:`join_study` retries the duplicate-study and
unique-constraint errors of concurrent creation). With a journal, :func:`fail_running_trials` (``armait tune
--fail-stale``) fails the ``RUNNING`` trials a killed worker left, when no other worker is alive.
"""

from __future__ import annotations

import json
import os
import random
import re
import sys
import time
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

from armait.outputs import write_json
from armait_rag.redact import redact_text, redact_url, redacted_command

#: the environment variable that gives the storage when ``--storage`` is absent
STORAGE_ENV = "ARMAIT_STORAGE"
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
    :param fail_stale: mark the study's ``RUNNING`` trials ``FAIL`` before this worker starts (a journal storage's
        trials of killed workers); only safe when no other worker of the study is alive.
    """

    heartbeat_interval: int = 60
    grace_period: int | None = None
    max_retry: int | None = 3
    fail_stale: bool = False

    def __post_init__(self) -> None:
        if self.heartbeat_interval < 1:
            raise ValueError(f"heartbeat_interval must be >= 1 s, got {self.heartbeat_interval}")
        if self.grace_period is not None and self.grace_period <= self.heartbeat_interval:
            raise ValueError(
                f"grace_period must exceed heartbeat_interval={self.heartbeat_interval}, got {self.grace_period}"
            )
        if self.max_retry is not None and self.max_retry < 0:
            raise ValueError(f"max_retry must be >= 0 or None, got {self.max_retry}")


#: a study name: what a file name may safely hold (the default journal is ``<name>.log``), starting with a letter or a
#: digit, so that neither ``..`` nor a ``/`` nor a leading ``-`` or ``.`` makes it a path or an option
STUDY_NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def check_study_name(name: str, flag: str = "--study-name") -> str:
    """Refuse a study name that is not a plain name (:data:`STUDY_NAME_PATTERN`, no ``..``).

    :param name: the name.
    :param flag: the option that gave it, for the message.
    :return: ``name``.
    :raises ValueError: naming the option and the value.
    """
    if not STUDY_NAME_PATTERN.fullmatch(name) or ".." in name:
        raise ValueError(
            f"{flag} must be a name, not a path: 1 to 100 letters, digits, '.', '_' or '-', starting with a letter or "
            f"digit, without '..'; got {name!r}"
        )
    return name


def default_study_name(algo: str, env_name: str) -> str:
    """``<algo>-<env>`` made a plain name (the env's ``/`` and any other character a name may not hold become ``-``),
    so re-running the same command resumes the study."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", f"{algo}-{env_name}").replace("..", "-")[:100]


def check_study_arguments(
    n_trials: int, max_total_trials: int | None, n_jobs: int, eval_episodes: int, n_evaluations: int | None
) -> None:
    """Refuse, before anything runs, the study options that would make an empty, hung or meaningless study.

    :param n_trials: ``--n-trials``, this worker's trials.
    :param max_total_trials: ``--max-total-trials``, the study's budget, or ``None``.
    :param n_jobs: ``--n-jobs``, threads in this worker.
    :param eval_episodes: ``--eval-episodes``, episodes per evaluation (the objective's mean).
    :param n_evaluations: ``--n-evaluations``, evaluations per trial, or ``None`` (rl-zoo's default).
    :raises ValueError: naming the first option below 1.
    """
    for flag, value in (
        ("--n-trials", n_trials),
        ("--max-total-trials", max_total_trials),
        ("--n-jobs", n_jobs),
        ("--eval-episodes", eval_episodes),
        ("--n-evaluations", n_evaluations),
    ):
        if value is not None and value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")


#: the study's user attribute that records its problem (:func:`study_problem`)
PROBLEM_ATTR = "armait_problem"


def study_problem(
    algo: str,
    env_id: str,
    env_kwargs: dict[str, Any] | None,
    n_timesteps: int,
    n_evaluations: int | None,
    eval_episodes: int,
) -> dict[str, Any]:
    """What a study's trials are ranked on, as JSON stores it: two workers with different problems would make its
    "best" trial meaningless.

    :param algo: the algorithm.
    :param env_id: the env id.
    :param env_kwargs: the env's constructor arguments (the YAML's, or ``--env-kwargs``, as rl-zoo resolved them).
    :param n_timesteps: the training steps of each trial (``-n``, or the YAML's).
    :param n_evaluations: the evaluations of each trial.
    :param eval_episodes: the episodes of each evaluation.
    :return: a JSON-safe mapping.
    """
    problem = {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": dict(env_kwargs or {}),
        "n_timesteps": int(n_timesteps),
        "n_evaluations": None if n_evaluations is None else int(n_evaluations),
        "eval_episodes": int(eval_episodes),
    }
    return json.loads(json.dumps(problem, sort_keys=True, default=repr))  # tuples as lists, as the storage gives back


def problem_differences(recorded: dict[str, Any], problem: dict[str, Any]) -> list[str]:
    """Each setting in which ``problem`` differs from a study's ``recorded`` one, as ``key: A in the study, B here``
    (env kwargs key by key)."""
    differences = []
    missing = "(not set)"
    for key in sorted(set(recorded) | set(problem)):
        there, here = recorded.get(key, missing), problem.get(key, missing)
        if key == "env_kwargs" and isinstance(there, dict) and isinstance(here, dict):
            differences += [
                f"env_kwargs.{name}: {there.get(name, missing)!r} in the study, {here.get(name, missing)!r} here"
                for name in sorted(set(there) | set(here))
                if there.get(name, missing) != here.get(name, missing)
            ]
        elif there != here:
            differences.append(f"{key}: {there!r} in the study, {here!r} here")
    return differences


def check_study_problem(study: optuna.Study, problem: dict[str, Any]) -> None:
    """Record ``problem`` in a study that has none, or refuse a study made for another problem.

    A study made before armait recorded problems gets this worker's, with a warning that its earlier trials were not
    checked. Two workers recording different problems at the same moment: the storage keeps one, and the other
    worker, reading it back, is refused.

    :param study: the joined study.
    :param problem: this worker's :func:`study_problem`.
    :raises ValueError: naming the study and each difference.
    """
    recorded = study.user_attrs.get(PROBLEM_ATTR)
    if recorded is None:
        done = len(study.get_trials(deepcopy=False))
        if done:
            print(
                f"warning: study {study.study_name!r} has {done} trial(s) from before armait recorded a "
                "study's problem; they are taken to be this command's problem, unchecked",
                file=sys.stderr,
            )
        study.set_user_attr(PROBLEM_ATTR, problem)
        recorded = study.user_attrs.get(PROBLEM_ATTR)  # the one the storage kept, if another worker raced this one
    differences = problem_differences(recorded if isinstance(recorded, dict) else {}, problem)
    if differences:
        raise ValueError(
            f"study {study.study_name!r} was made for another problem ({'; '.join(differences)}): its trials would be "
            "ranked against this command's. Give this problem its own --study-name, or run with the study's settings"
        )


def default_journal_path(log_folder: str | Path, study_name: str) -> Path:
    """The default journal file of a study: ``<log_folder>/optuna/<study_name>.log``."""
    return Path(log_folder) / "optuna" / f"{study_name}.log"


def resolve_storage(flag: str | None) -> str | None:
    """The storage a worker uses: ``--storage`` when given, else ``$ARMAIT_STORAGE`` when set and not empty.

    :param flag: the ``--storage`` value, or ``None``.
    :return: the storage URL or journal path, or ``None`` for the default journal.
    """
    return flag if flag is not None else (os.environ.get(STORAGE_ENV) or None)


def storage_kind(url: str | Path) -> str:
    """``"journal"`` or ``"rdb"``: which storage ``url`` names, without opening it.

    :param url: a journal file path ending in ``.log``, or an SQLAlchemy URL (``postgresql://user@host/db``).
    :raises ValueError: naming ``url`` (its password redacted) when it is neither.
    """
    text = str(url)
    if "://" in text:
        # a URL, whatever it ends in: "postgresql://u:pw@host/db.log" is no journal path (that "path" would create a
        # folder named after the password)
        scheme = text.split(":", 1)[0].split("+", 1)[0]
        if scheme in _RDB_SCHEMES:
            return "rdb"
    elif text.endswith(".log"):
        return "journal"
    hint = ""
    if "://" not in text and "=" in text:
        hint = " (a libpq key=value string is no URL: write postgresql://user:password@host:port/db)"
    raise ValueError(
        f"storage must be a journal file ending in '.log' or an RDB URL ({', '.join(_RDB_SCHEMES)}), "
        f"got {redact_url(text)!r}{hint}"
    )


def make_storage(url: str | Path, options: StudyOptions | None = None) -> BaseStorage:
    """Open the storage named by ``url``.

    :param url: a journal file path ending in ``.log``, or an SQLAlchemy URL (``postgresql://user@host/db``).
    :param options: heartbeat settings for RDB storages.
    :return: a ``JournalStorage`` or an ``RDBStorage`` with heartbeats and retries of stale trials.
    :raises ValueError: naming ``url`` when it is neither.
    """
    options = options or StudyOptions()
    text = str(url)
    if storage_kind(text) == "journal":
        path = Path(text)
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    scheme = text.split(":", 1)[0].split("+", 1)[0]
    return RDBStorage(
        _with_postgres_driver(text),
        # a long study holds connections for hours; re-check them before use instead of failing a trial
        engine_kwargs={"pool_pre_ping": True} if scheme != "sqlite" else None,
        heartbeat_interval=options.heartbeat_interval,
        grace_period=options.grace_period,
        heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=options.max_retry),
    )


def check_storage(url: str) -> None:
    """Check, before any trial, that the storage ``url`` names can be used: a journal file's folder can be written, an
    RDB storage answers a connection. The connection creates nothing, so workers starting together still race only in
    :func:`join_study`, which absorbs the races.

    :param url: a journal file path ending in ``.log``, or an SQLAlchemy URL.
    :raises ValueError: naming the storage (its password redacted) and why it cannot be used.
    """
    from sqlalchemy import create_engine
    from sqlalchemy.exc import SQLAlchemyError

    from armait.outputs import check_output_folder

    if storage_kind(url) == "journal":
        if Path(url).is_dir():
            raise ValueError(f"storage {url!r} is a folder, not a journal file")
        check_output_folder(Path(url).parent, "the journal's folder")
        return
    scheme = url.split(":", 1)[0].split("+", 1)[0]
    engine = None
    try:
        # a server that drops packets would otherwise hold the worker for minutes
        engine = create_engine(
            _with_postgres_driver(url), connect_args={"connect_timeout": 10} if scheme == "postgresql" else {}
        )
        with engine.connect():
            pass
    except ImportError as error:
        # SQLAlchemy imports a URL's driver as it builds the engine; armait ships only PostgreSQL's (psycopg2)
        raise ValueError(
            f"cannot use the study storage {redact_url(url)}: its database driver {error.name or ''!r} is not "
            "installed (armait ships psycopg2 for postgresql:// only; for MySQL, pip install pymysql and use "
            "mysql+pymysql://)"
        ) from None
    except SQLAlchemyError as error:
        reason = str(getattr(error, "orig", None) or error).strip().splitlines()[0]
        raise ValueError(f"cannot reach the study storage {redact_url(url)}: {redact_text(reason)}") from None
    finally:
        if engine is not None:
            engine.dispose()


def _with_postgres_driver(url: str) -> str:
    """``postgresql://`` with the installed driver: SQLAlchemy 2.1 defaults to psycopg 3, armait ships psycopg2."""
    if url.startswith("postgresql://") and find_spec("psycopg") is None and find_spec("psycopg2") is not None:
        return "postgresql+psycopg2://" + url[len("postgresql://") :]
    return url


#: SQLSTATEs of a lost creation race (PostgreSQL): unique_violation, duplicate_table, duplicate_object, and the
#: deadlock and serialization failures concurrent DDL can end in; each means "retry", never "bad input"
_RACE_SQLSTATES = frozenset({"23505", "42P07", "42710", "40P01", "40001"})


def _lost_creation_race(error: BaseException) -> bool:
    """Whether ``error`` (or what caused it) is another worker creating the same tables or study first."""
    from sqlalchemy.exc import DBAPIError, IntegrityError

    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, (optuna.exceptions.DuplicatedStudyError, IntegrityError)):
            return True
        if isinstance(current, DBAPIError):
            code = getattr(current.orig, "pgcode", None)
            if code in _RACE_SQLSTATES or (code is None and "already exists" in str(current.orig).lower()):
                return True
        current = current.__cause__ or current.__context__
    return False


def join_study(
    storage_url: str,
    study_name: str,
    options: StudyOptions | None = None,
    *,
    direction: str = "maximize",
    sampler: optuna.samplers.BaseSampler | None = None,
    pruner: optuna.pruners.BasePruner | None = None,
    attempts: int = 10,
    backoff_s: float = 0.1,
) -> optuna.Study:
    """Create the study, or join it when another worker has: safe for workers that start at the same moment.

    On a new RDB database, workers that start together race to create Optuna's tables, enum types and schema
    version rows when they open the storage (``CREATE TYPE studydirection ...: duplicate key value``), then to
    create the study row. ``create_study(load_if_exists=True)`` absorbs only the study row's
    ``DuplicatedStudyError``; the losers of the first race get an ``IntegrityError`` (or "already exists"). Each lost
    race is retried after a random pause (so the retries do not collide again), by which time the winner has
    committed; after ``attempts`` tries the study is loaded, which fails with Optuna's own error if it still does not
    exist.

    :param storage_url: the storage (:func:`make_storage`).
    :param study_name: the study's name.
    :param options: heartbeat settings of RDB storages.
    :param direction: the objective's direction for a new study.
    :param sampler: this worker's sampler.
    :param pruner: this worker's pruner.
    :param attempts: how many creation races to retry.
    :param backoff_s: the mean pause before the first retry; it doubles with each retry, up to 2 s.
    :return: the study.
    """
    # the global `random` is seeded with the worker's --seed: workers with equal seeds would pause in lockstep
    jitter = random.SystemRandom()
    for attempt in range(attempts):
        try:
            return optuna.create_study(
                storage=make_storage(storage_url, options),
                study_name=study_name,
                sampler=sampler,
                pruner=pruner,
                direction=direction,
                load_if_exists=True,
            )
        except Exception as error:  # noqa: BLE001 - anything but a lost race is re-raised just below
            if not _lost_creation_race(error):
                raise
        time.sleep(jitter.uniform(0.5, 1.5) * min(backoff_s * 2**attempt, 2.0))
    return optuna.load_study(
        study_name=study_name, storage=make_storage(storage_url, options), sampler=sampler, pruner=pruner
    )


def fail_running_trials(study: optuna.Study) -> list[int]:
    """Mark every ``RUNNING`` trial of ``study`` ``FAIL``: the trials of killed workers on a journal storage.

    Optuna's journal has no heartbeat, so nothing else ever ends them, and a ``--max-total-trials`` budget keeps
    counting them. A live worker's running trial would be failed too (its result then cannot be told), so call this
    only when no other worker of the study is alive. Failed trials keep their parameters and count for no budget.

    :param study: the study.
    :return: the numbers of the trials it failed.
    """
    failed = []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        # skip_if_finished: the trial's worker may have ended it since get_trials; then it keeps its own state
        if study.tell(trial.number, state=TrialState.FAIL, skip_if_finished=True).state == TrialState.FAIL:
            failed.append(trial.number)
    return failed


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


def write_report(
    study: optuna.Study, out_dir: str | Path, stem: str, storage: str | Path | None = None
) -> dict[str, Path]:
    """Write the study's trials (CSV), a summary with the best trial (JSON and Markdown) and, when the study
    tunes ``attention_ratio``, a PNG of the objective against it. The command line and the storage are written with
    passwords redacted.

    :param study: the study.
    :param out_dir: folder of the report files.
    :param stem: file name without extension.
    :param storage: the study's storage, named in the report (it may not be on the command line: ``ARMAIT_STORAGE``).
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
        "storage": None if storage is None else redact_url(str(storage)),
        "command": redacted_command(),
    }
    paths = {"csv": out_dir / f"{stem}.csv", "json": out_dir / f"{stem}.json", "md": out_dir / f"{stem}.md"}
    study.trials_dataframe().to_csv(paths["csv"])
    write_json(paths["json"], summary, default=str)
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
    if summary["storage"] is not None:
        lines += [f"Storage: `{summary['storage']}`", ""]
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
