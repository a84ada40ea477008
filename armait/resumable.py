"""The one resumable training loop of armait's SB3 models: ``armait train-planner`` and the training units of
``armait reproduce`` (Tables II, III and V, highway) all train through :func:`learn_in_chunks`.

A run lives in one folder. After every chunk the loop writes one record, ``model.zip``, atomically: SB3's own
archive of the model (weights, optimiser state, step count; ``SB3.load`` still reads it) with armait's members added
(:data:`RECORD_MEMBER`: the run's state, its curve and the identity of the run it continues; :data:`RNG_MEMBER`:
torch's generators; :data:`REPLAY_MEMBER`: an off-policy model's replay buffer). The record is the only file a resume
reads, so a kill at any moment leaves the previous chunk's record or this one's, never a mix. Only then are the
caller's own files written (``planner.pt``, ``best.pt``, the curve's plot: ``after_chunk``) and ``state.json``, a
readable copy of the state. A resumed run writes those files again from its record before it trains, so they always
end up matching it.

A resumed run continues the draws of the run it resumes: the record holds the states of Python's, numpy's and torch's
generators, of the action space's and of every sub-env's generator the VecEnv exposes, restored after the model is
loaded (which reseeds them). T-GRPO resets every env with seeds drawn from numpy's generator at every round, so a
resumed T-GRPO run equals an uninterrupted one. An algorithm that carries an episode across chunks (A2C, PPO, DDPG,
SAC) restarts its episodes on resume: SB3 keeps no env state in a model (see docs/limits.md).

A folder of the earlier layout (``model.zip`` without armait's members, beside ``state.json``) resumes once from
those two files; from its next chunk on it holds a record. There ``model.zip`` was written before ``state.json``, so
a kill between them left the model a chunk ahead: the loop then takes the model's step count and scores the model
again for the chunk's lost curve point (:func:`learn_in_chunks`).

SIGINT and SIGTERM stop a command alike (:func:`stop_signals`): SIGTERM raises :class:`Terminated`, a
``KeyboardInterrupt``, so every cleanup that runs on Ctrl-C (the temporary files of :func:`armait.outputs.
atomic_write_bytes`) runs for it too; the command line prints one line and exits 130 or 143.
"""

from __future__ import annotations

import io
import json
import math
import pickle
import random
import signal
import threading
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from armait.outputs import atomic_write_bytes, write_json

#: The record of a run folder, written after every chunk (SB3's model archive with armait's members).
RECORD_FILE = "model.zip"
#: The readable copy of the run's state, written after the record (a resume with a record never reads it).
STATE_FILE = "state.json"
#: armait's member of the record: format, state, identity and the generators' states other than torch's.
RECORD_MEMBER = "armait/resume.json"
#: torch's generator states (CPU and CUDA), a weights-only torch file. No ``.pth`` suffix: SB3's loader reads every
#: ``.pth`` member of the archive as a variable of the model.
RNG_MEMBER = "armait/torch_rng.bin"
#: An off-policy model's replay buffer (SB3's ``save_replay_buffer``).
REPLAY_MEMBER = "armait/replay_buffer.pkl"
RECORD_FORMAT = "armait-resume-1"
#: ``policy_kwargs`` entries that SB3 algorithms add to the user's own (SAC's ``use_sde``, DDPG's ``n_critics``,
#: A2C's RMSprop optimiser), which a saved model therefore holds beyond what its run was given.
ALGORITHM_POLICY_KEYS = ("use_sde", "n_critics", "optimizer_class", "optimizer_kwargs")
#: Exit status of a command stopped by SIGINT / SIGTERM (the shell's 128 + the signal's number).
SIGINT_STATUS, SIGTERM_STATUS = 130, 143


