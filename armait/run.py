"""``armait run "<mission>" --out DIR``: the main job in one command, ending in a report a person reads.

1. **Plan**: the offline agentic planner turns the mission into ``DIR/plan/{spec.yaml,hyperparams.yml,trace.json}``.
   What the mission leaves out is asked for on a terminal, as ``armait plan`` asks; ``--set NAME=VALUE`` supplies
   it, and ``--paper-defaults`` takes the paper's value for each critical parameter the mission does not state.
   Off a terminal, a mission missing any is refused (exit 2) with the words that would state each in the mission.
2. **Learned planner**: the shipped checkpoint that serves the spec, with its inference search; with ``--train`` or
   ``--timesteps``, or when no checkpoint serves the mission (every MEC mission), T-GRPO + MAIT is trained through
   rl-zoo on the planned YAML (``DIR/logs/``), with a progress bar.
3. **Compare**: the learned planner and the classical baselines fly the same held-out instances, scored by the env.
4. **Report**: ``DIR/report.md`` and a self-contained ``DIR/report.html`` (:mod:`armait.report`) lead with one
   summary sentence, then the plan and why (the planner's trace), the table and PNG plots; ``DIR/energy.{md,csv}``
   hold the table, ``DIR/plan.json`` (routing missions) every planner's routes on every instance, and
   ``DIR/run.log`` a plain log of the run.

The steps are :mod:`armait.pipeline`'s; ``armait demo`` is this command on the default mission
(:data:`armait.pipeline.DEFAULT_MISSION`), and both take the options :func:`run_options` declares once.
``--device`` is where the learned planner plans and, with ``--train``, where T-GRPO trains (``auto``: CUDA when torch
sees one); the classical baselines run on the CPU.
``DIR`` must be empty or absent unless ``--force``, which replaces an earlier run's folder and nothing else: every run
lists its files in ``DIR/.armait-manifest.json``, and a folder holding any file it does not list is refused, naming
that file. The run is written into a hidden sibling folder that replaces ``DIR`` only once it is complete, so an
interrupted or failed run leaves ``DIR`` as it was, never a mix of two runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from tqdm import tqdm

from armait import pipeline
from armait.bounds import (
    MAX_RUN_INSTANCES,
    MAX_THREADS,
    MAX_TIMESTEPS,
    check_integer,
    check_seconds,
    check_seed,
)
from armait.checkpoints import SEARCH_PRESETS
from armait.devices import add_device_argument, resolve_device
from armait.evaluation import mission_instances
from armait.geo import parse_latlon
from armait.locks import LOCK_NAME, add_wait_argument, folder_lock
from armait.missions import check_run_anchor, run_checkpoint, write_run_missions
from armait.outputs import (
    check_output_folder,
    current_umask,
    files_under,
    foreign_entries,
    refuse_foreign,
    replace_folder,
    write_json,
    write_manifest,
    write_tables,
)
from armait.pipeline import DEFAULT_MISSION, TrainedPlanner, comparison_planners, fly, shipped_planner, train
from armait.plan_cli import (
    add_paper_defaults_argument,
    check_qdrant_path,
    missing_message,
    mission_notes,
    parse_sets,
    plan_with_kb,
    prompt_user,
    render_outputs,
    write_outputs,
)
from armait.report import (
    Block,
    Image,
    energy_bar_chart,
    format_cells,
    learning_curve_plot,
    markdown_table,
    read_monitor_episodes,
    trace_lines,
    write_report,
)
from armait.scenarios import get_scenario
from armait_envs.baselines import Baseline
from armait_rag.mission import MissionError, validate_mission
from sb3_tgrpo import TGRPO

#: Default T-GRPO training steps when ``--train`` is given without ``--timesteps``.
DEFAULT_TIMESTEPS = 30_000


class RunError(Exception):
    """A problem with the user's input or environment; reported as ``armait run: error: ...`` with exit 2."""


class RunLog:
    """Progress lines to stdout and, with the elapsed time, to ``run.log``.

    Lines are held in memory until :meth:`open`, so a run that fails on its input leaves no log behind.
    """

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.path: Path | None = None
        self.pending: list[str] = []

    def open(self, path: Path) -> None:
        self.path = path
        # A fresh log per run: the folder's report belongs to this run only.
        path.write_text("".join(self.pending))
        self.pending = []

    def __call__(self, message: str) -> None:
        tqdm.write(message)  # keeps an active progress bar intact
        sys.stdout.flush()
        line = f"[{time.perf_counter() - self.start:7.1f} s] {message}\n"
        if self.path is None:
            self.pending.append(line)
        else:
            with self.path.open("a") as stream:
                stream.write(line)


