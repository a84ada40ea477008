"""Resumable training runs of the learned planners: ``armait train-planner --recipe dc50-l6 --out runs/dc50-l6``.

A run trains T-GRPO + MAIT with a :mod:`armait.recipes` recipe in chunks. After each chunk it prices the greedy plans
of held-out validation instances against PyVRP, appends a point to the learning curve, and writes its record
atomically: ``model.zip`` (the SB3 model with the run's state, curve and generator states: the one file a resume
reads, :mod:`armait.resumable`); then ``planner.pt`` (weights only, to ship), ``best.pt`` (the planner of the chunk
with the lowest validation gap so far), ``curve.png`` and ``state.json`` (a readable copy of the state: timesteps,
wall time, curve). A fresh run that warm-starts by behaviour cloning first writes ``cloned.pt``, the cloned
planner. Stopped at any moment and restarted with the same command, it resumes from the last chunk's record with the
same draws as a run never stopped, and writes the other files again from it; a finished run says so. A record of
another recipe, seed or architecture is refused by name. A run carried to another machine needs only ``state.json``
and ``planner.pt`` (under 10 MB, where ``model.zip`` adds the optimiser's moments): it resumes at the recorded step
from those weights with a fresh optimiser and fresh training draws. The validation
instances are drawn with seeds from 2^31 on, which the training rounds (seeds below 2^31 - 1) never use.

``--device`` picks where the model trains (``auto``: CUDA when torch sees one). The saved files hold no device:
``planner.pt`` is written from CPU copies of the weights, and a run resumes from ``model.zip`` on any device.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from armait import evaluation
from armait.bounds import MAX_THREADS, MAX_TIMESTEPS, check_integer, check_seconds, check_seed
from armait.checkpoint_io import read_checkpoint
from armait.devices import add_device_argument, resolve_device
from armait.locks import add_wait_argument, folder_lock
from armait.outputs import atomic_write_bytes, check_output_folder, write_json
from armait.recipes import Recipe, get_recipe
from armait.resumable import (
    RECORD_FILE,
    STATE_FILE,
    canonical,
    check_identity,
    check_model,
    check_state,
    first_difference,
    learn_in_chunks,
    read_record,
    read_state,
)
from armait.scenarios import TRAINING_CASES
from armait_policies.attention import ResidualBlock
from armait_policies.heads import pointer_saturation
from sb3_tgrpo import TGRPO

#: The training case of each ``Recipe.case``, from the scenario registry (:class:`armait.scenarios.TrainingCase`).
CASES = TRAINING_CASES
#: The planner a fresh run writes right after its behaviour cloning, before any T-GRPO step (Case 1 recipes with
#: ``imitation_episodes``): what cloning alone learned.
CLONED_FILE = "cloned.pt"


def validation_instances(recipe: Recipe) -> list[dict[str, np.ndarray]]:
    env = CASES[recipe.case].validation_env(recipe)
    return evaluation.validation_instances(env, recipe.n_validation)


def plot_curve(state: dict[str, Any], path: Path) -> None:
    """The run's learning curve (greedy energy gap to the PyVRP reference against training wall time) as a PNG."""
    import matplotlib  # the backend is chosen before pyplot loads, and armait --help loads neither

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    curve = state["curve"]
    figure, axis = plt.subplots(figsize=(6, 3.6))
    axis.plot([p["wall_s"] / 60 for p in curve], [100 * p["energy_gap"] for p in curve], marker=".")
    axis.set_xlabel("training wall time (min)")
    axis.set_ylabel(f"greedy energy gap to {state['reference']} (%)")
    axis.set_title(f"{state['recipe']['name']}, seed {state['seed']}, {len(state['reference_energy_j'])} held-out")
    axis.grid(alpha=0.3)
    figure.tight_layout()

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())


#: The name of one encoder layer's module in a policy's state dict (``features_extractor.encoder.layers.3``).
ENCODER_LAYER = re.compile(r"^(.*\.encoder\.layers\.\d+)\.")