# ---------------------------------------------------------------------------------------------------- stops
class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises ``KeyboardInterrupt`` (a subclass, so that every cleanup made for Ctrl-C
    runs for SIGTERM as well)."""


def stop_status(stop: BaseException) -> int:
    """The exit status of a command that ``stop`` ended: 143 for :class:`Terminated`, 130 for Ctrl-C."""
    return SIGTERM_STATUS if isinstance(stop, Terminated) else SIGINT_STATUS


@contextmanager
def stop_signals() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` in the main thread (once: a second SIGTERM while the
    first unwinds is ignored, so the cleanup it triggers runs to its end). SIGINT keeps Python's handler, which
    raises ``KeyboardInterrupt``. Off the main thread (where no handler can be set) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = []

    def terminate(signum: int, frame: Any) -> None:
        if not raised:
            raised.append(signum)
            raise Terminated

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# ---------------------------------------------------------------------------------------------------- values
def canonical(value: Any) -> Any:
    """``value`` as plain JSON values for comparison: mappings as dicts, tuples as lists, classes and functions as
    their qualified names (a model's ``policy_kwargs`` may hold a features extractor's class)."""
    if isinstance(value, Mapping):
        return {str(key): canonical(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical(item) for item in value]
    if isinstance(value, type) or callable(value):
        return f"{getattr(value, '__module__', '?')}.{getattr(value, '__qualname__', repr(value))}"
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def first_difference(saved: Any, expected: Any, where: str = "") -> tuple[str, Any, Any] | None:
    """The first entry (a dotted path) where two canonical values differ, with both values, or ``None``."""
    if isinstance(saved, dict) and isinstance(expected, dict):
        for key in sorted(set(saved) | set(expected)):
            if key not in saved or key not in expected:
                return f"{where}{key}", saved.get(key, "(absent)"), expected.get(key, "(absent)")
            found = first_difference(saved[key], expected[key], f"{where}{key}.")
            if found is not None:
                return found
        return None
    return None if saved == expected else (where.rstrip(".") or "(the whole value)", saved, expected)


def _array_to_json(value: Any) -> Any:
    """A generator state (dicts, tuples, ints, numpy arrays) as JSON values; arrays become ``{"ndarray": ...}``."""
    if isinstance(value, np.ndarray):
        return {"ndarray": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, Mapping):
        return {key: _array_to_json(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_array_to_json(item) for item in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _json_to_array(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"ndarray", "dtype"}:
            return np.asarray(value["ndarray"], dtype=value["dtype"])
        return {key: _json_to_array(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_json_to_array(item) for item in value]
    return value


# ---------------------------------------------------------------------------------------------------- generators
def env_generators(venv: Any) -> dict[str, tuple[Any, Any]]:
    """The generators of a VecEnv that its draws come from, by name: each sub-env's ``np_random`` (SB3's
    ``DummyVecEnv``) or each slot of a batched env's ``_rngs`` (:mod:`armait_envs.batched`,
    :mod:`armait_envs.mec_batched`).

    :return: name -> (holder, key): ``holder[key]`` for a list, ``getattr(holder, key)`` for an env
    """
    base = venv
    while hasattr(base, "venv"):  # VecEnvWrapper chains (VecNormalize, VecMonitor, ...)
        base = base.venv
    found: dict[str, tuple[Any, Any]] = {}
    rngs = getattr(base, "_rngs", None)
    if isinstance(rngs, list):
        found.update({f"rngs.{i}": (rngs, i) for i in range(len(rngs))})
    for i, env in enumerate(getattr(base, "envs", None) or []):
        unwrapped = getattr(env, "unwrapped", env)
        if isinstance(unwrapped, gymnasium.Env):  # every gymnasium env keeps its generator in ``_np_random``
            found[f"envs.{i}"] = (unwrapped, "_np_random")
    return found


def space_generators(space: Any, name: str = "action_space") -> dict[str, Any]:
    """A gymnasium space and its subspaces (``Dict``, ``Tuple``) by dotted name: each holds its own generator."""
    found = {name: space}
    subspaces = getattr(space, "spaces", None)
    items = subspaces.items() if isinstance(subspaces, Mapping) else enumerate(subspaces or ())
    for key, subspace in items:
        found.update(space_generators(subspace, f"{name}.{key}"))
    return found


def _generator_state(generator: Any) -> Any:
    return None if generator is None else _array_to_json(generator.bit_generator.state)


def _generator_from(state: Any, current: Any) -> Any:
    if state is None:
        return None
    state = _json_to_array(state)
    if current is None or type(current.bit_generator).__name__ != state.get("bit_generator"):
        current = np.random.Generator(getattr(np.random, state["bit_generator"])())
    current.bit_generator.state = state
    return current


def capture_generators(model: Any) -> tuple[dict[str, Any], bytes]:
    """The states of every generator a model's training draws from: (JSON values, torch's as a torch file).

    :param model: an SB3 model (its ``action_space`` and ``env`` are read where it has them)
    """
    import torch as th  # here, not above: torch takes seconds and the CLI's start imports this module

    version, internal, gauss = random.getstate()
    states: dict[str, Any] = {
        "python": [version, list(internal), gauss],
        "numpy": _array_to_json(np.random.get_state(legacy=False)),
        "spaces": {},
        "env": {},
    }
    space = getattr(model, "action_space", None)
    if space is not None:
        states["spaces"] = {
            name: _generator_state(getattr(sub, "_np_random", None)) for name, sub in space_generators(space).items()
        }
    venv = getattr(model, "env", None)
    if venv is not None:
        for name, (holder, key) in env_generators(venv).items():
            generator = holder[key] if isinstance(holder, list) else getattr(holder, key)
            states["env"][name] = _generator_state(generator)
    torch_states = {"cpu": th.get_rng_state(), "cuda": []}
    if th.cuda.is_available() and th.cuda.is_initialized():
        torch_states["cuda"] = th.cuda.get_rng_state_all()
    buffer = io.BytesIO()
    th.save(torch_states, buffer)
    return states, buffer.getvalue()


def restore_generators(model: Any, states: dict[str, Any], torch_states: bytes | None) -> None:
    """Set every generator :func:`capture_generators` saved back to its state (after the model is loaded: SB3's
    ``load`` reseeds them all from the run's seed). Sub-env generators are restored only when the VecEnv has the
    same ones (the same number of envs); CUDA's only on as many CUDA devices.

    :param model: the loaded SB3 model, with its env
    :param states: the JSON part
    :param torch_states: the torch part, or ``None``
    """
    import torch as th  # here, not above: torch takes seconds and the CLI's start imports this module

    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))
    np.random.set_state(_json_to_array(states["numpy"]))
    space = getattr(model, "action_space", None)
    if space is not None:
        for name, sub in space_generators(space).items():
            if name in states.get("spaces", {}):
                sub._np_random = _generator_from(states["spaces"][name], getattr(sub, "_np_random", None))
    venv = getattr(model, "env", None)
    generators = env_generators(venv) if venv is not None else {}
    saved = states.get("env", {})
    if set(generators) == set(saved):
        for name, (holder, key) in generators.items():
            current = holder[key] if isinstance(holder, list) else getattr(holder, key)
            restored = _generator_from(saved[name], current)
            if isinstance(holder, list):
                holder[key] = restored
            else:
                setattr(holder, key, restored)
    if torch_states is not None:
        loaded = th.load(io.BytesIO(torch_states), map_location="cpu", weights_only=True)
        th.set_rng_state(loaded["cpu"])
        if loaded["cuda"] and th.cuda.is_available() and th.cuda.device_count() == len(loaded["cuda"]):
            th.cuda.set_rng_state_all(loaded["cuda"])


# ---------------------------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class ResumeRecord:
    """What a record holds besides the model (:func:`read_record`).

    :param path: the record file
    :param state: the run's state after its last finished chunk
    :param identity: what the run is (the caller's, e.g. its recipe), checked by :func:`check_identity`
    :param generators: the generators' states, JSON part
    :param torch_generators: torch's generator states (a torch file), or ``None``
    :param replay_buffer: whether the record holds an off-policy model's replay buffer (read by :meth:`restore`)
    """

    path: Path
    state: dict[str, Any]
    identity: dict[str, Any] | None
    generators: dict[str, Any]
    torch_generators: bytes | None
    replay_buffer: bool

    def restore(self, model: Any) -> None:
        """Put the record's generators (and replay buffer) into ``model``, loaded from :attr:`path`."""
        restore_generators(model, self.generators, self.torch_generators)
        if self.replay_buffer and hasattr(model, "load_replay_buffer"):
            with zipfile.ZipFile(self.path) as archive:  # SB3's loader takes only in-memory or real files
                model.load_replay_buffer(io.BytesIO(archive.read(REPLAY_MEMBER)))


def write_record(model: Any, state: dict[str, Any], path: Path, identity: dict[str, Any] | None = None) -> None:
    """Write the record of a finished chunk to ``path`` atomically: the model (``model.save``) with the state, the
    identity, the generators and any replay buffer added to its archive.

    :param model: the SB3 model
    :param state: the run's state, its last chunk's curve point included
    :param path: the record file (``run_dir/model.zip``)
    :param identity: what the run is, checked on resume
    """
    buffer = io.BytesIO()
    model.save(buffer)
    generators, torch_generators = capture_generators(model)
    record = {
        "format": RECORD_FORMAT,
        "num_timesteps": int(model.num_timesteps),
        "state": state,
        "identity": identity,
        "generators": generators,
    }
    with zipfile.ZipFile(buffer, "a") as archive:
        archive.writestr(RECORD_MEMBER, json.dumps(record))
        archive.writestr(RNG_MEMBER, torch_generators)
        if getattr(model, "replay_buffer", None) is not None and hasattr(model, "load_replay_buffer"):
            # pickled straight into the archive, as SB3's save_replay_buffer pickles (a replay buffer can be the
            # largest thing a run holds, and SB3's saver takes no archive member)
            with archive.open(REPLAY_MEMBER, "w", force_zip64=True) as member:
                pickle.dump(model.replay_buffer, member, protocol=pickle.HIGHEST_PROTOCOL)
    atomic_write_bytes(path, buffer.getvalue())


def _unreadable(path: Path, why: str) -> ValueError:
    return ValueError(
        f"{path} is not a complete model file ({why}), so the run cannot resume from it; move it away to start the "
        "run over"
    )


def read_record(path: Path) -> ResumeRecord | None:
    """The record in ``path``, or ``None`` for a model file of the earlier layout (SB3's archive alone).

    :raises ValueError: naming the file, when it is not a whole SB3 archive or its record is damaged
    """
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            if "data" not in names:
                raise _unreadable(path, "no SB3 'data' in it")
            if RECORD_MEMBER not in names:
                return None
            raw = archive.read(RECORD_MEMBER)
            torch_generators = archive.read(RNG_MEMBER) if RNG_MEMBER in names else None
            replay = REPLAY_MEMBER in names
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, RuntimeError) as error:
        raise _unreadable(path, f"not a zip archive: {error}") from None
    try:
        record = json.loads(raw)
    except ValueError as error:
        raise _unreadable(path, f"its {RECORD_MEMBER} is not JSON: {error}") from None
    if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT:
        raise _unreadable(path, f"its {RECORD_MEMBER} is not of format {RECORD_FORMAT!r}")
    state = check_state(record.get("state"), f"{path} ({RECORD_MEMBER})")
    if record.get("num_timesteps") != state["timesteps"]:
        steps = record.get("num_timesteps")
        raise _unreadable(path, f"its model is at step {steps}, its state at {state['timesteps']}")
    identity = record.get("identity")
    generators = record.get("generators")
    if not (identity is None or isinstance(identity, dict)) or not isinstance(generators, dict):
        raise _unreadable(path, f"its {RECORD_MEMBER} has no identity or generator states")
    return ResumeRecord(path, state, identity, generators, torch_generators, replay)


#: The entries of SB3's ``data`` that :func:`check_model` reads.
MODEL_DATA_KEYS = ("policy_kwargs", "observation_space", "action_space", "num_timesteps", "policy_class")


def read_model_data(path: Path) -> dict[str, Any]:
    """What an SB3 model file says of its model: :data:`MODEL_DATA_KEYS` of its ``data`` (nothing else of it is
    unpickled).

    :raises ValueError: naming the file, when it is not an SB3 model archive
    """
    # here, not above: SB3 loads torch, which takes seconds, and the CLI's start imports this module
    from stable_baselines3.common.save_util import json_to_data

    try:
        with zipfile.ZipFile(path) as archive:
            text = archive.read("data").decode()
        raw = json.loads(text)
    except KeyError:
        raise _unreadable(path, "no SB3 'data' in it") from None
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, RuntimeError, ValueError) as error:
        raise _unreadable(path, str(error)) from None
    if not isinstance(raw, dict):
        raise _unreadable(path, "its 'data' is not an object")
    try:
        return json_to_data(json.dumps({key: raw[key] for key in MODEL_DATA_KEYS if key in raw}))
    except Exception as error:  # a pickled entry of another library or version
        raise _unreadable(path, f"its 'data' cannot be read: {type(error).__name__}: {error}") from None


