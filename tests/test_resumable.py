"""The one resumable training loop (:mod:`armait.resumable`): one atomic record per chunk (model, step count,
generators, curve) that a resume reads alone; runs stopped between any two writes resuming as if never stopped; the
earlier layout (``model.zip`` + ``state.json``) resuming once; foreign or damaged resume files refused by name;
SIGINT and SIGTERM handled alike."""

from __future__ import annotations

import io
import json
import os
import pickle
import random
import re
import signal
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th

from armait import resumable
from armait.checkpoint_io import read_checkpoint
from armait.cli import main
from armait.planner import LearnedPlanner
from armait.resumable import (
    RECORD_MEMBER,
    capture_generators,
    learn_in_chunks,
    read_record,
    read_state,
    restore_generators,
    save_atomically,
)

ROOT = Path(__file__).resolve().parents[1]
#: The sets of ``armait train-planner`` for a run of seconds (tests/test_devices.py's TINY_RUN); rounds of 56 steps.
TINY_RUN = ["env.n_devices=6", "env.n_uavs=2", "group_size=4", "n_groups=2", "n_validation=1", "policy.d_model=32"]
TINY_RUN += ["policy.n_heads=4", "policy.n_layers=1"]


class ZipModel:
    """Stands in for an SB3 model: ``learn`` adds its steps, ``save`` writes an SB3-like archive."""

    def __init__(self, num_timesteps: int = 0) -> None:
        self.num_timesteps = num_timesteps
        self.calls: list[tuple[int, bool]] = []

    def learn(self, total_timesteps: int, reset_num_timesteps: bool = True) -> None:
        self.calls.append((total_timesteps, reset_num_timesteps))
        self.num_timesteps += total_timesteps

    def save(self, buffer: io.BufferedIOBase) -> None:
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("data", json.dumps({"num_timesteps": self.num_timesteps}))


def fresh_state() -> dict[str, Any]:
    return {"timesteps": 0, "wall_s": 0.0, "curve": [], "seed": 7}


def score(model: ZipModel, state: dict[str, Any]) -> dict[str, int]:
    return {"score": model.num_timesteps}


def without_wall(curve: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{key: value for key, value in point.items() if key != "wall_s"} for point in curve]


def planner_argv(run: Path, timesteps: int, *sets: str) -> list[str]:
    argv = ["train-planner", "--recipe", "dc50-base", "--out", str(run), "--chunk", "40", "--pyvrp-s", "0.05"]
    return [*argv, *[item for s in (*TINY_RUN, *sets) for item in ("--set", s)], "--timesteps", str(timesteps)]


def temporary_files(folder: Path) -> list[str]:
    """The temporary files :func:`armait.outputs.atomic_write_bytes` makes (``.<name>.<8 random characters>``)."""
    return [p.name for p in folder.iterdir() if re.fullmatch(r"\.[^/]+\.[A-Za-z0-9_]{8}", p.name)]


def earlier_layout(model_zip: Path) -> None:
    """Rewrite a record as the earlier layout wrote ``model.zip``: SB3's archive without armait's members."""
    with zipfile.ZipFile(model_zip) as archive:
        members = {name: archive.read(name) for name in archive.namelist() if not name.startswith("armait/")}
    with zipfile.ZipFile(model_zip, "w") as archive:
        for name, payload in members.items():
            archive.writestr(name, payload)
    assert read_record(model_zip) is None


# ---------------------------------------------------------------------------------------------------- the loop


def test_every_chunk_writes_its_record_before_the_callers_files(tmp_path: Path) -> None:
    model, seen = ZipModel(), []

    def after(model: ZipModel, state: dict[str, Any]) -> None:
        # the record already holds this chunk; the readable state.json is still the previous chunk's
        seen.append(read_record(tmp_path / "model.zip").state["timesteps"])
        if (tmp_path / "state.json").is_file():
            seen.append(json.loads((tmp_path / "state.json").read_text())["timesteps"])

    state = learn_in_chunks(model, fresh_state(), tmp_path, 25, 10, score, after_chunk=after)
    assert model.calls == [(10, True), (10, False), (5, False)]
    assert [point["timesteps"] for point in state["curve"]] == [10, 20, 25]
    assert seen == [10, 20, 10, 25, 20]
    record = read_record(tmp_path / "model.zip")
    assert record.state == state == json.loads((tmp_path / "state.json").read_text())
    assert record.state["seed"] == 7