def initial_weights(policy: Any, path: Path) -> None:
    """Load a planner checkpoint's weights into ``policy`` (weights only).

    - A temporal table of another length keeps the common rows and repeats the last trained row (the clamping the
      embedding applies to later steps anyway).
    - A policy with more encoder layers than the checkpoint's (a model grown deeper) takes the checkpoint's layers
      first and starts the extra ones as identity blocks (:meth:`ResidualBlock.start_as_identity`), so it begins
      with the checkpoint's plans.

    :raises ValueError: naming a weight the two models do not share
    """
    state = dict(read_checkpoint(path)["state_dict"])
    targets = policy.state_dict()
    for key in [key for key in state if key.endswith("embedding.temporal.weight")]:
        source, length = state[key], len(targets[key])
        resized = source[-1:].expand(length, -1).clone()
        resized[: min(len(source), length)] = source[:length]
        state[key] = resized
    layers = {match.group(1) for key in targets if (match := ENCODER_LAYER.match(key))}
    grown = {layer for layer in layers if not any(key.startswith(layer + ".") for key in state)}
    for key in sorted(set(state) ^ set(targets)):
        if key in state or not any(key.startswith(layer + ".") for layer in grown):
            raise ValueError(f"{path}: weight {key!r} is in {'the checkpoint' if key in state else 'the policy'} only")
    blocks = {layer: policy.get_submodule(layer) for layer in sorted(grown)}
    for layer, block in blocks.items():
        if not isinstance(block, ResidualBlock):
            raise ValueError(f"{path}: extra layer {layer} is a {type(block).__name__}, not a residual one")
    policy.load_state_dict(state, strict=False)
    for block in blocks.values():
        block.start_as_identity()


def start_checkpoint(recipe: Recipe) -> Path | None:
    """The checkpoint whose weights start ``recipe`` (its ``init_from``, relative to the working directory), or None.

    :raises ValueError: when the file is missing, naming it and, for another recipe's run folder, how to make it
    """
    if recipe.init_from is None:
        return None
    path = Path(recipe.init_from)
    if not path.is_file():
        hint = ""
        if len(path.parts) == 3 and path.parts[0] == "runs" and path.name == "planner.pt":
            stage = path.parts[1]
            hint = (
                f": it is recipe {stage!r}'s output, so train that first (armait train-planner --recipe {stage} "
                f"--out runs/{stage} ..., with the steps docs/pretrained.md records)"
            )
        raise ValueError(f"init_from {recipe.init_from!r} is not a file{hint}")
    return path


def planner_identity(recipe: Recipe, seed: int) -> dict[str, Any]:
    """What a train-planner run is, kept in its record and checked on resume (:func:`armait.resumable.check_identity`):
    a record of a reproduce unit or of another recipe's run is refused by name."""
    return {"command": "train-planner", "recipe": recipe.name, "case": recipe.case, "seed": seed}


def carried_timesteps(weights: Path, recipe: Recipe, seed: int, timesteps: int) -> int:
    """Check that a run's carried ``planner.pt`` is this run's weights (its recipe, seed and architecture) and
    return the step it was written at: ``timesteps`` (its ``state.json``'s) or later, where the run was stopped
    between writing the weights and the state.

    :raises ValueError: naming the file and what differs
    """
    payload = read_checkpoint(weights)
    metadata = payload["metadata"]
    for key, expected in (("recipe", recipe.name), ("seed", seed)):
        if key in metadata and metadata[key] != expected:
            raise ValueError(
                f"{weights} holds the weights of another run ({key} {metadata[key]!r}, this run's is {expected!r}); "
                "carry the planner.pt of this run, or use another --out"
            )
    found = first_difference(canonical(payload["policy_kwargs"]), canonical(recipe.policy_kwargs))
    if found is not None:
        key, here, there = found
        raise ValueError(
            f"{weights} holds a planner of another architecture than recipe {recipe.name!r}: its policy_kwargs {key} "
            f"is {here!r}, the recipe's is {there!r}; carry the planner.pt of this run, or use another --out"
        )
    steps = metadata.get("timesteps")
    if not isinstance(steps, int) or isinstance(steps, bool):
        return timesteps
    if steps < timesteps:
        raise ValueError(
            f"{weights} holds the weights of step {steps:,}, but {weights.parent / STATE_FILE} records {timesteps:,}: "
            "carry the two files of one chunk"
        )
    return steps