def check_model(
    path: Path,
    what: str,
    policy_kwargs: Mapping[str, Any] | None,
    observation_space: Any,
    action_space: Any,
    exact: bool = True,
) -> dict[str, Any]:
    """Refuse a model file that is not a model of the run it would continue: another architecture
    (``policy_kwargs``), other observation or action spaces.

    :param path: the model file
    :param what: the run, for the message (``recipe 'dc50-l6'``)
    :param policy_kwargs: the ``policy_kwargs`` the run gives its algorithm (``None``: not checked)
    :param observation_space: the training env's observation space
    :param action_space: its action space
    :param exact: compare ``policy_kwargs`` whole; otherwise the saved ones may hold :data:`ALGORITHM_POLICY_KEYS`
        beyond those given
    :return: :func:`read_model_data` of the file
    :raises ValueError: naming the file, the entry that differs and both values
    """
    data = read_model_data(path)
    hint = "resume it with the command and settings that made it, or use another output folder"
    if policy_kwargs is not None:
        saved = canonical(data.get("policy_kwargs") or {})
        expected = canonical(policy_kwargs)
        if not exact:
            saved = {key: value for key, value in saved.items() if key in expected or key not in ALGORITHM_POLICY_KEYS}
        found = first_difference(saved, expected)
        if found is not None:
            key, here, there = found
            raise ValueError(
                f"{path} holds a model of another architecture than {what}: its policy_kwargs {key} is {here!r}, "
                f"{what}'s is {there!r}; {hint}"
            )
    for name, expected_space in (("observation", observation_space), ("action", action_space)):
        saved_space = data.get(f"{name}_space")
        if expected_space is not None and saved_space != expected_space:
            raise ValueError(
                f"{path} holds a model of other {name} spaces than {what}: {saved_space} in the file, "
                f"{expected_space} in the run; {hint}"
            )
    return data


