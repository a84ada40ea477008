"""Optuna studies through train.py / ``armait tune``: a 3-trial T-GRPO study and its report, ``--trial-id 0``, two
workers on one journal file, two workers on PostgreSQL, and a worker killed with SIGKILL mid-trial.

The worker tests run rl-zoo's A2C sampler on CartPole (cheap trials); what they test is the storage protocol.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from sb3_tgrpo.zoo.hyperparams import dump_hyperparams
from sb3_tgrpo.zoo.tune import StudyOptions, make_storage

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
    from sb3_tgrpo.zoo.cli import main
    from sb3_tgrpo.zoo.enjoy import read_run_config
    from sb3_tgrpo.zoo.experiment import run_train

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


def _worker(folder: Path, storage: str, study_name: str, n_trials: int, seed: int, steps: int = 1000) -> list[str]:
    """An ``armait tune`` worker on the cheap CartPole/A2C study (heartbeat 1 s, stale after 2 s)."""
    return [
        sys.executable, "-m", "sb3_tgrpo.zoo.cli", "tune", "--algo", "a2c", "--env", "CartPole-v1",
        "-conf", str(_a2c_config(folder)), "--storage", storage, "--study-name", study_name,
        "--n-trials", str(n_trials), "-n", str(steps), "--n-evaluations", "1", "--eval-episodes", "2",
        "--sampler", "random", "--pruner", "none", "--seed", str(seed), "--num-threads", "1", "--verbose", "0",
        "--heartbeat-interval", "1", "--grace-period", "2", "-f", str(folder / f"logs{seed}"),
    ]  # fmt: skip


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


def _wait_for_running_trial(storage: str, name: str, worker: subprocess.Popen, timeout: float = 120.0) -> None:
    """Block until the worker has completed a trial and started the next one."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert worker.poll() is None, "the worker ended before it could be killed"
        try:
            grouped = _states(_study(storage, name))
        except KeyError:  # the worker has not created the study yet
            grouped = {}
        if grouped and grouped[TrialState.COMPLETE] and grouped[TrialState.RUNNING]:
            return
        time.sleep(0.05)
    raise AssertionError("no trial started after a completed one")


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
        victim = subprocess.Popen(_worker(tmp_path, storage, name, 100, seed=1, steps=3000), cwd=REPO)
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
