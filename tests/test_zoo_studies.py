"""Studies that know their problem and options checked up front (issue 39 items 6 and 12, issue 38's budget).

A study records its env id, env kwargs and budget, and refuses a worker with others; its name is a name, not a
path; tune's options, device and storage are refused before anything runs, with no password in the message. The
worker runs are rl-zoo's A2C on CartPole (a second or two a trial).
"""

from __future__ import annotations

from importlib.util import find_spec
from pathlib import Path
from types import SimpleNamespace

import optuna
import pytest

from armait.cli import main
from armait.zoo.experiment import ArmaitExperimentManager
from armait.zoo.hyperparams import dump_hyperparams
from armait.zoo.tune import (
    PROBLEM_ATTR,
    check_study_name,
    check_study_problem,
    default_study_name,
    make_storage,
    storage_kind,
    study_problem,
)
from armait_rag.redact import redact_argv, redact_text, redact_url


def _a2c_config(folder: Path) -> Path:
    path = folder / "a2c_cartpole.yml"
    dump_hyperparams(path, {"CartPole-v1": {"n_envs": 1, "n_timesteps": 1000, "policy": "MlpPolicy"}})
    return path


def _tune(folder: Path, *extra: str) -> list[str]:
    """``armait tune`` on the cheap CartPole/A2C study in ``folder`` (one trial of 200 steps, one evaluation)."""
    return [
        "tune", "--algo", "a2c", "--env", "CartPole-v1", "-conf", str(_a2c_config(folder)), "--study-name", "pole",
        "--n-trials", "1", "-n", "200", "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random",
        "--pruner", "none", "--seed", "0", "--num-threads", "1", "--verbose", "0", "-f", str(folder / "logs"), *extra,
    ]  # fmt: skip


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.startswith("armait tune: error: ") and "Traceback" not in err and "unexpected" not in err, err
    return err


def test_a_study_refuses_a_worker_with_another_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(_tune(tmp_path)) == 0
    journal = tmp_path / "logs" / "optuna" / "pole.log"
    study = optuna.load_study(study_name="pole", storage=make_storage(journal))
    assert study.user_attrs[PROBLEM_ATTR] == {
        "algo": "a2c",
        "env_id": "CartPole-v1",
        "env_kwargs": {},
        "eval_episodes": 1,
        "n_evaluations": 1,
        "n_timesteps": 200,
    }
    capsys.readouterr()
    # before: "Using an existing study", and the new trial was ranked against the old one
    assert main(_tune(tmp_path, "--env-kwargs", "sutton_barto_reward:True")) == 2
    err = _error(capsys)
    assert "study 'pole' was made for another problem" in err
    assert "env_kwargs.sutton_barto_reward: '(not set)' in the study, True here" in err
    assert main([*_tune(tmp_path), "-n", "400"]) == 2  # the last -n wins
    assert "n_timesteps: 200 in the study, 400 here" in _error(capsys)
    assert len(study.get_trials()) == 1
    # the same problem joins (--max-total-trials 1: no further trial runs)
    assert main([*_tune(tmp_path), "--max-total-trials", "1"]) == 0


def test_check_study_problem_records_then_compares() -> None:
    study = optuna.create_study(study_name="mec", direction="maximize")
    problem = study_problem("tgrpo", "armait/UavMec-v0", {"n_ues": 6, "area": (1.0, 2.0)}, 96, 1, 5)
    check_study_problem(study, problem)
    assert study.user_attrs[PROBLEM_ATTR]["env_kwargs"] == {"n_ues": 6, "area": [1.0, 2.0]}
    check_study_problem(study, problem)  # the same problem again: accepted
    other = study_problem("tgrpo", "armait/UavMec-v0", {"n_ues": 20, "area": (1.0, 2.0)}, 192, 1, 5)
    with pytest.raises(ValueError, match=r"study 'mec' was made for another problem") as refused:
        check_study_problem(study, other)
    assert "env_kwargs.n_ues: 6 in the study, 20 here" in str(refused.value)
    assert "n_timesteps: 96 in the study, 192 here" in str(refused.value)