def check_identity(record: ResumeRecord, identity: dict[str, Any] | None, what: str) -> None:
    """Refuse a record of another run than the one it would continue.

    :param record: the record
    :param identity: the continuing run's identity (as :func:`write_record` gets it)
    :param what: the continuing run, for the message
    :raises ValueError: naming the file and the first entry that differs
    """
    if identity is None or record.identity is None:
        return
    found = first_difference(canonical(record.identity), canonical(identity))
    if found is not None:
        key, here, there = found
        raise ValueError(
            f"{record.path} holds another run than {what}: its {key} is {here!r}, {what}'s is {there!r}; resume it "
            "with the command and settings that made it, or use another output folder"
        )


# ---------------------------------------------------------------------------------------------------- states
def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_state(state: Any, source: str) -> dict[str, Any]:
    """Check the part of a run state the loop reads: ``timesteps`` (an integer >= 0), ``wall_s`` (a finite number
    >= 0) and ``curve`` (a list of points, each with its integer ``timesteps``, in increasing order up to the
    state's).

    :param state: the state as read (from ``state.json`` or a record)
    :param source: where it was read, for the message
    :return: ``state``
    :raises ValueError: naming ``source`` and what is wrong
    """

    def refuse(why: str) -> ValueError:
        return ValueError(f"{source} is not a run state: {why}")

    if not isinstance(state, dict):
        raise refuse(f"it holds a {type(state).__name__}, not an object")
    steps = state.get("timesteps")
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        raise refuse(f"its 'timesteps' is {steps!r}, not an integer >= 0")
    wall = state.get("wall_s")
    if not _number(wall) or wall < 0:
        raise refuse(f"its 'wall_s' is {wall!r}, not a finite number >= 0")
    curve = state.get("curve")
    if not isinstance(curve, list):
        raise refuse(f"its 'curve' is {type(curve).__name__}, not a list")
    previous = 0
    for k, point in enumerate(curve):
        at = point.get("timesteps") if isinstance(point, dict) else None
        if not isinstance(at, int) or isinstance(at, bool) or not previous <= at <= steps:
            raise refuse(f"its curve point {k} has timesteps {at!r}, not an integer in [{previous}, {steps}]")
        previous = at
    return state