def check_out(out: str, force: bool) -> Path:
    """Check ``--out`` before any work: a folder that can be made and written, empty unless ``--force``, and even
    then holding nothing but an earlier run's files (those its manifest lists, :data:`armait.outputs.MANIFEST`).

    :param out: the ``--out`` value.
    :param force: whether a folder holding an earlier run may be replaced.
    :return: the folder.
    :raises RunError: naming the folder and what is wrong, and a file that is not an earlier run's.
    """
    try:
        folder = check_output_folder(out, "--out")
        # the lock file is this run's own (execute takes the folder's lock first)
        if folder.is_dir() and any(entry.name != LOCK_NAME for entry in folder.iterdir()):
            if not force:
                foreign = foreign_entries(folder)
                if not foreign:
                    raise RunError(f"--out {out!r} holds an earlier armait run; pass --force to replace it")
                raise RunError(
                    f"--out {out!r} already holds files that no armait run wrote ({foreign[0]!r}"
                    f"{f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''}): choose another --out"
                )
            refuse_foreign(folder, "--out")
    except ValueError as error:
        raise RunError(str(error)) from error
    return folder


@dataclass(frozen=True)
class RunFolder:
    """Where a run writes, a temporary folder, and where its files end up, ``--out``.

    :param work: the temporary folder, hidden, in the nearest existing folder above ``out`` (its parent when that
        exists): the folders in between do not exist yet, so renaming it to ``out`` stays on one file system.
    :param out: the ``--out`` folder.
    """

    work: Path
    out: Path

    @classmethod
    def create(cls, out: Path) -> RunFolder:
        """A new temporary folder for a run into ``out`` (which :func:`check_out` checked)."""
        existing = out.absolute().parent
        while not existing.exists():
            existing = existing.parent
        work = Path(tempfile.mkdtemp(prefix=f".{out.name or 'out'}.armait-run.", dir=existing))
        # mkdtemp makes the folder 0700; the run's folder gets the mode any folder the user makes would get
        work.chmod(0o777 & ~current_umask())
        return cls(work, out)

    def final(self, path: Path) -> Path:
        """Where ``path``, under :attr:`work`, will be once the run is published."""
        return self.out / path.relative_to(self.work)

    def publish(self) -> None:
        """Move the finished run to ``out``, replacing what was there (``--force``): the folder holds one whole run,
        the old or the new, never a mix of both. The run's manifest lists its files; an ``out`` that came to hold
        anything else while the run worked is refused, and the old folder stays as it was.

        :raises RunError: naming a file in ``out`` that no armait run wrote.
        """
        write_manifest(self.work, "run", files_under(self.work))
        if self.out.is_dir():
            try:
                refuse_foreign(self.out, "--out")
            except ValueError as error:
                raise RunError(str(error)) from error
        replace_folder(self.work, self.out)  # the old run stays where it was on a failure


def validate_args(args: argparse.Namespace) -> None:
    """Check the options, and resolve ``--device`` (``args.device`` becomes ``"cpu"`` or ``"cuda"``).

    :raises RunError: naming the bad option
    """
    try:  # first: a device this machine lacks fails before anything is planned or written
        args.device = resolve_device(args.device)
    except ValueError as error:
        raise RunError(str(error)) from error
    if args.search not in SEARCH_PRESETS:
        raise RunError(f"--search must be one of {list(SEARCH_PRESETS)}, got {args.search!r}")

    try:  # every budget bounded before anything is planned or allocated
        if args.timesteps is not None:
            check_integer(args.timesteps, "--timesteps", 1, MAX_TIMESTEPS)
        check_integer(args.instances, "--instances", 1, MAX_RUN_INSTANCES)
        check_seconds(args.time_limit, "--time-limit")
        check_seed(args.seed, "--seed")
        if args.threads != -1:
            check_integer(args.threads, "--threads", 1, MAX_THREADS)
    except ValueError as error:
        raise RunError(str(error)) from error

    try:
        args.overrides = parse_sets(args.set or [])
    except ValueError as error:
        raise RunError(str(error)) from error

    try:  # where the mission lies on the map: mission files and map plots (armait.missions, armait.geomap)
        args.anchor = None if args.anchor_latlon is None else parse_latlon(args.anchor_latlon, "--anchor-latlon")
    except ValueError as error:
        raise RunError(str(error)) from error


