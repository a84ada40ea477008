"""Optuna studies through train.py / ``armait tune``: a 3-trial T-GRPO study and its report, ``--trial-id 0``, two
workers on one journal file, two workers on PostgreSQL, four workers started together on new PostgreSQL studies, a
worker killed with SIGKILL mid-trial, ``--fail-stale`` on a journal, and a storage password that appears in no file,
study attribute or output.

The worker tests run rl-zoo's A2C sampler on CartPole (cheap trials); what they test is the storage protocol.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from armait.zoo.hyperparams import dump_hyperparams
from armait.zoo.tune import StudyOptions, make_storage

REPO = Path(__file__).resolve().parents[1]
POSTGRES_URL = os.environ.get("ARMAIT_TEST_POSTGRES", "postgresql://postgres@127.0.0.1:5432/test")
SMALL_DATA_COLLECTION = ["--env-kwargs", "n_devices:8", "max_devices:8"]
TGRPO_TINY = ["-params", "n_envs:4", "n_steps:12", "batch_size:64", "n_epochs:1"]


def _postgres_reason() -> str | None:
    try:
        import psycopg2

        psycopg2.connect(POSTGRES_URL.replace("+psycopg2", ""), connect_timeout=2).close()
    except Exception as error:  # any failure to connect means: skip
        return f"PostgreSQL not reachable at {POSTGRES_URL}: {str(error).strip()}"
    return None


def _study(storage: str, name: str) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=make_storage(storage))


def _states(study: optuna.Study) -> dict[TrialState, list[optuna.trial.FrozenTrial]]:
    grouped: dict[TrialState, list[optuna.trial.FrozenTrial]] = {state: [] for state in TrialState}
    for trial in study.get_trials(deepcopy=False):
        grouped[trial.state].append(trial)
    return grouped


def test_three_trial_study_report_and_trial_id_zero(tmp_path: Path) -> None:
    from armait.cli import main
    from armait.zoo.enjoy import read_run_config
    from armait.zoo.experiment import run_train

    argv = ["tune", "--env", "armait/UavDataCollection-v0", "--n-trials", "3", "-n", "96", "--n-evaluations", "1"]
    argv += ["--eval-episodes", "1", "--sampler", "random", "--seed", "0", "--num-threads", "1", "-f", str(tmp_path)]
    assert main([*argv, "--verbose", "0", *SMALL_DATA_COLLECTION, *TGRPO_TINY]) == 0

    journal = tmp_path / "optuna" / "tgrpo-armait-UavDataCollection-v0.log"  # the default storage
    study = _study(str(journal), "tgrpo-armait-UavDataCollection-v0")
    trials = study.get_trials(states=[TrialState.COMPLETE])
    assert len(trials) == 3
    for trial in trials:
        assert round(trial.params["attention_ratio"], 1) == pytest.approx(trial.params["attention_ratio"])
        assert 4 % trial.params["group_size"] == 0

    report = tmp_path / "tgrpo" / "report_tgrpo-armait-UavDataCollection-v0"
    summary = json.loads(report.with_suffix(".json").read_text())
    assert summary["best_trial"]["number"] == study.best_trial.number
    assert summary["best_trial"]["value"] == pytest.approx(study.best_trial.value)
    assert summary["states"]["COMPLETE"] == 3
    assert report.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"Best trial: #{study.best_trial.number}" in report.with_suffix(".md").read_text()

    # --trial-id 0 must load trial 0 (rl-zoo alone skips it: `if self.trial_id:`)
    retrain = ["--algo", "tgrpo", "--env", "armait/UavDataCollection-v0", "--trial-id", "0", "-n", "48"]
    retrain += ["-f", str(tmp_path / "retrain"), "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"]
    retrain += ["--storage", str(journal), "--study-name", "tgrpo-armait-UavDataCollection-v0"]
    assert run_train([*retrain, *SMALL_DATA_COLLECTION, *TGRPO_TINY]) == 0
    saved = read_run_config(
        tmp_path / "retrain" / "tgrpo" / "armait-UavDataCollection-v0_1" / "armait-UavDataCollection-v0" / "config.yml"
    )
    trial0 = study.trials[0].params
    assert saved["learning_rate"] == pytest.approx(trial0["learning_rate"])
    assert saved["group_size"] == trial0["group_size"] and saved["kl_coef"] == pytest.approx(trial0["kl_coef"])
    assert saved["policy_kwargs"]["attention_ratio"] == pytest.approx(trial0["attention_ratio"])
    assert saved["policy_kwargs"]["n_layers"] == trial0["n_layers"]
    assert saved["policy_kwargs"]["n_heads"] == 8  # the YAML's untuned key survives the trial's policy_kwargs


def _a2c_config(folder: Path) -> Path:
    path = folder / "a2c_cartpole.yml"
    dump_hyperparams(path, {"CartPole-v1": {"n_envs": 1, "n_timesteps": 1000, "policy": "MlpPolicy"}})
    return path


def _tune_args(
    folder: Path, storage: str | None, study_name: str, n_trials: int, seed: int, steps: int = 1000
) -> list[str]:
    """``armait tune`` arguments of the cheap CartPole/A2C study (heartbeat 1 s, stale after 2 s); ``storage=None``
    leaves ``--storage`` out."""
    return [
        "tune", "--algo", "a2c", "--env", "CartPole-v1", "-conf", str(_a2c_config(folder)),
        *(["--storage", storage] if storage is not None else []), "--study-name", study_name,
        "--n-trials", str(n_trials), "-n", str(steps), "--n-evaluations", "1", "--eval-episodes", "2",
        "--sampler", "random", "--pruner", "none", "--seed", str(seed), "--num-threads", "1", "--verbose", "0",
        "--heartbeat-interval", "1", "--grace-period", "2", "-f", str(folder / f"logs{seed}"),
    ]  # fmt: skip


def _worker(
    folder: Path, storage: str | None, study_name: str, n_trials: int, seed: int, steps: int = 1000
) -> list[str]:
    """An ``armait tune`` worker process on the cheap CartPole/A2C study (see :func:`_tune_args`)."""
    return [sys.executable, "-m", "armait.cli", *_tune_args(folder, storage, study_name, n_trials, seed, steps)]


def _run_two_workers(folder: Path, storage: str, study_name: str) -> None:
    workers = [subprocess.Popen(_worker(folder, storage, study_name, 2, seed), cwd=REPO) for seed in (1, 2)]
    assert [worker.wait(timeout=300) for worker in workers] == [0, 0]
    grouped = _states(_study(storage, study_name))
    # each worker runs exactly its 2 trials, so 4 complete trials mean both took part in the one study
    assert len(grouped[TrialState.COMPLETE]) == 4
    assert sorted(trial.number for trial in grouped[TrialState.COMPLETE]) == [0, 1, 2, 3]


def test_two_workers_share_one_journal_study(tmp_path: Path) -> None:
    _run_two_workers(tmp_path, str(tmp_path / "shared.log"), "shared")


@pytest.mark.service
def test_two_workers_share_one_postgres_study(tmp_path: Path) -> None:
    reason = _postgres_reason()
    if reason:
        pytest.skip(reason)
    name = f"armait-test-{uuid.uuid4().hex[:12]}"
    try:
        _run_two_workers(tmp_path, POSTGRES_URL, name)
    finally:
        with contextlib.suppress(KeyError):
            optuna.delete_study(study_name=name, storage=make_storage(POSTGRES_URL))


def _has_heartbeat(storage: str, trial: optuna.trial.FrozenTrial) -> bool:
    """Whether an RDB storage holds a heartbeat of ``trial`` (always True for a journal, which keeps none)."""
    rdb = make_storage(storage)
    if not isinstance(rdb, optuna.storages.RDBStorage):
        return True
    import sqlalchemy

    query = sqlalchemy.text("SELECT 1 FROM trial_heartbeats WHERE trial_id = :trial_id")
    with rdb.engine.connect() as connection:
        return connection.execute(query, {"trial_id": trial._trial_id}).first() is not None


def _wait_for_running_trial(storage: str, name: str, worker: subprocess.Popen, timeout: float = 300.0) -> None:
    """Block until the worker has completed a trial and started the next one, and (RDB) that one has sent its first
    heartbeat: a trial killed before its first heartbeat has none to go stale, so no worker would ever fail it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert worker.poll() is None, "the worker ended before it could be killed"
        try:
            grouped = _states(_study(storage, name))
        except KeyError:  # the worker has not created the study yet
            grouped = {}
        running = grouped.get(TrialState.RUNNING, [])
        if grouped and grouped[TrialState.COMPLETE] and running and _has_heartbeat(storage, running[0]):
            return
        time.sleep(0.05)
    raise AssertionError("no trial started (with a heartbeat) after a completed one")