def make_model(recipe: Recipe, seed: int, out: Path, device: str = "cpu", timesteps: int = 0) -> Any:
    """The run's T-GRPO model on ``device``: resumed from its record ``out/model.zip`` (or a ``model.zip`` of the
    earlier layout), with the record's generator states; or, where only the weights survive (``out/planner.pt``
    beside a state of ``timesteps`` > 0, as a run carried between machines keeps them), those weights with a fresh
    optimiser at step ``timesteps``; or fresh (warm-started).

    :param recipe: the run's recipe
    :param seed: the training seed
    :param out: the run folder
    :param device: a torch device (:func:`armait.devices.resolve_device`)
    :param timesteps: the env steps the run's state records
    :raises ValueError: naming a model file or ``planner.pt`` of another recipe, architecture or env
    """
    case = CASES[recipe.case]
    venv = case.make_venv(recipe)
    venv.seed(seed)
    saved = out / RECORD_FILE
    what = f"recipe {recipe.name!r}"
    if saved.is_file():
        record = read_record(saved)
        if record is not None:
            check_identity(record, planner_identity(recipe, seed), what)
        # before SB3's load, which would build the saved architecture whatever the recipe says
        check_model(saved, what, recipe.policy_kwargs, venv.observation_space, venv.action_space)
        model = TGRPO.load(saved, env=venv, device=device)
        if record is not None:
            record.restore(model)
        return model
    model = TGRPO(
        "MaitPolicy", venv, seed=seed, device=device, policy_kwargs=recipe.policy_kwargs, **recipe.tgrpo_arguments()
    )
    weights = out / "planner.pt"
    if timesteps > 0 and weights.is_file():
        steps = carried_timesteps(weights, recipe, seed, timesteps)
        initial_weights(model.policy, weights)
        model.num_timesteps = steps
        return model
    start = start_checkpoint(recipe)
    if start is not None:
        initial_weights(model.policy, start)
    else:
        case.warm_start(model, recipe, seed)
    return model


def check_run_state(state: dict[str, Any], source: str) -> dict[str, Any]:
    """Check what a train-planner state holds besides the loop's entries (:func:`armait.resumable.check_state`):
    its recipe, seed and reference energies (each finite and positive).

    :param state: the state
    :param source: where it was read, for the message
    :raises ValueError: naming ``source`` and the entry
    """
    check_state(state, source)
    if not isinstance(state.get("recipe"), dict) or not isinstance(state["recipe"].get("name"), str):
        raise ValueError(f"{source} is not a train-planner run state: its 'recipe' is no recipe")
    if not isinstance(state.get("seed"), int) or isinstance(state.get("seed"), bool):
        raise ValueError(f"{source} is not a train-planner run state: its 'seed' is {state.get('seed')!r}")
    reference = state.get("reference_energy_j")
    if not isinstance(state.get("reference"), str) or not isinstance(reference, list):
        raise ValueError(f"{source} is not a train-planner run state: it has no reference energies")
    for value in reference:
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0):
            raise ValueError(f"{source}: its reference_energy_j holds {value!r}, which is no energy (finite and > 0)")
    return state


def same_configuration(state: dict[str, Any], recipe: Recipe, seed: int, source: str) -> bool:
    """Whether a saved state is of ``recipe`` (recipe fields added since the run started take their defaults) and
    ``seed``.

    :raises ValueError: naming ``source`` when its recipe cannot be read
    """
    try:
        saved = Recipe(**state["recipe"])
    except (TypeError, ValueError) as error:
        raise ValueError(f"{source} holds a recipe this armait cannot read: {error}") from None
    return saved.to_dict() == json.loads(json.dumps(recipe.to_dict())) and state["seed"] == seed


#: The share of a chunk's validation logits at the pointer's tanh clipping from which train-planner warns that the
#: run has stalled (seed 1 of the attention-only dc50-l6 sat at 100 % from its first chunk on; docs/scale.md).
STALLED_SATURATION = 0.95


def stalled_warning(name: str, saturation: float) -> str:
    """The line train-planner prints when a chunk's pointer logits sit at the tanh clipping (no gradient passes)."""
    return (
        f"{name}: warning: {100 * saturation:.1f} % of the pointer's validation logits sit at its tanh clipping, "
        "where they pass almost no gradient: the run has likely stalled (docs/scale.md); restart it in a new --out "
        "with another --seed or a lower --set learning_rate"
    )