@dataclass
class Learned:
    """The learned planner of a run.

    :param planner: it, behind the baselines' interface.
    :param label: how it was obtained, for the summary sentence.
    :param run_folder: the rl-zoo run folder when it was trained here, else None.
    :param metadata: what a shipped checkpoint records about its training.
    """

    planner: Any
    label: str
    run_folder: Path | None = None
    metadata: dict[str, Any] = field(default_factory=dict)


def architecture(policy: Any) -> str:
    """The policy's encoder in plain words: "MAIT in its attention-only configuration (6 attention layers, ...)"."""
    return f"MAIT in its {policy.features_extractor.encoder.describe()}"


def learned_planner(spec: Any, hyperparams: Path, args: argparse.Namespace, folder: RunFolder, log: RunLog) -> Learned:
    """The shipped checkpoint's planner that serves ``spec``, or a T-GRPO model trained here (into ``folder``)."""
    train_here = args.train or args.timesteps is not None
    try:
        learned = None if train_here else shipped_planner(spec, args.search, args.device)
    except ValueError as error:  # a shipped file failing its SHA-256 check
        raise RunError(str(error)) from error
    if learned is not None:
        meta = learned.metadata
        decoding, prefix = get_scenario(spec.scenario).shipped_words(learned, args.search)
        log(
            f"[2/4] learned planner: shipped checkpoint {meta.get('checkpoint')} (recipe {meta.get('recipe')}, "
            f"{meta.get('timesteps')} training "
            f"steps, seed {meta.get('seed')}), {decoding}; --train trains from scratch instead"
        )
        label = f"{prefix}shipped checkpoint {meta.get('checkpoint')}, {architecture(learned.policy)}, {decoding}"
        return Learned(learned, label, metadata=meta)

    timesteps = args.timesteps or DEFAULT_TIMESTEPS
    why = "as asked" if train_here else "no shipped checkpoint serves this mission"
    log(f"[2/4] train: T-GRPO + MAIT for {timesteps} steps through rl-zoo ({why}), logs in {folder.out / 'logs'}")
    start = time.perf_counter()
    # rl-zoo's own tables would interleave with the progress bar; the learning curve in the report replaces them.
    quiet = ["--progress", "--verbose", "0"]
    model_path = train(
        spec.env_id, hyperparams, folder.work / "logs", timesteps, args.seed, args.threads, args.device, quiet
    )
    log(f"      trained in {time.perf_counter() - start:.0f} s: {folder.final(model_path)}")
    planner = TrainedPlanner(TGRPO.load(model_path, device=args.device))
    label = f"{architecture(planner.model.policy)}, trained here for {timesteps} steps"
    return Learned(planner, label, run_folder=model_path.parent)


def compare(learned: Baseline, spec: Any, args: argparse.Namespace, log: Callable[[str], None]) -> dict[str, Any]:
    """Fly every planner on the held-out instances with a progress bar; return the scenario, the env, instances,
    final infos per planner and (where the scenario records them, MEC) each episode's UAV paths per planner."""
    scenario = get_scenario(spec.scenario)
    try:
        env = scenario.make_env(spec.env_kwargs)
    except ValueError as error:
        raise RunError(f"the planned env {spec.env_id} {spec.env_kwargs} cannot be built: {error}") from error
    instances = mission_instances(env, args.instances, args.seed)
    planners = comparison_planners(learned, scenario, args.time_limit)
    recorder = scenario.recorder(env)
    paths: dict[str, np.ndarray] = {}
    tracks: dict[str, list[np.ndarray]] = {}  # MEC: every episode's path, for the mission files
    plural = "s" if len(instances) != 1 else ""
    held_out = f"{len(instances)} held-out instance{plural} (seeds from {args.seed + 10_000})"
    log(f"[3/4] compare: {', '.join(planners)} on {held_out}")
    with tqdm(total=len(planners) * len(instances), desc="compare", unit="episode", file=sys.stderr) as bar:

        def on_episode(name: str, k: int, info: dict[str, Any]) -> None:
            if recorder is not None:
                path = recorder.take(instances[k])
                tracks.setdefault(name, []).append(path)
                if k == 0:
                    paths[name] = path
            bar.set_postfix_str(name)
            bar.update()

        results = fly(planners, env if recorder is None else recorder, instances, args.seed, on_episode)
    return {
        "scenario": scenario,
        "env": env,
        "routing": scenario.routing,
        "instances": instances,
        "results": results,
        "paths": paths,
        "tracks": tracks,
    }