@pytest.mark.parametrize(
    "backend",
    [
        "sqlite",  # an RDB storage with heartbeats that needs no server: the default-run case
        pytest.param("journal", marks=pytest.mark.slow),
        pytest.param("postgres", marks=[pytest.mark.service, pytest.mark.slow]),
    ],
)
def test_sigkilled_worker_loses_no_completed_trial(tmp_path: Path, backend: str) -> None:
    if backend == "postgres" and (reason := _postgres_reason()):
        pytest.skip(reason)
    storage = {
        "sqlite": f"sqlite:///{tmp_path / 'study.db'}",
        "journal": str(tmp_path / "study.log"),
        "postgres": POSTGRES_URL,
    }[backend]
    name = f"killed-{uuid.uuid4().hex[:12]}"
    try:
        # the survivor's budget too: a study refuses a worker whose trials would train another number of steps
        victim = subprocess.Popen(_worker(tmp_path, storage, name, 100, seed=1), cwd=REPO)
        try:
            _wait_for_running_trial(storage, name, victim)
        finally:
            os.kill(victim.pid, signal.SIGKILL)
            victim.wait(timeout=30)
        before = _states(_study(storage, name))
        completed = {trial.number: trial.value for trial in before[TrialState.COMPLETE]}
        (killed,) = before[TrialState.RUNNING]
        # Let the killed trial's last heartbeat age past the 2 s grace period, so the survivor's first stale check
        # sees it whatever the machine's speed (a fast start could otherwise look at it while it is still fresh).
        time.sleep(3.0)

        survivor = subprocess.run(_worker(tmp_path, storage, name, 2, seed=2), cwd=REPO, timeout=300)
        assert survivor.returncode == 0
        after = _states(_study(storage, name))
        values = {trial.number: trial.value for trial in after[TrialState.COMPLETE]}
        assert {number: values.get(number) for number in completed} == completed  # nothing completed was lost
        assert len(values) == len(completed) + 2  # and the study went on
        if backend == "journal":
            # Optuna's journal has no heartbeat: the killed trial stays RUNNING (docs/training.md)
            assert [trial.number for trial in after[TrialState.RUNNING]] == [killed.number]
            return
        # RDB heartbeats: the stale trial was failed and its parameters re-run by the surviving worker
        assert [trial.number for trial in after[TrialState.FAIL]] == [killed.number]
        (retry,) = [trial for trial in after[TrialState.COMPLETE] if trial.system_attrs.get("failed_trial") is not None]
        assert retry.system_attrs["failed_trial"] == killed.number
        # the retry re-uses every parameter the killed trial had drawn (and draws the ones it had not reached yet)
        assert killed.params.items() <= retry.params.items()
    finally:
        if backend == "postgres":
            optuna.delete_study(study_name=name, storage=make_storage(POSTGRES_URL))