def read_state(path: Path) -> dict[str, Any]:
    """A ``state.json`` file, checked (:func:`check_state`).

    :raises ValueError: naming the file, when it is not UTF-8 JSON or not a run state
    """
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise ValueError(
            f"{path} is not a run state (not JSON: {error}); remove it (and {RECORD_FILE} of the earlier layout "
            "beside it) to start the run over"
        ) from None
    return check_state(state, str(path))


# ---------------------------------------------------------------------------------------------------- the loop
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
    identity: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train ``model`` until ``total_timesteps`` env steps, ``chunk_timesteps`` at a time. After every chunk: its
    curve point, then the record ``run_dir/model.zip`` (:func:`write_record`), then ``after_chunk`` and
    ``run_dir/state.json``.

    A resumed run (its state has curve points) calls ``after_chunk`` once before it trains, so the caller's files
    match the record even where the last run was stopped between the record and them. A model ahead of its state
    (the earlier layout, stopped between ``model.zip`` and ``state.json``) continues at the model's step count, and
    its lost chunk's curve point is scored again from the model (marked ``"recovered": true``; the chunk's wall time
    is lost with it).

    :param model: the SB3 model: fresh, or loaded from the record with :meth:`ResumeRecord.restore` applied
    :param state: the run's state, as saved or fresh: ``timesteps``, ``wall_s`` and ``curve`` are updated here, any
        other key is the caller's and saved with them
    :param run_dir: the run folder
    :param total_timesteps: env steps of the whole run
    :param chunk_timesteps: env steps between evaluations and saves (the last chunk may be shorter; an on-policy
        model stops only after a whole rollout, so a chunk may run a little past it)
    :param evaluate: ``evaluate(model, state)``: the chunk's curve point (besides ``timesteps`` and ``wall_s``)
    :param before_chunk: ``before_chunk(model, timesteps)``: set up the next chunk (a step-size schedule)
    :param after_chunk: ``after_chunk(model, state)``: the caller's own files and log line, once the record of the
        chunk is written
    :param identity: what the run is, kept in the record and checked on resume (:func:`check_identity`)
    :return: the final state
    :raises ValueError: when the model is behind its state (files of two runs mixed)
    """
    check_state(state, f"the state of {run_dir}")
    record = run_dir / RECORD_FILE

    def publish() -> None:
        if after_chunk is not None:
            after_chunk(model, state)
        write_json(run_dir / STATE_FILE, state)

    steps = int(model.num_timesteps)
    if steps < state["timesteps"]:
        raise ValueError(
            f"{run_dir}: the model is at step {steps:,} but the run's state at {state['timesteps']:,}: its files come "
            "from different runs; move them away to start the run over"
        )
    if steps > state["timesteps"]:  # the earlier layout, stopped between model.zip and state.json
        state["timesteps"] = steps
        point = evaluate(model, state)
        state["curve"].append({"timesteps": steps, "wall_s": round(state["wall_s"], 1), **point, "recovered": True})
        write_record(model, state, record, identity)
        publish()
    elif state["curve"]:
        publish()  # the files of the record's chunk, should the last run have stopped before it wrote them all
    while state["timesteps"] < total_timesteps:
        if before_chunk is not None:
            before_chunk(model, state["timesteps"])
        start = time.perf_counter()
        steps = min(chunk_timesteps, total_timesteps - state["timesteps"])
        model.learn(steps, reset_num_timesteps=int(model.num_timesteps) == 0)
        state["wall_s"] += time.perf_counter() - start
        state["timesteps"] = int(model.num_timesteps)
        point = evaluate(model, state)
        state["curve"].append({"timesteps": state["timesteps"], "wall_s": round(state["wall_s"], 1), **point})
        write_record(model, state, record, identity)
        publish()
    return state