def build_blocks(
    args: argparse.Namespace, folder: RunFolder, comparison: dict[str, Any], learned: Learned, wall_s: float
) -> tuple[list[Any], str, list[dict[str, Any]], list[list[str]]]:
    """The report's blocks, its summary sentence, the table's rows (unformatted) and its cells (header first)."""
    scenario, env, instances, results = (comparison[key] for key in ("scenario", "env", "instances", "results"))
    columns = scenario.columns
    rows = [env.result_row(name, infos) for name, infos in results.items()]
    header = ["planner", *(title for _, title, _ in columns)]
    cells = format_cells(rows, columns)
    summary = scenario.summary(header, cells, len(instances), learned.label)

    plan = folder.work / "plan"
    spec = yaml.safe_load((plan / "spec.yaml").read_text())
    hyperparams = (plan / "hyperparams.yml").read_text()
    trace_path = plan / "trace.json"
    trace = json.loads(trace_path.read_text()) if trace_path.is_file() else {}
    model, training = spec.get("model", {}), spec.get("training", {})

    blocks = [Block("p", summary), Block("h2", "Plan")]
    blocks.append(Block("p", f"Mission: {spec.get('mission', args.mission)}"))

    for note in mission_notes(trace):  # what was read otherwise than written, or taken by --paper-defaults
        blocks.append(Block("p", f"Note: {note}"))
    sizes = [["setting", "value"], ["env", str(spec.get("env_id"))], ["scenario", str(spec.get("scenario"))]]
    sizes += [[str(key), str(value)] for key, value in spec.get("env_kwargs", {}).items()]
    blocks.append(Block("table", rows=sizes))
    blocks.append(
        Block(
            "p",
            f"Planned architecture: MAIT with {model.get('n_layers')} layers at attention ratio "
            f"{model.get('attention_ratio')} (d_model {model.get('d_model')}, {model.get('n_heads')} heads, "
            f"{model.get('encoder')} encoder, {model.get('order')} order, {model.get('head')} head), trained with "
            f"{training.get('algorithm')} (group size {training.get('group_size')}).",
        )
    )
    if learned.run_folder is None:
        meta = learned.metadata
        blocks.append(
            Block(
                "p",
                f"Learned planner: the shipped checkpoint {meta.get('checkpoint')} (recipe {meta.get('recipe')}, "
                f"{meta.get('timesteps')} training "
                f"steps, seed {meta.get('seed')}; its own architecture: {meta.get('policy_kwargs')}), planning with "
                f"the {args.search} search. Pass --train to train the planned architecture instead.",
            )
        )
    else:
        blocks.append(Block("p", f"Learned planner: {learned.label} (rl-zoo run {folder.final(learned.run_folder)})."))
    blocks.append(Block("p", "Hyperparameters (plan/hyperparams.yml, rl-zoo format):"))
    blocks.append(Block("code", hyperparams))

    blocks.append(Block("h2", "Why: the planner's trace"))
    sources = spec.get("sources") or []
    if sources:
        blocks.append(Block("p", "The spec cites: " + ", ".join(str(source) for source in sources) + "."))
    lines = trace_lines(trace)
    blocks.append(Block("list", rows=[[line] for line in lines]) if lines else Block("p", "(no trace.json)"))

    seeds = f"{args.seed + 10_000}..{args.seed + 10_000 + len(instances) - 1}"
    blocks.append(Block("h2", f"Comparison on {len(instances)} held-out instances (seeds {seeds})"))
    blocks.append(Block("table", rows=[header, *cells]))
    key, unit = env.ENERGY_COLUMN
    budget = scenario.budget_note(args.time_limit)
    blocks.append(Block("p", f"Means over the instances, scored by the env.{budget} The run took {wall_s:.0f} s."))

    blocks.append(Block("h2", "Plots"))
    names = [str(row["planner"]) for row in rows]
    bar = energy_bar_chart(names, [float(row[key]) for row in rows], unit)
    blocks.append(Block("images", images=[Image("energy.png", f"mean energy per planner ({unit})", bar)]))
    anchor = getattr(args, "anchor", None)
    maps = scenario.plan_images(comparison, anchor)
    if maps:
        blocks.append(Block("images", images=maps))
    if anchor is not None:
        blocks.append(
            Block(
                "p",
                f"On the map: the {scenario.anchor_point} at {anchor[0]:g}, {anchor[1]:g} (WGS84; azimuthal "
                "equidistant projection centred there). missions/ holds every planner's plan of every instance as "
                "mission files for a ground station: QGroundControl .plan, QGC WPL 110 .waypoints and GeoJSON "
                '(docs/usage.md, "From a map to a flight").',
            )
        )
    if learned.run_folder is not None:
        steps, returns = read_monitor_episodes(learned.run_folder)
        if len(returns):
            curve = learning_curve_plot(steps, returns)
            blocks.append(Block("images", images=[Image("learning_curve.png", "T-GRPO learning curve", curve)]))
        else:
            blocks.append(Block("p", "Training ended before any episode finished: no learning curve."))
    return blocks, summary, rows, [header, *cells]