def test_storage_and_options_validation(tmp_path: Path) -> None:
    assert type(make_storage(tmp_path / "a" / "s.log")).__name__ == "JournalStorage"
    rdb = make_storage(f"sqlite:///{tmp_path / 's.db'}", StudyOptions(heartbeat_interval=5, grace_period=11))
    assert rdb.get_heartbeat_interval() == 5 and rdb.grace_period == 11
    with pytest.raises(ValueError, match="storage"):
        make_storage("redis://localhost")
    with pytest.raises(ValueError, match="grace_period"):
        StudyOptions(heartbeat_interval=10, grace_period=5)
    with pytest.raises(ValueError, match="heartbeat_interval"):
        StudyOptions(heartbeat_interval=0)


# A worker process that runs one `armait tune` (in process) per repetition, each as soon as the test releases it:
# the heavy imports (torch and its dynamo, SB3, rl-zoo, Optuna) happen once, before the first release, so the
# workers of a repetition reach the study's creation together instead of as the 2-core machine's scheduler starts
# them, and five repetitions cost one start-up.
_REPEATING_WORKER = """
import gc, json, sys, time, traceback
from pathlib import Path
import torch._dynamo
import rl_zoo3.train
import armait.zoo.experiment
from armait.cli import main
folder, index, repetitions = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
(folder / f"ready{index}").touch()
for repetition in range(repetitions):
    go = folder / f"go{repetition}.json"
    while not go.exists():
        time.sleep(0.005)
    try:
        status = main(json.loads(go.read_text())[index])
    except BaseException:
        traceback.print_exc()
        status = 1
    gc.collect()  # drop the repetition's storage, and with it its database connections
    (folder / f"status{repetition}-{index}").write_text(str(status))
"""