def train_planner(
    recipe: Recipe,
    out: Path,
    total_timesteps: int,
    seed: int,
    chunk_timesteps: int,
    pyvrp_s: float,
    device: str = "cpu",
) -> dict[str, Any]:
    """Train (or resume) the run in ``out`` until ``total_timesteps``, evaluating and saving after every chunk.

    A run folder resumes from its record ``model.zip`` alone (:mod:`armait.resumable`); one of the earlier layout
    from ``model.zip`` and ``state.json``; a carried one from ``state.json`` and ``planner.pt``. A ``state.json`` of
    0 steps with nothing trained beside it (a run stopped before its first chunk) is replaced when the configuration
    changed.

    :param recipe: the run's recipe
    :param out: the run folder
    :param total_timesteps: env steps of the whole run
    :param seed: the training seed
    :param chunk_timesteps: env steps between evaluations and saves
    :param pyvrp_s: PyVRP seconds per validation reference
    :param device: the torch device the model trains on (:func:`armait.devices.resolve_device`)
    :return: the run's state (``state.json``)
    :raises ValueError: naming the file, for a run folder of another run, recipe or architecture, or a damaged file
    """
    record_path, state_path, weights = out / RECORD_FILE, out / STATE_FILE, out / "planner.pt"
    trained = record_path.is_file() or weights.is_file()
    if not trained:
        start_checkpoint(recipe)  # a missing start fails before the run folder is made
    out.mkdir(parents=True, exist_ok=True)
    case = CASES[recipe.case]
    instances = validation_instances(recipe)
    record = read_record(record_path) if record_path.is_file() else None
    state, source = None, ""
    if record is not None:  # the record alone: state.json is only its readable copy
        state, source = record.state, str(record_path)
    elif state_path.is_file():
        state, source = read_state(state_path), str(state_path)
    if state is not None:
        check_run_state(state, source)
        if not same_configuration(state, recipe, seed, source):
            if trained or state["timesteps"] > 0:
                raise ValueError(
                    f"{source} holds a run of another configuration (recipe {state['recipe']['name']!r}, seed "
                    f"{state['seed']}); use another --out or the same --recipe, --set and --seed"
                )
            print(f"{recipe.name}: {state_path} held no trained step of another configuration; starting afresh")
            state = None
        elif len(state["reference_energy_j"]) != len(instances):
            raise ValueError(
                f"{source}: it holds {len(state['reference_energy_j'])} reference energies for the recipe's "
                f"{len(instances)} validation instances; move it away to start the run over"
            )
    if record_path.is_file():  # before the reference solves (make_model checks the spaces too)
        check_model(record_path, f"recipe {recipe.name!r}", recipe.policy_kwargs, None, None)
    if state is None:
        state = {"recipe": recipe.to_dict(), "seed": seed, "timesteps": 0, "wall_s": 0.0, "curve": []}
        state["reference"], state["reference_energy_j"] = case.reference(recipe, instances, pyvrp_s)
        write_json(state_path, state)
    fresh = state["timesteps"] == 0 and not record_path.is_file()
    start = time.perf_counter()
    model = make_model(recipe, seed, out, device, state["timesteps"])
    if fresh:  # the warm start (Case 1's behaviour cloning) is training time too
        state["warm_start_s"] = round(time.perf_counter() - start, 1)
        state["wall_s"] += state["warm_start_s"]
    reference = np.array(state["reference_energy_j"])
    begun_at = max(state["timesteps"], int(model.num_timesteps))
    evaluated: list[int] = []  # the chunks scored by this process

    def schedule_step_size(model: Any, timesteps: int) -> None:
        model.learning_rate = recipe.learning_rate_at(timesteps, chunk_timesteps)
        model._setup_lr_schedule()

    def planner_of(model: Any, state: dict[str, Any]) -> Any:
        metadata = {
            "recipe": recipe.name,
            "seed": seed,
            "timesteps": state["timesteps"],
            "wall_s": state["wall_s"],
            "policy_kwargs": recipe.policy_kwargs,
        }
        return case.planner(model.policy, recipe, metadata)

    def evaluate(model: Any, state: dict[str, Any]) -> dict[str, Any]:
        with pointer_saturation(model.policy) as counts:
            scores = case.score(planner_of(model, state), recipe, instances)
        if counts:  # a pointer policy: the share of its validation logits at the tanh clipping
            scores["pointer_saturation"] = sum(c for c, _ in counts) / max(1, sum(t for _, t in counts))
        gap = float(np.mean(np.array(scores["energy_j"]) / reference - 1.0))
        evaluated.append(state["timesteps"])
        return {"learning_rate": model.learning_rate, "energy_gap": gap, **scores}

    def save_planner(model: Any, state: dict[str, Any]) -> None:
        # from the record's model and curve alone, so that a resume writes the same files again
        point = state["curve"][-1]
        planner = planner_of(model, state)
        planner.metadata["energy_gap_greedy"] = point["energy_gap"]
        planner.save(out / "planner.pt")
        if point["energy_gap"] <= min(p["energy_gap"] for p in state["curve"]):
            planner.save(out / "best.pt")  # the chunk of the lowest validation gap so far
        plot_curve(state, out / "curve.png")
        validity = ", ".join(f"{key} {point[key]:.2f}" for key in case.validity_keys)
        resumed = "" if evaluated else "resuming at "
        print(
            f"{recipe.name}: {resumed}{state['timesteps']} steps, {state['wall_s']:.0f} s, greedy energy gap "
            f"{100 * point['energy_gap']:+.2f} % to {state['reference']}, {validity}",
            flush=True,
        )
        if point.get("pointer_saturation", 0.0) >= STALLED_SATURATION:
            print(stalled_warning(recipe.name, point["pointer_saturation"]), file=sys.stderr, flush=True)

    if fresh and recipe.imitation_episodes > 0 and recipe.init_from is None and CASES[recipe.case].experts:
        # the cloned policy before any T-GRPO step: the "behaviour cloning only" row of an ablation
        planner_of(model, state).save(out / CLONED_FILE)
    state = learn_in_chunks(
        model,
        state,
        out,
        total_timesteps,
        chunk_timesteps,
        evaluate,
        schedule_step_size,
        save_planner,
        planner_identity(recipe, seed),
    )
    if state["timesteps"] == begun_at:
        print(
            f"{recipe.name}: {out} holds a finished run ({state['timesteps']:,} steps of --timesteps "
            f"{total_timesteps:,}); nothing to train: a larger --timesteps trains on",
            flush=True,
        )
    return state


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recipe", required=True, help="a recipe of armait.recipes (dc50-l6, dc100-l6, ...)")
    parser.add_argument("--out", required=True, help="run folder (resumed when it holds a run)")
    parser.add_argument("--timesteps", type=int, default=5_000_000, help="total env steps of the run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=200_000, help="env steps between evaluations and saves")
    parser.add_argument("--pyvrp-s", type=float, default=5.0, help="PyVRP seconds per validation reference")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe entry")
    add_device_argument(parser)
    add_wait_argument(parser)


def run(args: argparse.Namespace) -> int:
    """Handler of ``armait train-planner``."""
    try:
        device = resolve_device(args.device)  # first: a device this machine lacks fails before anything is written
        # the recipe's settings, their products and the model's memory estimate (Recipe.check_budget)
        recipe = get_recipe(args.recipe).with_overrides(args.set)
        # before the reference solves and the model are built; an empty --out would mean the current folder
        out = check_output_folder(args.out, "--out")
        for name, high in (("timesteps", MAX_TIMESTEPS), ("chunk", MAX_TIMESTEPS), ("threads", MAX_THREADS)):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
            check_integer(getattr(args, name), f"--{name}", 1, high)
        check_seconds(args.pyvrp_s, "--pyvrp-s")
        check_seed(args.seed, "--seed")
    except ValueError as error:
        print(f"armait train-planner: error: {error}", file=sys.stderr)
        return 2
    th.set_num_threads(args.threads)
    try:
        # one writer per run folder: two trainings interleaved in one folder record a budget neither ran
        with folder_lock(out, "--out", wait=getattr(args, "wait_lock", False)):
            train_planner(recipe, out, args.timesteps, args.seed, args.chunk, args.pyvrp_s, device)
    except ValueError as error:
        print(f"armait train-planner: error: {error}", file=sys.stderr)
        return 2
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait train-planner``."""
    parser = subparsers.add_parser("train-planner", help="train (or resume) a learned planner from a named recipe")
    add_arguments(parser)
    parser.set_defaults(handler=run)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