def execute(args: argparse.Namespace) -> int:
    """The run, raising :class:`RunError` for what the user can fix.

    Everything is written into a temporary folder, which becomes ``--out`` only when the run is complete: a run that
    fails or is interrupted leaves ``--out`` as it was (absent, or another run's whole folder).
    """
    validate_args(args)
    # rag's modules switch Haystack's telemetry off before they import it (armait_rag.offline)

    try:
        mission = validate_mission(args.mission)
    except MissionError as error:
        raise RunError(str(error)) from error

    try:
        out = check_output_folder(args.out, "--out")
    except ValueError as error:
        raise RunError(str(error)) from error
    # One writer per folder: a second run into it is refused (or waits) before it checks or plans anything. The lock
    # is released once the run is published, or removed with the folder it made when the run fails.
    with folder_lock(out, "--out", wait=getattr(args, "wait_lock", False)):
        out = check_out(args.out, args.force)
        folder = RunFolder.create(out)
        try:
            write_run(args, mission, folder)
            folder.publish()
        finally:
            shutil.rmtree(folder.work, ignore_errors=True)  # gone already once published
    return 0


def _on_terminal() -> bool:
    """Whether someone can be asked: stdin is a terminal."""
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (ValueError, OSError):  # a closed or detached stdin
        return False


def plan_step(args: argparse.Namespace, mission: str, folder: Path) -> tuple[Any, Path, list[str]]:
    """Step 1: plan ``mission`` into ``folder``. On a terminal the planner asks for what the mission leaves out or
    states unclearly (``armait plan``'s clarification, :func:`armait.plan_cli.prompt_user`); ``--set`` and
    ``--paper-defaults`` supply it otherwise.

    :param args: the run's options (``overrides``, the parsed ``--set``; ``paper_defaults``; ``qdrant_path``).
    :param mission: the validated mission.
    :param folder: where spec.yaml, hyperparams.yml and trace.json go.
    :return: the spec, the path of the hyperparameter file and the reader's notes.
    :raises MissingParameters: when parameters are missing or unclear and nobody can be asked.
    """
    ask = prompt_user if _on_terminal() else None
    if ask is None and not args.overrides and not args.paper_defaults:
        return pipeline.plan(mission, folder, args.qdrant_path)  # the mission alone: armait demo's plan step
    check_qdrant_path(args.qdrant_path)
    result = plan_with_kb(
        mission, qdrant_path=args.qdrant_path, overrides=args.overrides, ask=ask, paper_defaults=args.paper_defaults
    )
    write_outputs(folder, render_outputs(result))
    return result.spec, folder / "hyperparams.yml", mission_notes(result.trace)