def test_a_run_stopped_between_the_record_and_the_callers_files_resumes_from_the_record(tmp_path: Path) -> None:
    """Before, model.zip, the caller's files and state.json were written one after the other and a resume read
    model.zip and state.json: a stop between them resumed at the wrong step count."""
    uninterrupted = learn_in_chunks(ZipModel(), fresh_state(), tmp_path / "whole", 30, 10, score)

    def stop_at_20(model: ZipModel, state: dict[str, Any]) -> None:
        if state["timesteps"] == 20:
            raise KeyboardInterrupt  # the record of step 20 is written, nothing after it

    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        learn_in_chunks(ZipModel(), fresh_state(), run, 30, 10, score, after_chunk=stop_at_20)
    assert json.loads((run / "state.json").read_text())["timesteps"] == 10  # the readable copy lags
    record = read_record(run / "model.zip")
    assert record.state["timesteps"] == 20
    published = []
    resumed = ZipModel(record.state["timesteps"])  # what loading the record gives
    state = learn_in_chunks(resumed, record.state, run, 30, 10, score, after_chunk=lambda m, s: published.append(s))
    assert resumed.calls == [(10, False)]
    assert without_wall(state["curve"]) == without_wall(uninterrupted["curve"])
    assert len(published) == 2  # the stopped chunk's files first, then the last chunk's
    assert not temporary_files(run)


def test_a_model_ahead_of_its_state_continues_at_its_own_count(tmp_path: Path) -> None:
    """The earlier layout stopped between model.zip (step 20) and state.json (step 10): the model's count holds, and
    the lost chunk's point is scored again, instead of training 10 steps too many from a count reset to 10."""
    state = {"timesteps": 10, "wall_s": 1.0, "curve": [{"timesteps": 10, "wall_s": 1.0, "score": 10}]}
    model = ZipModel(20)
    state = learn_in_chunks(model, state, tmp_path, 30, 10, score)
    assert model.calls == [(10, False)]
    assert [(p["timesteps"], p["score"], p.get("recovered", False)) for p in state["curve"]] == [
        (10, 10, False),
        (20, 20, True),
        (30, 30, False),
    ]


def test_a_model_behind_its_state_is_refused(tmp_path: Path) -> None:
    state = {"timesteps": 20, "wall_s": 1.0, "curve": [{"timesteps": 20, "wall_s": 1.0}]}
    with pytest.raises(ValueError, match=r"the model is at step 10 but the run's state at 20"):
        learn_in_chunks(ZipModel(10), state, tmp_path, 30, 10, score)


def test_a_failing_save_leaves_the_previous_file(tmp_path: Path) -> None:
    path = tmp_path / "model.zip"
    save_atomically(lambda buffer: buffer.write(b"first"), path)

    def broken(buffer: io.BufferedIOBase) -> None:
        buffer.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        save_atomically(broken, path)
    assert path.read_bytes() == b"first"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]


def test_the_generators_a_run_draws_from_are_restored() -> None:
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import DummyVecEnv

    from armait_envs.mec import UavMecEnv

    class Model:
        action_space = spaces.Dict({"a": spaces.Discrete(5), "b": spaces.Box(-1, 1, (2,))})
        env = DummyVecEnv([lambda: UavMecEnv(n_ues=4, n_uavs=1, n_slots=2)] * 2)

    model = Model()
    model.action_space.seed(3)
    model.env.reset()

    def draws() -> list[float]:
        sub = model.env.envs[1].unwrapped.np_random
        space = model.action_space.sample()
        return [random.random(), float(np.random.rand()), float(th.rand(1)), float(sub.random()), int(space["a"])]

    states, torch_states = capture_generators(model)
    first = draws()
    restore_generators(model, json.loads(json.dumps(states)), torch_states)  # through JSON, as a record keeps them
    assert draws() == first


# ---------------------------------------------------------------------------------------------------- bad files


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (b"", "not a zip archive"),
        (b"PK\x03\x04 truncated", "not a zip archive"),
        (None, "no SB3 'data'"),
        ("record", f"its {RECORD_MEMBER} is not JSON"),
    ],
    ids=["empty", "truncated", "not-sb3", "bad-record"],
)
def test_a_damaged_model_file_is_named(tmp_path: Path, content: bytes | str | None, why: str) -> None:
    path = tmp_path / "model.zip"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("other", "x")
            if content == "record":
                archive.writestr("data", "{}")
                archive.writestr(RECORD_MEMBER, "{not json")
    with pytest.raises(ValueError, match=rf"^{path} is not a complete model file \({why}"):
        read_record(path)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("", "not JSON"),
        ('{"timesteps": 4', "not JSON"),
        ("[1, 2]", "it holds a list, not an object"),
        ('{"wall_s": 0, "curve": []}', "its 'timesteps' is None"),
        ('{"timesteps": -5, "wall_s": 0, "curve": []}', "its 'timesteps' is -5"),
        ('{"timesteps": 5, "wall_s": NaN, "curve": []}', "its 'wall_s' is nan"),
        ('{"timesteps": 5, "wall_s": 1, "curve": [{"timesteps": 9}]}', "its curve point 0 has timesteps 9"),
    ],
)
def test_a_damaged_state_is_named(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / "state.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"^{path} is not a run state.*{why}"):
        read_state(path)


def test_a_damaged_state_json_ends_train_planner_with_an_error_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: a raw JSON error without the file's name, or a KeyError (exit 1)."""
    for text in ("", "[]", '{"timesteps": 0, "wall_s": 0, "curve": []}'):
        run = tmp_path / f"run{len(text)}"
        run.mkdir()
        (run / "state.json").write_text(text)
        assert main(planner_argv(run, 40)) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"armait train-planner: error: {run / 'state.json'}") and len(err.splitlines()) == 1