def test_a_study_from_before_the_record_takes_the_next_problem_with_a_warning(
    capsys: pytest.CaptureFixture[str],
) -> None:
    study = optuna.create_study(study_name="old", direction="maximize")
    study.tell(study.ask(), 1.0)
    problem = study_problem("a2c", "CartPole-v1", None, 200, 1, 1)
    check_study_problem(study, problem)
    assert study.user_attrs[PROBLEM_ATTR] == problem
    assert "warning: study 'old' has 1 trial(s) from before armait recorded" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["../../x", "a/b", "..", ".hidden", "-rf", "", "x" * 101, "a b", "a..b"])
def test_a_study_name_is_a_name_not_a_path(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "work").mkdir()
    argv = _tune(tmp_path / "work")
    del argv[argv.index("--study-name") : argv.index("--study-name") + 2]
    argv.append(f"--study-name={name}")  # "=": "-rf" is a value here, not an option
    # before: --study-name ../../x wrote its journal two folders above logs/optuna
    assert main(argv) == 2
    assert "--study-name must be a name, not a path" in _error(capsys)
    assert sorted(path.name for path in tmp_path.rglob("*")) == ["a2c_cartpole.yml", "work"]
    with pytest.raises(ValueError, match="--study-name must be a name"):
        check_study_name(name)


def test_train_py_refuses_a_study_name_that_is_a_path(tmp_path: Path) -> None:
    from armait.zoo.experiment import run_train

    argv = ["--algo", "a2c", "--env", "CartPole-v1", "-conf", str(_a2c_config(tmp_path)), "-optimize"]
    with pytest.raises(ValueError, match=r"--study-name must be a name, not a path: .*; got '\.\./x'"):
        run_train([*argv, "--study-name", "../x", "-f", str(tmp_path / "logs")])
    with pytest.raises(ValueError, match="--n-jobs must be >= 1, got 0"):
        run_train([*argv, "--n-jobs", "0", "-f", str(tmp_path / "logs")])
    assert not (tmp_path / "logs").exists()


def test_the_default_study_name_is_a_name() -> None:
    assert default_study_name("tgrpo", "armait/UavMec-v0") == "tgrpo-armait-UavMec-v0"
    assert (
        check_study_name(default_study_name("ppo", "highway_env:highway-fast-v0")) == "ppo-highway_env-highway-fast-v0"
    )


@pytest.mark.parametrize(
    ("option", "value"),
    [("--n-jobs", "0"), ("--max-total-trials", "0"), ("--eval-episodes", "0"), ("--n-evaluations", "0")],
)
def test_tune_refuses_a_zero_option_up_front(
    option: str, value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*_tune(tmp_path), option, value]) == 2  # before: the study started (or hung, for --n-jobs 0)
    assert f"{option} must be >= 1, got 0" in _error(capsys)
    assert not (tmp_path / "logs").exists()