def write_run(args: argparse.Namespace, mission: str, folder: RunFolder) -> None:
    """Plan, get the learned planner, compare and write the report, all into ``folder.work``."""
    from armait_rag.agent import MissingParameters, PlanningError  # Haystack: loaded by a run, not by armait --help

    out, work = folder.out, folder.work
    log = RunLog()
    log(f"armait run: {mission}")
    log("[1/4] plan: the offline agentic planner reads the mission")
    try:
        spec, hyperparams, notes = plan_step(args, mission, work / "plan")
    except MissingParameters as error:
        why = error.reason or "stdin is not a terminal, so nobody can be asked"
        raise RunError(missing_message(error.questions, why)) from error
    except (MissionError, PlanningError, ValueError) as error:
        raise RunError(str(error)) from error
    log.open(work / "run.log")
    log(
        f"      {spec.env_id} {spec.env_kwargs}; MAIT {spec.model.n_layers} layers at "
        f"{spec.model.attention_ratio} attention, {spec.model.head} head; T-GRPO G={spec.training.group_size} "
        f"({out / 'plan'})"
    )
    for note in notes:  # what the planner read differently or not at all: said here, not only in trace.json
        log(f"      note: {note}")
    anchor = getattr(args, "anchor", None)  # validate_args parsed --anchor-latlon
    if anchor is not None:  # an area the projection cannot hold is refused before anything is trained
        try:
            env = gym.make(spec.env_id, **spec.env_kwargs)
            check_run_anchor(get_scenario(spec.scenario).area_sides(env))
        except ValueError as error:
            raise RunError(str(error)) from error
    learned = learned_planner(spec, hyperparams, args, folder, log)
    comparison = compare(learned.planner, spec, args, log)
    wall_s = time.perf_counter() - log.start
    blocks, summary, rows, table = build_blocks(args, folder, comparison, learned, wall_s)
    log("[4/4] report")
    log(markdown_table(table))
    write_tables(work, rows, comparison["scenario"].columns, label="planner")
    record = comparison["scenario"].plan_record(comparison)
    if record is not None:  # the routes themselves, for a user to fly (docs/usage.md gives the schema)
        write_json(work / "plan.json", record)
    if anchor is not None:  # the plans as files a ground station flies (docs/usage.md, "From a map to a flight")
        missions = write_run_missions(work / "missions", comparison, anchor, "mait+tgrpo", run_checkpoint(learned))
        log(f"      {len(missions)} mission files in {out / 'missions'}")
    written = write_report(work, "armait run report", blocks)
    log(summary)
    log(f"wrote {', '.join(str(folder.final(path)) for path in written)}, {out / 'energy.md'}, {out / 'energy.csv'}")
    log(f"done in {time.perf_counter() - log.start:.0f} s")


def run_command(args: argparse.Namespace) -> int:
    """Handler of ``armait run`` and ``armait demo``."""
    try:
        return execute(args)
    except RunError as error:
        print(f"armait {args.command}: error: {error}", file=sys.stderr)
        return 2


def run_options() -> argparse.ArgumentParser:
    """The options of ``armait run`` and ``armait demo``, declared once: the parent parser of both."""
    options = argparse.ArgumentParser(add_help=False)
    options.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    options.add_argument(
        "--force", action="store_true", help="replace an --out folder holding an earlier armait run (never other files)"
    )
    options.add_argument(
        "--train", action="store_true", help="train from scratch even when a shipped checkpoint serves"
    )
    options.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help=f"train for this many steps (implies --train, which defaults to {DEFAULT_TIMESTEPS})",
    )
    options.add_argument("--seed", type=int, default=0, help="training seed; held-out instances use seed + 10000 on")
    options.add_argument(
        "--search", default="augment", help="the shipped planner's search: greedy, sample, augment, ..."
    )
    options.add_argument("--instances", type=int, default=5, help="held-out instances for the comparison")
    options.add_argument("--time-limit", type=float, default=2.0, help="PyVRP search seconds per instance")
    options.add_argument("--threads", type=int, default=-1, help="torch threads while training (-1: torch default)")
    options.add_argument("--qdrant-path", default=None, help="knowledge-base folder (default: the user cache dir)")
    options.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="an env parameter (or scenario/objective) the mission does not state, as in armait plan; repeatable",
    )
    options.add_argument(
        "--anchor-latlon",
        default=None,
        metavar="LAT,LON",
        help="place the mission on the map: the depot (data collection) or the area's centre (MEC) at this "
        "latitude and longitude; adds mission files under OUT/missions/ and maps to the report",
    )
    add_paper_defaults_argument(options)
    add_device_argument(options)
    add_wait_argument(options)
    return options


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait run`` and ``armait demo``, which is ``armait run`` on the default mission."""
    options = run_options()
    run = subparsers.add_parser(
        "run",
        parents=[options],
        help="the main job: plan a mission, get a learned planner, compare with classical baselines, write a report",
        description="Plan a mission with the agentic planner, use the shipped checkpoint that serves it (or train "
        "with --train/--timesteps), compare it with the classical baselines on held-out instances, and write "
        "report.md, a self-contained report.html, energy.{md,csv} and run.log into --out. The learned planner "
        "plans, and trains, on --device.",
    )
    run.add_argument("mission", nargs="?", default=DEFAULT_MISSION, help="the mission in plain language")
    run.set_defaults(handler=run_command)
    demo = subparsers.add_parser(
        "demo",
        parents=[options],
        help="armait run on the default mission",
        description=f"armait run on the default mission: {DEFAULT_MISSION!r}.",
    )
    demo.set_defaults(handler=run_command, mission=DEFAULT_MISSION)
