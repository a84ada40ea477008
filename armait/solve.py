"""``armait solve``: plan data-collection missions with the learned planner and the classical solvers.

(``armait solve --scenario mec`` compares the Case 1 planners instead: :mod:`armait.solve_mec`.)

- ``armait solve --instances FILE.json --planners learned,pyvrp,savings,nearest --json OUT.json``: explicit instances
  (a list of objects with ``depot_xy``, ``devices_xy`` and ``data_mb`` in metres and MB, and optional ``n_uavs``,
  ``storage_mb``, ``battery_mah``, ``area_m``); OUT.json holds, per instance and planner, ``energy_wh``,
  ``route_length_m`` (total horizontal length), ``n_routes``, ``uncollected``, ``invalid_actions``,
  ``solve_time_s`` and ``routes`` (per UAV, the 0-based indices of the input's devices it visits, in order;
  docs/usage.md gives the schema), and ``checkpoints``: per learned planner, the ``path`` and ``sha256`` of the
  checkpoint that flew. No output is a shipped file or an input of the command (docs/limits.md). An instance may
  give ``depot_latlon`` and ``devices_latlon`` in WGS84 degrees instead (:mod:`armait.geo`: projected around the
  depot, planned in metres, the routes indexing the same devices);
  ``--missions DIR`` also writes each plan as mission files for a ground station (:mod:`armait.missions`).
- ``armait solve --n-devices 500``: one random instance, the classical solvers, route plots and a table in ``--out``.

A planner name with the suffix ``+ls`` (``learned+ls``, ``greedy+ls``, ...) polishes that planner's plan with one
descent of PyVRP's local search (:class:`armait_envs.solvers.RoutePolisher`); ``learned+ls`` polishes its cheapest few
candidates (:func:`armait.checkpoints.polish_count`) and keeps the best. Every plan is scored by the env. The learned
planner uses the shipped checkpoint that serves the instance's size (:func:`armait.checkpoints.checkpoint_for`) unless
``--checkpoint`` names one.

``pyvrp-warm`` starts PyVRP from the better of the savings and sweep-tours plans, and ``learned+pyvrp`` (the anytime
planner) from the learned plan polished by local search; for both, ``--time-limit`` is the whole wall time,
construction included (for ``pyvrp`` it is the search time after PyVRP's own set-up). The learned planners run on
``--device`` (``auto``: CUDA when torch sees one); the
classical solvers on the CPU.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm import tqdm

from armait.checkpoint_io import checkpoint_path
from armait.checkpoints import SHIPPED_SECTORS, checkpoint_for, load_planner
from armait.evaluation import plan_figures, plan_routes
from armait.geo import geographic_item, instance_kind
from armait.missions import SolveMissions
from armait.outputs import ROUTE_COLUMNS, check_output_target, save_route_plot, write_json, write_tables
from armait_envs.contract import evaluate
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.params import real_array
from armait_envs.solvers import LocalSearchPolish, WarmStartPyVrp, make_solvers, model_bounds, warm_pyvrp

PLANNERS = ("learned", "pyvrp", "savings", "nearest", "greedy4", "sweep", "sweep-tours", "pyvrp-warm", "learned+pyvrp")
#: The planners ``armait solve`` runs when ``--planners`` is not given: the learned one and the classical solvers.
DEFAULT_PLANNERS = PLANNERS[:7]
#: Planner names that were renamed, with the name that replaced them.
RENAMED = {"greedy": "greedy4"}
POLISH_SUFFIX = "+ls"
INSTANCE_KEYS = ("depot_xy", "devices_xy", "data_mb")
OPTIONAL_KEYS = ("n_uavs", "storage_mb", "battery_mah", "area_m")
#: Devices per instance the command accepts (the env's arrays and PyVRP's matrix are allocated for N).
MAX_DEVICES = 10_000
#: UAVs per instance the command accepts.
MAX_UAVS = 100


#: Bytes an ``--instances`` file may hold: about 50 instances of :data:`MAX_DEVICES` devices or 10,000 of 50. Read
#: as JSON, a file takes about 20 times its size in memory, so the bound keeps that under 1 GB (docs/limits.md).
MAX_INSTANCES_BYTES = 32 * 2**20
#: Instances an ``--instances`` file may list (each gets its own env and one plan per planner).
MAX_INSTANCES = 10_000
#: Digits of a JSON integer beyond which it cannot be a float64 (about 1.8e308) and is not converted.
MAX_INTEGER_DIGITS = 309


class InputError(ValueError):
    """Bad command-line input: reported on stderr with exit status 2."""


class LongInteger:
    """A JSON integer of more than :data:`MAX_INTEGER_DIGITS` digits, left unconverted (converting thousands of digits
    is slow and Python refuses it above 4,300) so that the field that holds it is refused by name.

    :param digits: the integer as written in the file
    """

    def __init__(self, digits: str) -> None:
        self.digits = len(digits.lstrip("-"))

    def __repr__(self) -> str:
        return f"<an integer of {self.digits} digits>"


def json_integer(digits: str) -> int | LongInteger:
    """A JSON integer as ``int``, or as a :class:`LongInteger` when no float64 could hold it."""
    return LongInteger(digits) if len(digits.lstrip("-")) > MAX_INTEGER_DIGITS else int(digits)


def read_instances(path: Path) -> list[dict[str, Any]]:
    """Parse and check an instances file; every problem names the instance index and the field.

    The file may hold at most :data:`MAX_INSTANCES_BYTES` bytes and :data:`MAX_INSTANCES` instances, checked before
    any instance is converted (one more byte than allowed is read, so a device or a pipe is refused as quickly).

    :raises InputError: on a missing, unreadable or too large file, bad JSON, or a bad instance
    """
    try:
        with path.open("rb") as file:
            text = file.read(MAX_INSTANCES_BYTES + 1)
    except OSError as error:
        raise InputError(f"--instances {str(path)!r}: cannot read it ({error.strerror})") from error
    if len(text) > MAX_INSTANCES_BYTES:
        raise InputError(f"--instances {str(path)!r} is larger than {MAX_INSTANCES_BYTES // 2**20} MiB")
    try:
        data = json.loads(text, parse_int=json_integer)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"--instances {str(path)!r} is not JSON: {error}") from error
    except RecursionError as error:  # the decoder recurses once per level of nesting
        raise InputError(f"--instances {str(path)!r} nests its JSON too deeply for an instances file") from error
    if not isinstance(data, list) or not data:
        raise InputError(f"--instances {str(path)!r} must hold a non-empty JSON list of instance objects")
    if len(data) > MAX_INSTANCES:
        raise InputError(f"--instances {str(path)!r} lists {len(data)} instances, more than {MAX_INSTANCES}")

    instances = []
    for k, item in enumerate(data):
        where = f"instances[{k}]"
        if not isinstance(item, dict):
            raise InputError(f"{where} must be an object, got {type(item).__name__}")
        kind, first = instance_kind(item), instance_kind(data[0])
        if kind and first and kind != first:  # one file, one kind: a plan's files would otherwise mix map and metres
            raise InputError(f"{where} is {kind} but instances[0] is {first}: one --instances file holds one kind")
        place = None
        if kind == "geographic":  # degrees: projected to the metres the planners plan in (armait.geo)
            try:
                item, place = geographic_item(item, where, MAX_DEVICES)
            except ValueError as error:
                raise InputError(str(error)) from error
        unknown = sorted(set(item) - set(INSTANCE_KEYS) - set(OPTIONAL_KEYS))
        missing = [key for key in INSTANCE_KEYS if key not in item]
        if unknown or missing:
            raise InputError(f"{where}: missing key(s) {missing}, unknown key(s) {unknown}")
        try:  # strings and booleans are refused, not cast to numbers
            arrays = {key: real_array(item[key], f"{where}.{key}") for key in INSTANCE_KEYS}
        except ValueError as error:
            raise InputError(str(error)) from error
        n = arrays["data_mb"].shape[0] if arrays["data_mb"].ndim == 1 else -1
        if arrays["devices_xy"].shape != (n, 2) or not 1 <= n <= MAX_DEVICES:
            raise InputError(
                f"{where}: devices_xy must have shape (N, 2) and data_mb shape (N,) with 1 <= N <= {MAX_DEVICES}, got "
                f"{arrays['devices_xy'].shape} and {arrays['data_mb'].shape}"
            )
        options = {key: item[key] for key in OPTIONAL_KEYS if key in item}
        for key, value in options.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise InputError(f"{where}.{key} must be a positive number, got {value!r}")
        if "n_uavs" in options and (int(options["n_uavs"]) != options["n_uavs"] or options["n_uavs"] > MAX_UAVS):
            raise InputError(f"{where}.n_uavs must be an integer in [1, {MAX_UAVS}], got {options['n_uavs']!r}")
        instances.append({"arrays": arrays, "options": options, "place": place})
    return instances


def make_env(instance: dict[str, Any], where: str):
    """The env that prices ``instance`` (its optional constants applied)."""
    arrays, options = instance["arrays"], instance["options"]
    kwargs: dict[str, Any] = {"n_devices": len(arrays["data_mb"]), "n_uavs": int(options.get("n_uavs", 4))}
    kwargs.update({key: float(options[key]) for key in ("storage_mb", "battery_mah", "area_m") if key in options})

    try:
        env = UavDataCollectionEnv(**kwargs)
        # before any planner: energies beyond the solvers' integer model would overflow inside PyVRP and OR-Tools
        model_bounds(env.validate_instance(arrays), env)
    except ValueError as error:
        raise InputError(f"{where}: {error}") from error
    return env


def plan_line(name: str, figures: dict[str, Any], n_devices: int) -> str:
    """'greedy 12.34 Wh', naming the devices left uncollected, so a plan that served nothing never reads as cheap."""
    missed = figures["uncollected"]
    return f"{name} {figures['energy_wh']:.2f} Wh" + (
        f" ({missed} of {n_devices} devices uncollected)" if missed else ""
    )


def base_name(name: str) -> str:
    """The planner under an optional ``+ls`` suffix."""
    return name.removesuffix(POLISH_SUFFIX)


def make_planners(names: list[str], args: argparse.Namespace, max_n: int) -> dict[str, Any]:
    solvers: dict[str, Any] = make_solvers(args.time_limit)
    planners = {}
    for name in names:
        if base_name(name) in ("learned", "learned+pyvrp"):
            path = Path(args.checkpoint) if args.checkpoint is not None else checkpoint_for(max_n)
            planners[name] = load_planner(
                path,
                args.search,
                n_devices=max_n,
                polish=name.endswith(POLISH_SUFFIX) or base_name(name) == "learned+pyvrp",
                distance_bias=args.distance_bias,
                device=args.device,
                sectors=sector_choice(args.sector_checkpoint),
            )
            if base_name(name) == "learned+pyvrp":  # the anytime planner: PyVRP from the learned plan, T in all
                planners[name] = WarmStartPyVrp([planners[name]], args.time_limit, name="learned+pyvrp")
        elif base_name(name) == "pyvrp-warm":
            planners[name] = warm_pyvrp(args.time_limit)
        else:
            planner = solvers[base_name(name)]
            planners[name] = LocalSearchPolish(planner) if name.endswith(POLISH_SUFFIX) else planner
    return planners


#: ``--sector-checkpoint own``: the learned planner's own policy builds the sectors' tours.
OWN_SECTORS = "own"


def sector_choice(option: str | None) -> str | None:
    """``load_planner``'s ``sectors`` for a ``--sector-checkpoint`` value: the shipped default when it is absent,
    none for :data:`OWN_SECTORS`, else the file it names."""
    if option is None:
        return SHIPPED_SECTORS
    return None if option == OWN_SECTORS else option


def check_learned_options(args: argparse.Namespace, learned: bool) -> None:
    """Refuse the learned planners' options when no learned planner runs (they would be ignored without a word), and
    a ``--checkpoint`` or ``--sector-checkpoint`` that names no file, before anything is read or planned.

    :param args: the command's options
    :param learned: whether ``--planners`` names a learned planner
    :raises InputError: naming the option and its value
    """
    given = {
        "--checkpoint": args.checkpoint,
        "--sector-checkpoint": args.sector_checkpoint,
        "--distance-bias": args.distance_bias,
    }
    for option, value in given.items():
        if value is not None and not learned:
            raise InputError(
                f"{option} {value!r} serves the learned planners (learned, learned+ls, learned+pyvrp); --planners "
                f"{args.planners!r} names none, so it would be ignored"
            )
    for option in ("--checkpoint", "--sector-checkpoint"):
        if given[option] is not None and not (option == "--sector-checkpoint" and given[option] == OWN_SECTORS):
            try:
                checkpoint_path(given[option], option)
            except ValueError as error:
                raise InputError(str(error)) from error


def checkpoint_records(planners: dict[str, Any]) -> dict[str, dict[str, str]]:
    """Which checkpoint each learned planner flew: planner name -> ``path`` and ``sha256`` of the file read (and
    ``sector_path``, ``sector_sha256`` of a ``--sector-checkpoint``), for the ``--json`` file.

    :param planners: the planners by name (a warm start's starters are looked into)
    """
    records = {}
    for name, planner in planners.items():
        for part in getattr(planner, "starters", [planner]):
            metadata = getattr(part, "metadata", None)
            if isinstance(metadata, dict) and "checkpoint_sha256" in metadata:
                record = {"path": metadata["checkpoint_path"], "sha256": metadata["checkpoint_sha256"]}
                if "sector_checkpoint_sha256" in metadata:
                    record["sector_path"] = metadata["sector_checkpoint_path"]
                    record["sector_sha256"] = metadata["sector_checkpoint_sha256"]
                records[name] = record
    return records


def solve_instances(args: argparse.Namespace) -> int:
    names = [name.strip() for name in args.planners.split(",") if name.strip()]
    for name in names:
        if base_name(name) in RENAMED:
            new = RENAMED[base_name(name)] + name[len(base_name(name)) :]
            raise InputError(
                f"--planners: {name!r} is now {new!r} (four interleaved nearest-neighbour tours; 'nearest' is the "
                "single-tour one)"
            )
    bad = [name for name in names if base_name(name) not in PLANNERS]
    if bad or not names:
        raise InputError(
            f"--planners must be a comma-separated subset of {list(PLANNERS)}, each optionally with the suffix "
            f"{POLISH_SUFFIX!r}, got {args.planners!r}"
        )
    if args.sector_checkpoint is not None and not any(base_name(n) in ("learned", "learned+pyvrp") for n in names):
        raise InputError("--sector-checkpoint serves the learned planners; --planners names none")
    check_learned_options(args, any(base_name(n) in ("learned", "learned+pyvrp") for n in names))
    instances = read_instances(Path(args.instances))
    envs = [make_env(instance, f"instances[{k}]") for k, instance in enumerate(instances)]
    out = Path(args.json)
    if out.exists() and out.is_dir():
        raise InputError(f"--json {str(out)!r} is a folder, not a file")
    inputs = {
        "--instances": args.instances,
        "--checkpoint": args.checkpoint,
        "--sector-checkpoint": args.sector_checkpoint,
    }
    try:  # neither a shipped file nor an input of this command: refused before anything is planned
        check_output_target(out, "--json", inputs)
    except ValueError as error:
        raise InputError(str(error)) from error
    # The writer creates missing folders, so only an existing file on the way can stop it: say so before solving.
    blocker = next((folder for folder in out.resolve().parents if folder.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise InputError(f"--json {str(out)!r} lies under the file {str(blocker)!r}, not a folder")
    planners = make_planners(names, args, max(len(inst["arrays"]["data_mb"]) for inst in instances))

    try:  # --missions and --anchor-latlon: checked, and the folder too, before anything is planned
        missions = SolveMissions.for_routes(args, instances, planners)
    except ValueError as error:
        raise InputError(str(error)) from error
    for planner in planners.values():
        for learned in [part for part in getattr(planner, "starters", [planner]) if hasattr(part, "decomposition")]:
            for k, (instance, env) in enumerate(zip(instances, envs, strict=True)):
                try:
                    learned.decomposition(env.validate_instance(instance["arrays"]), env)
                except ValueError as error:
                    raise InputError(f"instances[{k}]: {error}") from error

    results = []
    # On a terminal, a bar over every (instance, planner) plan: an instance of thousands of devices takes seconds.
    progress = tqdm(total=len(instances) * len(planners), desc="armait solve", unit="plan", disable=None, leave=False)
    for k, (instance, env) in enumerate(zip(instances, envs, strict=True)):
        row: dict[str, Any] = {"instance": k, "n_devices": len(instance["arrays"]["data_mb"])}
        for name, planner in planners.items():
            progress.set_postfix_str(f"instance {k}, {name}")
            info = planner.evaluate(env, instance["arrays"], seed=args.seed)
            row[name] = {**plan_figures(info), "routes": plan_routes(info)}
            if missions is not None:
                missions.plans.append((k, name, info))
            progress.update()
        results.append(row)
        progress.write(f"instance {k}: " + ", ".join(plan_line(name, row[name], row["n_devices"]) for name in planners))
    progress.close()
    payload = {"planners": names, "search": args.search, "time_limit_s": args.time_limit, "results": results}
    payload["checkpoints"] = checkpoint_records(planners)
    status = write_results(out, payload)
    if missions is not None:
        write_missions(lambda: missions.write_routes(envs, instances), args.missions)
    return status


def write_missions(write: Any, folder: str) -> None:
    """Run a ``--missions`` writer; a failure is an input error that names the folder."""
    try:
        written = write()
    except (OSError, ValueError) as error:
        raise InputError(f"--missions {folder!r}: {getattr(error, 'strerror', None) or error}") from error
    print(f"wrote {len(written)} mission files into {folder}")


def write_results(out: Path, payload: dict[str, Any]) -> int:
    """Write the ``--json`` file (atomically); a failure is an input error that names the file."""
    try:
        write_json(out, payload)
    except OSError as error:
        raise InputError(f"--json {str(out)!r}: cannot write it ({error.strerror})") from error
    print(f"wrote {out}")
    return 0


def run_random_instance(args: argparse.Namespace) -> int:
    """``armait solve`` without ``--instances``: one random instance, every classical solver, plots and a table."""
    try:
        env = gym.make("armait/UavDataCollection-v0", n_devices=args.n_devices, n_uavs=args.n_uavs)
    except ValueError as error:
        print(f"armait solve: {error}", file=sys.stderr)
        return 2
    instance = env.unwrapped.sample_instance(args.seed)
    out = Path(args.out)
    rows = []
    for name, solver in make_solvers(args.time_limit).items():
        row, (info,) = evaluate(solver, env, [instance], name, seed=args.seed, label="solver")
        rows.append(row)
        save_route_plot(out / f"routes_{name}.png", instance, info, name)
    print(write_tables(out, rows, ROUTE_COLUMNS))
    print(f"wrote {out}/routes_*.png, {out}/energy.md, {out}/energy.csv")
    return 0


def solve_routes(args: argparse.Namespace) -> int:
    """The body of ``armait solve`` for data collection: ``--instances`` into ``--json``, or one random instance into
    ``--out``.

    :raises InputError: naming the option that is wrong, before anything is planned
    """
    if args.seeds is not None:
        raise InputError("--seeds is for --scenario mec; data-collection instances come from --instances or --seed")
    if args.instances is None:
        # The random mode runs every classical solver into --out; silently ignoring these would lose a result.
        options = (("--planners", args.planners), ("--json", args.json), ("--missions", args.missions))
        for option, value in (*options, ("--anchor-latlon", args.anchor_latlon)):
            if value is not None:
                raise InputError(f"{option} needs --instances; without it, solve plans one random instance into --out")

        for option in ("--checkpoint", "--sector-checkpoint", "--distance-bias"):
            value = getattr(args, option[2:].replace("-", "_"))
            if value is not None:  # the random mode flies the classical solvers alone
                raise InputError(
                    f"{option} {value!r} serves the learned planners; without --instances, solve runs the "
                    "classical solvers alone, so it would be ignored"
                )

        try:
            check_output_target(args.out, "--out")
        except ValueError as error:
            raise InputError(str(error)) from error
        # Bounded before anything is allocated: the solvers build dense (N + 1)^2 matrices (at 100,000 devices
        # they would need about 150 GB).
        if not 1 <= args.n_devices <= MAX_DEVICES:
            raise InputError(f"--n-devices must be in [1, {MAX_DEVICES}], got {args.n_devices}")
        if not 1 <= args.n_uavs <= MAX_UAVS:
            raise InputError(f"--n-uavs must be in [1, {MAX_UAVS}], got {args.n_uavs}")

        return run_random_instance(args)
    if args.planners is None:
        args.planners = ",".join(DEFAULT_PLANNERS)
    if args.json is None:
        raise InputError("--instances needs --json OUT.json")
    return solve_instances(args)
