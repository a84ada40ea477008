"""The one resumable training loop of armait's SB3 models: ``armait train-planner`` and the training units of
``armait reproduce`` (Tables II and III, highway) both train through :func:`learn_in_chunks`.

A run lives in one folder: ``model.zip`` (the model after the last finished chunk) and ``state.json`` (env steps,
training wall time, the curve of one point per chunk, and whatever else the caller keeps there). Both are written
atomically after every chunk, the model first, so a killed run loses at most the chunk in progress and resumes from
the last one when its caller loads ``model.zip`` and ``state.json`` again.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from armait.outputs import atomic_write_bytes, write_json


def save_atomically(save: Callable[[io.BufferedIOBase], None], path: Path) -> None:
    """Write what an SB3 saver writes (``model.save``, ``model.save_replay_buffer``) to ``path`` atomically: a kill
    mid-write leaves the previous file, never half of one."""
    buffer = io.BytesIO()
    save(buffer)
    atomic_write_bytes(path, buffer.getvalue())


def learn_in_chunks(
    model: Any,
    state: dict[str, Any],
    run_dir: Path,
    total_timesteps: int,
    chunk_timesteps: int,
    evaluate: Callable[[Any, dict[str, Any]], dict[str, Any]],
    before_chunk: Callable[[Any, int], None] | None = None,
    after_chunk: Callable[[Any, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train ``model`` until ``total_timesteps`` env steps, ``chunk_timesteps`` at a time; after every chunk append
    its curve point, then save ``run_dir/model.zip`` and ``run_dir/state.json``.

    :param model: the SB3 model, fresh or loaded from ``run_dir/model.zip``
    :param state: the run's state, as saved or fresh: ``timesteps``, ``wall_s`` and ``curve`` are updated here, any
        other key is the caller's and saved with them
    :param run_dir: the run folder
    :param total_timesteps: env steps of the whole run
    :param chunk_timesteps: env steps between evaluations and saves (the last chunk may be shorter; an on-policy
        model stops only after a whole rollout, so a chunk may run a little past it)
    :param evaluate: ``evaluate(model, state)``: the chunk's curve point (besides ``timesteps`` and ``wall_s``)
    :param before_chunk: ``before_chunk(model, timesteps)``: set up the next chunk (a step-size schedule)
    :param after_chunk: ``after_chunk(model, state)``: the caller's own files and log line, once the point is in the
        curve and the model saved, before the state is
    :return: the final state
    """
    while state["timesteps"] < total_timesteps:
        if before_chunk is not None:
            before_chunk(model, state["timesteps"])
        start = time.perf_counter()
        steps = min(chunk_timesteps, total_timesteps - state["timesteps"])
        model.learn(steps, reset_num_timesteps=state["timesteps"] == 0)
        state["wall_s"] += time.perf_counter() - start
        state["timesteps"] = int(model.num_timesteps)
        point = evaluate(model, state)
        state["curve"].append({"timesteps": state["timesteps"], "wall_s": round(state["wall_s"], 1), **point})
        save_atomically(model.save, run_dir / "model.zip")
        if after_chunk is not None:
            after_chunk(model, state)
        write_json(run_dir / "state.json", state)
    return state
