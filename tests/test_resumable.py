"""The one resumable training loop (:func:`armait.resumable.learn_in_chunks`): chunks, saves in order, and a run killed
mid-chunk resuming from its last finished chunk with nothing lost or half-written."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import pytest

from armait.resumable import learn_in_chunks, save_atomically


class CountingModel:
    """Stands in for an SB3 model: ``learn`` adds its steps, ``save`` writes the step count."""

    def __init__(self, num_timesteps: int = 0) -> None:
        self.num_timesteps = num_timesteps
        self.calls: list[tuple[int, bool]] = []

    def learn(self, total_timesteps: int, reset_num_timesteps: bool = True) -> None:
        self.calls.append((total_timesteps, reset_num_timesteps))
        self.num_timesteps += total_timesteps

    def save(self, buffer: io.BufferedIOBase) -> None:
        buffer.write(str(self.num_timesteps).encode())


def fresh_state() -> dict[str, Any]:
    return {"timesteps": 0, "wall_s": 0.0, "curve": [], "seed": 7}


def test_chunks_end_at_the_budget_and_save_the_model_before_the_state(tmp_path: Path) -> None:
    model, seen = CountingModel(), []

    def after(model: CountingModel, state: dict[str, Any]) -> None:
        # the model of this chunk is saved; the state on disk is still the previous chunk's
        seen.append(((tmp_path / "model.zip").read_text(), len(state["curve"])))
        if (tmp_path / "state.json").is_file():
            seen.append(len(json.loads((tmp_path / "state.json").read_text())["curve"]))

    def evaluate(model: CountingModel, state: dict[str, Any]) -> dict[str, int]:
        return {"score": -model.num_timesteps}

    state = learn_in_chunks(model, fresh_state(), tmp_path, 25, 10, evaluate, after_chunk=after)
    assert model.calls == [(10, True), (10, False), (5, False)]
    assert [point["timesteps"] for point in state["curve"]] == [10, 20, 25]
    assert [point["score"] for point in state["curve"]] == [-10, -20, -25]
    assert seen == [("10", 1), ("20", 2), 1, ("25", 3), 2]
    saved = json.loads((tmp_path / "state.json").read_text())
    assert saved["timesteps"] == 25 and saved["seed"] == 7 and saved["curve"] == state["curve"]


def test_a_run_killed_mid_chunk_resumes_from_its_last_chunk(tmp_path: Path) -> None:
    def evaluate(model: CountingModel, state: dict[str, Any]) -> dict[str, Any]:
        if model.num_timesteps == 20:
            raise KeyboardInterrupt  # killed while the second chunk is scored
        return {"score": model.num_timesteps}

    with pytest.raises(KeyboardInterrupt):
        learn_in_chunks(CountingModel(), fresh_state(), tmp_path, 30, 10, evaluate)
    assert (tmp_path / "model.zip").read_text() == "10"
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["timesteps"] == 10 and len(state["curve"]) == 1

    resumed = CountingModel(int((tmp_path / "model.zip").read_text()))  # what loading model.zip gives
    state = learn_in_chunks(resumed, state, tmp_path, 30, 10, lambda model, _: {"score": model.num_timesteps})
    assert resumed.calls == [(10, False), (10, False)]
    assert [point["score"] for point in state["curve"]] == [10, 20, 30]
    assert not list(tmp_path.glob("*.tmp*")) and sorted(p.name for p in tmp_path.iterdir()) == [
        "model.zip",
        "state.json",
    ]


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
