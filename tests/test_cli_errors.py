"""Every ``armait`` command reports a bad input or argument as ``armait <command>: error: ...`` on stderr, exit 2."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from armait.cli import build_parser, main

#: A config file rl-zoo would eval() into a call: check_literal refuses it before training starts.
NOT_LITERAL = 'armait/UavMec-v0:\n  n_timesteps: 10\n  policy_kwargs: "dict(activation_fn=nn.ReLU)"\n'

#: command -> arguments with one bad input (a file that is wrong, missing or in the way); ``{tmp}`` is a folder,
#: ``{file}`` a regular file, ``{bad_yml}`` a config with a non-literal value.
BAD_INPUTS = {
    "plan": ["Dispatch 4 UAVs to collect data from 50 IoT devices", "-o", "{file}"],
    "ingest": ["--qdrant-path", "{file}"],
    "run": ["--out", "{tmp}/out", "--qdrant-path", "{file}"],
    "demo": ["--out", "{tmp}/out", "--qdrant-path", "{file}"],
    "train": ["--algo", "a2c", "--env", "armait/UavMec-v0", "-conf", "{bad_yml}", "-f", "{tmp}/logs"],
    "tune": ["--algo", "a2c", "--env", "armait/UavMec-v0", "-conf", "{tmp}/missing.yml", "-f", "{tmp}/logs"],
    "enjoy": ["-f", "{tmp}/no-runs"],
    "solve": ["--instances", "{file}", "--json", "{tmp}/out.json"],
    "train-planner": ["--recipe", "no-such-recipe", "--out", "{tmp}/run"],
    "set-prior": ["{file}", "--distance-bias", "1", "--out", "{tmp}/out.pt"],
    "reproduce": ["table5", "--out", "{file}"],
}


def _args(template: list[str], tmp_path: Path) -> list[str]:
    (tmp_path / "file.txt").write_text("not a folder, not JSON\n")
    (tmp_path / "bad.yml").write_text(NOT_LITERAL)
    names = {"tmp": str(tmp_path), "file": str(tmp_path / "file.txt"), "bad_yml": str(tmp_path / "bad.yml")}
    return [argument.format(**names) for argument in template]


def test_every_command_has_a_bad_input_case() -> None:
    assert set(build_parser().commands) == set(BAD_INPUTS)


@pytest.mark.parametrize("command", list(BAD_INPUTS))
def test_bad_input_is_an_error_line_and_exit_2(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)  # whatever a command writes by default lands here
    status = main([command, *_args(BAD_INPUTS[command], tmp_path)])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("Loading weights")]  # the embedder's bar
    assert status == 2, err
    assert lines and lines[0].startswith(f"armait {command}: error: "), err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", [name for name in BAD_INPUTS if name != "train"])
def test_bad_argument_is_an_error_line_and_exit_2(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as raised:
        main([command, "--no-such-option", "1"])
    err = capsys.readouterr().err
    assert raised.value.code == 2
    assert err.startswith(f"armait {command}: error: "), err  # unrecognized, or a required one missing


def test_train_passes_its_options_to_rl_zoo(capsys: pytest.CaptureFixture[str]) -> None:
    """rl-zoo parses ``armait train``'s options: its usage comes first, then the same error line."""
    with pytest.raises(SystemExit) as raised:
        main(["train", "--algo", "no-such-algo"])
    assert raised.value.code == 2
    assert "armait train: error: argument --algo: invalid choice" in capsys.readouterr().err