def _wait_for_files(paths: list[Path], workers: list[subprocess.Popen], timeout: float = 600.0) -> None:
    """Block until every path exists; fail at once if a worker ended early, or after a generous timeout."""
    deadline = time.monotonic() + timeout
    while not all(path.exists() for path in paths):
        ended = [number for number, worker in enumerate(workers) if worker.poll() is not None]
        assert not ended and time.monotonic() < deadline, f"workers {ended} ended or hung before {paths}"
        time.sleep(0.02)


@contextlib.contextmanager
def _fresh_postgres_schema() -> Iterator[str]:
    """The PostgreSQL URL with a new, empty schema first on its search path: Optuna's tables, enum types and
    version rows must then be created by the workers themselves, the race a new database has (the shared test
    database keeps its tables after the first run). Falls back to the plain URL without the CREATE privilege."""
    import psycopg2
    from sqlalchemy.engine import make_url

    schema = f"armait_race_{uuid.uuid4().hex[:12]}"
    connection = psycopg2.connect(POSTGRES_URL.replace("+psycopg2", ""), connect_timeout=5)
    connection.autocommit = True
    try:
        try:
            with connection.cursor() as cursor:
                cursor.execute(f'CREATE SCHEMA "{schema}"')
        except psycopg2.Error:
            yield POSTGRES_URL
            return
        url = make_url(POSTGRES_URL).update_query_dict({"options": f"-csearch_path={schema}"})
        try:
            yield url.render_as_string(hide_password=False)
        finally:
            # a leftover schema is harmless; a cleanup that waits forever on a lock is not
            with connection.cursor() as cursor, contextlib.suppress(psycopg2.errors.LockNotAvailable):
                cursor.execute("SET lock_timeout = '120s'")
                cursor.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    finally:
        connection.close()


@pytest.mark.service
@pytest.mark.slow  # about 60 s of racing workers; the default run keeps the two-worker PostgreSQL and journal tests
def test_four_workers_started_together_all_join_one_new_postgres_study(tmp_path: Path) -> None:
    reason = _postgres_reason()
    if reason:
        pytest.skip(reason)
    n_workers, repetitions = 4, 5
    command = [sys.executable, "-c", _REPEATING_WORKER, str(tmp_path)]
    workers = [subprocess.Popen([*command, str(k), str(repetitions)], cwd=REPO) for k in range(n_workers)]
    try:
        _wait_for_files([tmp_path / f"ready{k}" for k in range(n_workers)], workers)
        for repetition in range(repetitions):
            name = f"together-{uuid.uuid4().hex[:12]}"
            with _fresh_postgres_schema() as storage:
                folder = tmp_path / f"run{repetition}"
                seeds = [repetition * n_workers + k + 1 for k in range(n_workers)]
                argvs = [_tune_args(folder, storage, name, 1, seed=seed, steps=64) for seed in seeds]
                staged = tmp_path / f"go{repetition}.tmp"
                staged.write_text(json.dumps(argvs))
                staged.replace(tmp_path / f"go{repetition}.json")  # atomic: all workers read the whole file
                statuses = [tmp_path / f"status{repetition}-{k}" for k in range(n_workers)]
                _wait_for_files(statuses, workers)
                assert [path.read_text() for path in statuses] == ["0"] * n_workers, f"repetition {repetition}"
                study_storage = make_storage(storage)
                if storage != POSTGRES_URL:  # a schema of its own: the workers made exactly one study in it
                    assert optuna.get_all_study_names(study_storage) == [name]
                grouped = _states(optuna.load_study(study_name=name, storage=study_storage))
                # one trial per worker, numbered 0..3 in one study: every worker joined the same study
                assert sorted(trial.number for trial in grouped[TrialState.COMPLETE]) == list(range(n_workers))
                if storage == POSTGRES_URL:
                    optuna.delete_study(study_name=name, storage=study_storage)
                del study_storage
                gc.collect()  # close this process's connections before the schema is dropped
        assert [worker.wait(timeout=120) for worker in workers] == [0] * n_workers
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
                worker.wait(timeout=30)


def _with_password(url: str, password: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).set(password=password).render_as_string(hide_password=False)