def test_tune_refuses_a_device_torch_does_not_have(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as raised:  # before: any string, failing inside the first trial
        main([*_tune(tmp_path), "--device", "gpu0"])
    assert raised.value.code == 2
    assert "argument --device: invalid choice: 'gpu0'" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_a_libpq_dsn_password_is_never_echoed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dsn = "host=127.0.0.1 port=1 user=armait password=hunter2 dbname=studies"
    assert main([*_tune(tmp_path), "--storage", dsn]) == 2
    err = _error(capsys)
    assert "hunter2" not in err and "password=***" in err and "postgresql://user:password@host:port/db" in err
    assert redact_url("host=h password='a b' dbname=x") == "host=h password=*** dbname=x"
    assert redact_text("connect failed: host=h PASSWORD = s3cret port=5, key=3") == (
        "connect failed: host=h PASSWORD = *** port=5, key=3"
    )
    assert redact_argv(["--storage", dsn]) == ["--storage", dsn.replace("hunter2", "***")]


def test_a_postgres_url_ending_in_log_is_no_journal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    url = "postgresql://armait:hunter2@127.0.0.1:1/studies.log"
    assert storage_kind(url) == "rdb"
    # before: taken for a journal path, it made the folder "postgresql:/armait:hunter2@127.0.0.1:1" here
    assert main([*_tune(tmp_path), "--storage", url]) == 2
    err = _error(capsys)
    assert "cannot reach the study storage postgresql://armait:***@127.0.0.1:1/studies.log" in err
    assert "hunter2" not in err
    assert sorted(path.name for path in tmp_path.iterdir()) == ["a2c_cartpole.yml"]
    with pytest.raises(ValueError, match="RDB URL"):
        storage_kind("redis://host/x.log")


@pytest.mark.skipif(find_spec("pymysql") is not None, reason="pymysql is installed: MySQL URLs work")
def test_a_mysql_url_without_its_driver_says_what_to_install(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = "mysql+pymysql://armait:hunter2@127.0.0.1:1/studies"
    assert main([*_tune(tmp_path), "--storage", url]) == 2  # before: "unexpected ModuleNotFoundError"
    err = _error(capsys)
    assert "database driver 'pymysql' is not installed" in err and "pip install pymysql" in err
    assert "hunter2" not in err


def test_a_tgrpo_study_below_one_round_is_refused_naming_the_smallest_budget(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["tune", "--env", "armait/UavMec-v0", "--n-trials", "1", "-n", "8", "--n-evaluations", "1"]
    argv += ["--eval-episodes", "1", "--num-threads", "1", "--verbose", "0", "-f", str(tmp_path / "logs")]
    argv += ["--env-kwargs", "n_ues:10", "n_slots:10", "-params", "n_envs:4", "group_size:2"]
    # before: every trial trained a whole round of 4 x 10 = 40 steps for the 8 asked (256 x 60 at the YAML's n_envs)
    assert main(argv) == 2
    err = _error(capsys)
    assert "-n 8: one T-GRPO round of armait/UavMec-v0 is n_envs 4 x 10 steps = 40 env steps" in err
    assert "pass -n 40 or more" in err
    assert not (tmp_path / "logs" / "optuna").exists()  # no study was made


def _fitted(n_timesteps: int, n_envs: int, horizon: int, fixed: bool = False, algo: str = "tgrpo") -> SimpleNamespace:
    """What :meth:`ArmaitExperimentManager._fit_trial_budget` leaves of a study's trial settings (no env is built)."""
    manager = SimpleNamespace(
        algo=algo,
        n_timesteps=n_timesteps,
        n_envs=n_envs,
        env_name=SimpleNamespace(gym_id="armait/UavMec-v0"),
        custom_hyperparams={"n_envs": n_envs} if fixed else {},
        _tgrpo_horizon=lambda: horizon,
    )
    ArmaitExperimentManager._fit_trial_budget(manager)  # type: ignore[arg-type]
    return manager


@pytest.mark.parametrize(
    ("n_timesteps", "n_envs", "fitted_envs", "fitted_steps"),
    [
        (512, 256, 8, 480),  # the MEC smoke study: before, each trial trained 2 rounds of 256 x 60 = 30,720 steps
        (20_000, 256, 256, 15_360),  # one whole round, not the second that SB3 would start at 15,360 < 20,000
        (30_720, 256, 256, 30_720),  # whole rounds already
        (125, 256, 2, 120),  # the smallest study: one group of 2 envs
    ],
)
def test_a_tgrpo_trial_trains_whole_rounds_within_its_budget(
    n_timesteps: int, n_envs: int, fitted_envs: int, fitted_steps: int
) -> None:
    manager = _fitted(n_timesteps, n_envs, horizon=60)
    assert (manager.n_envs, manager.n_timesteps) == (fitted_envs, fitted_steps)
    assert manager.n_timesteps <= n_timesteps and manager.n_timesteps % (manager.n_envs * 60) == 0


def test_a_tgrpo_study_below_two_envs_or_a_fixed_round_is_refused() -> None:
    with pytest.raises(ValueError, match=r"-n 100: .* pass -n 120 or more: the smallest round is one group of 2 envs"):
        _fitted(100, 256, horizon=60)
    with pytest.raises(ValueError, match=r"pass -n 2560 or more, or fewer envs \(-params n_envs:K, 2 <= K <= 51\)"):
        _fitted(512, 256, horizon=10, fixed=True)
    # another algorithm's study is rl-zoo's business
    assert _fitted(512, 256, horizon=60, algo="ppo").n_envs == 256