def test_console_script_enjoy_without_a_run_has_no_traceback(tmp_path: Path) -> None:
    """The case that printed a traceback: ``armait enjoy`` with no run, through the installed program."""
    program = Path(sys.executable).with_name("armait")
    command = [str(program)] if program.is_file() else [sys.executable, "-m", "armait.cli"]
    env = {**os.environ, "HAYSTACK_TELEMETRY_ENABLED": "False"}
    result = subprocess.run(
        [*command, "enjoy", "-f", str(tmp_path)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("armait enjoy: error: no run of tgrpo"), result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""


# ------------------------------------------------------------------ issue 26: refused up front, one line each
def error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The one stderr line of a refused ``armait <command>``, checked to have the error form."""
    err = capsys.readouterr().err
    assert err.startswith(f"armait {command}: error: ") and len(err.splitlines()) == 1, err
    assert "Traceback" not in err and "unexpected" not in err, err
    return err


def test_ctrl_c_while_the_commands_load_is_no_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def interrupted() -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("armait.cli.build_parser", interrupted)
    assert main(["plan", "x"]) == 130  # before: a KeyboardInterrupt traceback
    assert capsys.readouterr().err == "armait: interrupted\n"


@pytest.mark.parametrize(
    ("assignment", "words"),
    [
        ("policy.n_layers=100000", "--set policy.n_layers=100000 is above its upper bound 48"),
        ("policy.d_model=1000000", "--set policy.d_model=1000000 is above its upper bound 1024"),
        ("policy.n_layers=0", "--set policy.n_layers must be an integer >= 1"),
        ("tgrpo.n_epochs=1000000000", "--set tgrpo.n_epochs=1000000000 is above its upper bound 1000"),
        ("tgrpo.bogus=1", "--set 'tgrpo.bogus': unknown tgrpo key"),
        ("env.n_devices=99999", "--set env.n_devices=99999 is above its upper bound 5000"),
    ],
)
def test_train_planner_refuses_a_bad_set_before_building_anything(
    assignment: str, words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    # before: 100,000 layers reached 15 GB and still ran at 120 s; the others ended in "unexpected ..."
    assert main(["train-planner", "--recipe", "dc50-l6", "--out", str(out), "--set", assignment]) == 2
    assert words in error_line(capsys, "train-planner")
    assert not out.exists()


def test_train_planner_refuses_an_out_under_a_file_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "a-file").write_text("")
    out = tmp_path / "a-file" / "run"
    assert main(["train-planner", "--recipe", "dc50-l6", "--out", str(out), "--timesteps", "1"]) == 2
    assert "is a file, not a folder" in error_line(capsys, "train-planner")  # before: "File exists" after PyVRP


def test_train_planner_names_the_missing_stage_before_making_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # init_from is relative to the working directory, which holds no runs/
    assert main(["train-planner", "--recipe", "dc100-l6", "--out", "runs/dc100-l6", "--timesteps", "1"]) == 2
    line = error_line(capsys, "train-planner")
    assert "init_from 'runs/dc50-l6/planner.pt' is not a file" in line and "--recipe dc50-l6" in line
    assert not (tmp_path / "runs").exists()


def test_reproduce_refuses_a_seed_numpy_cannot_take(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["reproduce", "table5", "--dry-run", "--out", str(tmp_path / "r"), "--seeds", "99999999999999999999999"]
    assert main(argv) == 2  # before: accepted, and the run failed naming no option
    assert "--seeds must be distinct integers in [0, 2^32 - 1]" in error_line(capsys, "reproduce")


def test_tune_refuses_no_trials(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--env", "armait/UavMec-v0", "--n-trials", "0", "-f", str(tmp_path / "logs")]) == 2
    assert "--n-trials must be >= 1, got 0" in error_line(capsys, "tune")  # before: exit 0, an empty report


@pytest.mark.parametrize(
    ("storage", "words"),
    [
        ("postgresql://armait:hunter2@127.0.0.1:1/studies", "cannot reach the study storage postgresql://armait:***@"),
        ("sqlite:///{tmp}/a-file/studies.db", "cannot reach the study storage sqlite:///"),
        ("{tmp}/a-file/study.log", "the journal's folder '{tmp}/a-file' exists and is not a folder"),
    ],
)
def test_tune_refuses_a_storage_it_cannot_use_before_any_trial(
    storage: str, words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "a-file").write_text("")
    argv = ["tune", "--env", "armait/UavMec-v0", "--n-trials", "1", "-f", str(tmp_path / "logs")]
    # before: "unexpected OperationalError" (port 1 has no server) and "File exists"
    assert main([*argv, "--storage", storage.format(tmp=tmp_path)]) == 2
    err = error_line(capsys, "tune")
    assert words.format(tmp=tmp_path) in err and "hunter2" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]