@pytest.mark.service
def test_no_storage_password_in_files_study_attributes_or_output(tmp_path: Path) -> None:
    reason = _postgres_reason()
    if reason:
        pytest.skip(reason)
    from sqlalchemy.engine import make_url

    # a server with password auth needs the configured one; trust auth ignores any (the URL still carries it)
    password = make_url(POSTGRES_URL).password or "s3cret-" + uuid.uuid4().hex[:8]
    url = _with_password(POSTGRES_URL, password)
    redacted_netloc = f"{make_url(url).username}:***@{make_url(url).host}"
    name = f"secret-{uuid.uuid4().hex[:12]}"
    unused_journal = tmp_path / "from-env.log"
    runs = {
        # the flag wins over ARMAIT_STORAGE
        "flag": (_worker(tmp_path, url, name, 1, seed=1, steps=64), str(unused_journal)),
        # the URL only in the environment, off the command line
        "env": (_worker(tmp_path, None, name, 1, seed=2, steps=64), url),
        # retraining trial 0 writes rl-zoo's args.yml and command.txt into the run folder
        "retrain": (
            [sys.executable, "train.py", "--algo", "a2c", "--env", "CartPole-v1", "-conf", str(_a2c_config(tmp_path)),
             "--trial-id", "0", "--storage", url, "--study-name", name, "-n", "64", "--eval-freq", "-1",
             "--num-threads", "1", "-f", str(tmp_path / "retrain")],
            None,
        ),
    }  # fmt: skip
    try:
        for label, (command, environment) in runs.items():
            env = {key: value for key, value in os.environ.items() if key != "ARMAIT_STORAGE"}
            if environment is not None:
                env["ARMAIT_STORAGE"] = environment
            done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
            output = done.stdout + done.stderr
            assert done.returncode == 0, f"{label}: {output[-3000:]}"
            assert password not in output, label
            assert redacted_netloc in output, label  # the URL is printed, only without its password
        assert not unused_journal.exists()

        study = _study(url, name)
        assert len(study.get_trials(states=[TrialState.COMPLETE])) == 2  # the flag and the env worker both joined
        assert redacted_netloc in study.user_attrs["command"]
        assert not [key for key, value in study.user_attrs.items() if password in str(value)]
        storage = make_storage(url)
        attributes = [storage.get_study_system_attrs(storage.get_study_id_from_name(name))]
        attributes += [attrs for trial in study.trials for attrs in (trial.user_attrs, trial.system_attrs)]
        assert not [attrs for attrs in attributes if password in json.dumps(attrs, default=str)]

        written = {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()}
        assert not [path for path, data in written.items() if password.encode() in data]
        # ... while the files that name the storage do name it
        reports = sorted(tmp_path.glob("logs*/a2c/report_*.*"))
        assert {path.suffix for path in reports} >= {".md", ".json"}
        for path in [
            *reports,
            *tmp_path.glob("retrain/a2c/*/*/args.yml"),
            *tmp_path.glob("retrain/a2c/*/*/command.txt"),
        ]:
            if path.suffix != ".csv":
                assert redacted_netloc in path.read_text(), path
        assert len(list(tmp_path.glob("retrain/a2c/*/*/args.yml"))) == 1
    finally:
        with contextlib.suppress(KeyError):
            optuna.delete_study(study_name=name, storage=make_storage(POSTGRES_URL))


def test_fail_stale_frees_a_killed_workers_trial_budget_on_a_journal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from armait.cli import main

    storage, name = str(tmp_path / "journal.log"), "stale"
    study = optuna.create_study(storage=make_storage(storage), study_name=name, direction="maximize")
    stale = study.ask()  # what a SIGKILLed worker leaves: a trial RUNNING forever (a journal has no heartbeat)
    budget = [*_tune_args(tmp_path, storage, name, 5, seed=1, steps=64), "--max-total-trials", "2"]

    # without --fail-stale the dead trial keeps counting: 1 of the 2 budgeted trials runs, and a rerun runs none
    for _ in range(2):
        assert main(budget) == 0
        grouped = _states(_study(storage, name))
        assert (len(grouped[TrialState.RUNNING]), len(grouped[TrialState.COMPLETE])) == (1, 1)
    assert "--fail-stale" not in capsys.readouterr().out

    assert main([*budget, "--fail-stale"]) == 0
    assert f"marked 1 RUNNING trial(s) of study '{name}' FAIL (trials {stale.number})" in capsys.readouterr().out
    grouped = _states(_study(storage, name))
    assert [trial.number for trial in grouped[TrialState.FAIL]] == [stale.number]
    assert not grouped[TrialState.RUNNING]
    assert len(grouped[TrialState.COMPLETE]) == 2  # the whole budget ran, none of it lost to the dead trial