# ---------------------------------------------------------------------------------------------------- train-planner


def test_a_resumed_run_equals_an_uninterrupted_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Stopped between the record and planner.pt of its second chunk, the rerun trains the same steps with the same
    draws as a run never stopped: the same curve, the same weights, the same count."""
    assert main(planner_argv(tmp_path / "whole", 120)) == 0
    run = tmp_path / "run"
    saves = []
    original = LearnedPlanner.save

    def stop_on_the_second_chunk(planner: Any, path: Path) -> Path:
        saves.append(path.name)
        if saves.count("planner.pt") == 2:
            raise KeyboardInterrupt
        return original(planner, path)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(LearnedPlanner, "save", stop_on_the_second_chunk)
        assert main(planner_argv(run, 120)) == 130
    assert "armait train-planner: interrupted" in capsys.readouterr().err
    assert read_record(run / "model.zip").state["timesteps"] == 112
    assert read_checkpoint(run / "planner.pt")["metadata"]["timesteps"] == 56  # the stop left planner.pt behind
    assert main(planner_argv(run, 120)) == 0
    assert "resuming at 112 steps" in capsys.readouterr().out
    whole, resumed = (json.loads((tmp_path / name / "state.json").read_text()) for name in ("whole", "run"))
    assert without_wall(resumed["curve"]) == without_wall(whole["curve"]) and len(whole["curve"]) == 3
    assert resumed["timesteps"] == whole["timesteps"] == whole["curve"][-1]["timesteps"]
    assert read_record(run / "model.zip").state == resumed
    weights = [read_checkpoint(tmp_path / name / "planner.pt")["weights_sha256"] for name in ("whole", "run")]
    assert weights[0] == weights[1]


def test_an_earlier_layout_run_resumes_once_then_keeps_a_record(tmp_path: Path) -> None:
    """The layout the live runs use: model.zip (SB3's alone) + state.json + planner.pt. Stopped between model.zip and
    state.json (fault 1 of issue 39), the rerun took state.json's count and reset the model's: here it keeps the
    model's count and the budget."""
    run = tmp_path / "run"
    assert main(planner_argv(run, 40)) == 0
    lagging = (run / "state.json").read_text()
    assert main(planner_argv(run, 80)) == 0
    earlier_layout(run / "model.zip")
    (run / "state.json").write_text(lagging)  # state.json of step 56, model.zip of step 112
    assert main(planner_argv(run, 150)) == 0
    state = json.loads((run / "state.json").read_text())
    assert [(p["timesteps"], p.get("recovered", False)) for p in state["curve"]] == [
        (56, False),
        (112, True),  # the model's count, its point scored again
        (state["timesteps"], False),
    ]
    assert 150 <= state["timesteps"] < 150 + 56  # one chunk more, not one chunk more than the budget
    assert read_record(run / "model.zip").state == state
    assert read_checkpoint(run / "planner.pt")["metadata"]["timesteps"] == state["timesteps"]


def test_a_model_of_another_encoder_is_refused_by_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Fault 4 of issue 39: a GNN model.zip was resumed under another recipe, with or without state.json."""
    gnn = tmp_path / "gnn"
    assert main(planner_argv(gnn, 40, "policy.encoder=gnn")) == 0
    for layout in ("record", "earlier", "earlier+state"):
        run = tmp_path / layout
        run.mkdir()
        (run / "model.zip").write_bytes((gnn / "model.zip").read_bytes())
        if layout != "record":
            earlier_layout(run / "model.zip")
        if layout == "earlier+state":
            assert main(planner_argv(tmp_path / "mait", 1)) == 0
            (run / "state.json").write_text((tmp_path / "mait" / "state.json").read_text())
        assert main(planner_argv(run, 80)) == 2, layout
        err = capsys.readouterr().err
        assert err.startswith(f"armait train-planner: error: {run / 'model.zip'} holds "), err
        assert "another" in err and not (run / "planner.pt").exists()


def test_a_finished_rerun_says_it_is_finished(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(planner_argv(run, 40)) == 0
    before = read_record(run / "model.zip").state
    capsys.readouterr()
    assert main(planner_argv(run, 40)) == 0
    assert "holds a finished run (56 steps of --timesteps 40); nothing to train" in capsys.readouterr().out
    assert read_record(run / "model.zip").state == before


def test_a_carried_planner_of_another_run_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run, other = tmp_path / "run", tmp_path / "other"
    assert main(planner_argv(run, 40)) == 0
    assert main([*planner_argv(other, 40), "--seed", "1"]) == 0
    (run / "model.zip").unlink()
    (run / "planner.pt").write_bytes((other / "planner.pt").read_bytes())
    assert main(planner_argv(run, 80)) == 2
    assert f"{run / 'planner.pt'} holds the weights of another run (seed 1" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------- signals


class NoHandler(Exception):
    """Raised by the test's own SIGTERM handler: the command set none, and SIGTERM would have killed the process."""


@pytest.mark.parametrize(
    ("name", "status", "line"), [("SIGTERM", 143, "terminated (SIGTERM)"), ("SIGINT", 130, "interrupted")]
)
def test_a_stop_during_a_write_removes_the_temporary_file_and_exits_with_the_signals_status(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, status: int, line: str
) -> None:
    """The signal arrives while the first record is written (after its fsync, before its rename): the moment a
    SIGTERM used to leave a temporary file behind and end the command without a word."""
    from armait import outputs

    run = tmp_path / "run"
    fsync = os.fsync

    def fsync_then_stop(fd: int) -> None:
        fsync(fd)
        if ".model.zip." in os.readlink(f"/proc/self/fd/{fd}"):
            os.kill(os.getpid(), getattr(signal, name))

    def no_handler(signum: int, frame: Any) -> None:
        raise NoHandler

    previous = signal.signal(signal.SIGTERM, no_handler)
    # Python's own Ctrl-C handler, which a process started in the background (SIGINT ignored, as `cmd &` leaves it)
    # never installs
    interrupt = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(outputs.os, "fsync", fsync_then_stop)
            assert main(planner_argv(run, 400)) == status
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, interrupt)
    assert capsys.readouterr().err.splitlines() == [f"armait train-planner: {line}"]
    assert not temporary_files(run)
    assert not (run / "model.zip").exists()  # the stopped write left no record either
    assert main(planner_argv(run, 40)) == 0  # and the run starts again
    assert read_record(run / "model.zip").state["timesteps"] == 56


def test_sigterm_from_outside_stops_a_run_that_then_resumes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    env = {**os.environ, "HAYSTACK_TELEMETRY_ENABLED": "False"}
    command = [sys.executable, "-m", "armait.cli", *planner_argv(run, 10**6)]
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "steps" in process.stdout.readline()  # the first chunk's line: its record is written
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 143 and err.splitlines() == ["armait train-planner: terminated (SIGTERM)"], err
    assert not temporary_files(run)
    steps = read_record(run / "model.zip").state["timesteps"]
    assert steps > 0 and resumable.read_state(run / "state.json")["timesteps"] in (steps, steps - 56)


# ---------------------------------------------------------------------------------------------------- reproduce units


def test_a_reproduce_unit_resumes_from_its_record_and_refuses_another_methods(tmp_path: Path) -> None:
    from armait.experiments.control import table3_settings, train_sb3

    methods = table3_settings("smoke")["methods"]

    def held_out(model: Any) -> dict[str, float]:
        return {"energy_j": 1.0}

    run = tmp_path / "ddpg"
    train_sb3(methods["DDPG"], 0, 16, 16, run, held_out)
    assert read_record(run / "model.zip").replay_buffer  # the buffer is in the record, not beside it
    assert not (run / "replay_buffer.pkl").exists()
    state = train_sb3(methods["DDPG"], 0, 32, 16, run, held_out)
    assert [point["timesteps"] for point in state["curve"]] == [16, 32]
    with zipfile.ZipFile(run / "model.zip") as archive:
        buffer = pickle.loads(archive.read(resumable.REPLAY_MEMBER))
    assert buffer.pos * buffer.n_envs == 32  # both chunks' transitions: the resumed model had the first chunk's

    other = tmp_path / "tgrpo"
    train_sb3(methods["T-GRPO"], 0, 16, 16, other, held_out)
    (run / "model.zip").write_bytes((other / "model.zip").read_bytes())
    with pytest.raises(
        ValueError, match=rf"^{run / 'model.zip'} holds another run than the DDPG unit of seed 0: its algo"
    ):
        train_sb3(methods["DDPG"], 0, 48, 16, run, held_out)
    earlier_layout(run / "model.zip")  # and without its record, by its architecture
    with pytest.raises(ValueError, match=rf"^{run / 'model.zip'} holds a model of another architecture than the DDPG"):
        train_sb3(methods["DDPG"], 0, 48, 16, run, held_out)
