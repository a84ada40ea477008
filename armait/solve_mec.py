"""``armait solve --scenario mec``: compare Case 1 planners on seeded MEC instances, one JSON row per (seed, planner).

    armait solve --scenario mec --seeds 1,2,3 --planners continuous,moves,grid-priced,greedy_move,hover \
        --json OUT.json [--n-ues 100] [--n-uavs 4] [--n-slots 60]

- ``continuous``: the shipped continuous planner (:data:`armait.checkpoints.MEC_CONTINUOUS_SHIPPED`, or
  ``--checkpoint``), the paper's heading-and-distance actions through the geofenced displacement of
  :mod:`armait_envs.mec_actions`, with its ``"priced"`` search (learned proposals priced on each coming slot,
  :mod:`armait.mec_continuous`);
- ``continuous-mean``: the same policy's mean moves alone, the search's ablation;
- ``continuous+grid``: the same search pricing ``grid-priced``'s 33 grid moves beside the policy's proposals, from the
  policy's mean moves (``"priced+grid"``);
- ``moves``: the shipped move-choice planner (:data:`armait.checkpoints.MEC_SHIPPED`);
- ``grid-priced``: the continuous planner's priced search over a fixed grid of 33 moves instead of learned
  proposals (hover and 16 headings x {d_max / 2, d_max}, in-area end points;
  :class:`armait_envs.mec_search.GridPriced`), and ``one_step_pricing``: each UAV's best-priced end point among the same
  33 (:class:`armait_envs.mec_moves.OneStepPricing`): the strongest non-learned rows, no learning and no randomness;
- ``uniform-priced``: the same search over hovering and 31 uniform random moves per UAV and slot (seeded by the
  instance's seed; :class:`armait_envs.mec_search.UniformPriced`), what the search finds with proposals that know
  nothing;
- ``greedy_move``, ``kmeans_hover``, ``hover``, ``random`` (uniform random moves): the classical baselines.

The learned planners run on ``--device`` (resolved by ``armait solve``'s handler). Instance ``s`` is
``UavMecEnv(...).sample_instance(seed=s)``. Every plan is flown and scored by the env; a row holds
``energy_j`` (episode UE energy), ``boundary_violations`` and ``solve_time_s``. With ``--missions DIR
--anchor-latlon LAT,LON`` (the area's centre on the map), each UAV's per-slot positions are also written as a timed
GeoJSON track and a waypoint file (:mod:`armait.missions`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tqdm import tqdm

from armait.checkpoint_io import checkpoint_path
from armait.checkpoints import load_mec_continuous_planner, load_mec_planner
from armait.evaluation import PathRecorder
from armait.missions import SolveMissions
from armait.outputs import check_output_target
from armait.solve import InputError, write_missions, write_results
from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import MEC_BASELINES
from armait_envs.mec_search import ABLATION_BASELINES, PRICED_BASELINES
from armait_envs.params import MAX_SLOTS, MAX_UAVS, MAX_UES

MEC_PLANNERS = (
    "continuous",
    "continuous-mean",
    "continuous+grid",
    "moves",
    "grid-priced",
    "one_step_pricing",
    "uniform-priced",
    "greedy_move",
    "kmeans_hover",
    "hover",
    "random",
)
DEFAULT_MEC_PLANNERS = ",".join(MEC_PLANNERS)
#: Seeds one command accepts (each is a full episode of every planner).
MAX_SEEDS = 1000
#: The baselines' names in :data:`armait_envs.mec_baselines.MEC_BASELINES` (or
#: :data:`armait_envs.mec_search.PRICED_BASELINES`) where the command's differ.
BASELINE_NAMES = {"random": "random_moves"}
#: The continuous planner's rows and their searches (:data:`armait.mec_continuous.SEARCHES`).
CONTINUOUS_SEARCH = {"continuous": "priced", "continuous-mean": "mean", "continuous+grid": "priced+grid"}


def parse_seeds(text: str) -> list[int]:
    """``"1,2,3"`` as a list of seeds in [0, 2^32).

    :raises InputError: naming the entry that is not such a seed
    """
    seeds = []
    for entry in (part.strip() for part in text.split(",")):
        try:
            seed = int(entry)
        except ValueError:
            raise InputError(f"--seeds must be comma-separated integers, got {entry!r} in {text!r}") from None
        if not 0 <= seed < 2**32:
            raise InputError(f"--seeds entries must be in [0, 2^32), got {seed}")
        seeds.append(seed)
    if not 1 <= len(seeds) <= MAX_SEEDS:
        raise InputError(f"--seeds must hold 1 to {MAX_SEEDS} seeds, got {len(seeds)}")
    return seeds


def env_kwargs(args: argparse.Namespace) -> dict[str, int]:
    """The MEC env's size arguments, each checked against the env's bound."""
    sizes = {"n_ues": (args.n_ues, MAX_UES), "n_uavs": (args.n_uavs, MAX_UAVS), "n_slots": (args.n_slots, MAX_SLOTS)}
    for name, (value, high) in sizes.items():
        if not 1 <= value <= high:
            raise InputError(f"--{name.replace('_', '-')} must be in [1, {high}], got {value}")
    return {name: value for name, (value, _) in sizes.items()}


def make_mec_planners(names: list[str], args: argparse.Namespace, config: dict[str, Any]) -> dict[str, Any]:
    """The named planners, each checked to serve an env of ``config`` (``UavMecEnv.config``).

    :raises InputError: naming a planner that cannot fly this env, or a checkpoint that cannot be read
    """
    planners: dict[str, Any] = {}
    for name in names:
        try:
            if name in CONTINUOUS_SEARCH:
                search = CONTINUOUS_SEARCH[name]
                planner = load_mec_continuous_planner(args.checkpoint, search, args.device)
            elif name == "moves":
                planner = load_mec_planner(device=args.device)
            else:
                planner = {**MEC_BASELINES, **PRICED_BASELINES, **ABLATION_BASELINES}[BASELINE_NAMES.get(name, name)]()
        except ValueError as error:
            raise InputError(f"--planners {name}: {error}") from error
        problems = planner.mismatches(config) if hasattr(planner, "mismatches") else []
        if problems:
            raise InputError(f"--planners {name} cannot fly this mission: {'; '.join(problems)}")
        planners[name] = planner
    return planners


#: The planners ``--checkpoint`` serves (``moves`` always flies the shipped move-choice checkpoint).
CHECKPOINT_PLANNERS = ("continuous", "continuous-mean")


def check_checkpoint_option(args: argparse.Namespace, names: list[str], out: Path) -> None:
    """Refuse a ``--checkpoint`` no named planner flies (it would be ignored), one that names no file, and a
    ``--json`` that is a shipped file or the checkpoint itself, before any planner is built.

    :param args: the command's options
    :param names: the ``--planners`` names
    :param out: the ``--json`` file
    :raises InputError: naming the option and its value
    """
    if args.checkpoint is not None:
        if not any(name in CHECKPOINT_PLANNERS for name in names):
            raise InputError(
                f"--checkpoint {args.checkpoint!r} serves the continuous planners ({', '.join(CHECKPOINT_PLANNERS)});"
                f" --planners {args.planners!r} names none, so it would be ignored"
            )
        try:
            checkpoint_path(args.checkpoint, "--checkpoint")
        except ValueError as error:
            raise InputError(str(error)) from error
    try:
        check_output_target(out, "--json", {"--checkpoint": args.checkpoint})
    except ValueError as error:
        raise InputError(str(error)) from error


def solve_mec(args: argparse.Namespace) -> int:
    """The body of ``armait solve --scenario mec``.

    :raises InputError: on a bad argument, before any planner flies
    """
    if args.sector_checkpoint is not None:
        raise InputError("--sector-checkpoint is for data collection; --scenario mec plans no sectors")
    if args.distance_bias is not None:  # the Case 1 planners have no pointer head: it would be ignored
        raise InputError(f"--distance-bias {args.distance_bias!r} is for data collection's learned planner")
    if args.instances is not None:
        raise InputError("--scenario mec draws its instances from --seeds; --instances is for data collection")
    names = [name.strip() for name in (args.planners or DEFAULT_MEC_PLANNERS).split(",") if name.strip()]
    bad = [name for name in names if name not in MEC_PLANNERS]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(f"--planners must be distinct names of {list(MEC_PLANNERS)}, got {args.planners!r}")
    if args.json is None:
        raise InputError("--scenario mec needs --json OUT.json")
    if args.seeds is None:
        raise InputError("--scenario mec needs --seeds S1,S2,... (one instance per seed)")
    seeds = parse_seeds(args.seeds)
    out = Path(args.json)
    if out.is_dir():
        raise InputError(f"--json {str(out)!r} is a folder, not a file")
    blocker = next((folder for folder in out.resolve().parents if folder.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise InputError(f"--json {str(out)!r} lies under the file {str(blocker)!r}, not a folder")
    check_checkpoint_option(args, names, out)
    kwargs = env_kwargs(args)
    env = UavMecEnv(**kwargs)
    planners = make_mec_planners(names, args, env.config)

    try:  # --missions and --anchor-latlon: checked, and the folder too, before any planner flies
        missions = SolveMissions.for_tracks(args, planners)
    except ValueError as error:
        raise InputError(str(error)) from error
    # Each UAV's positions slot by slot, for the tracks: planners fly through the wrapper, which records every step.
    flown = env if missions is None else PathRecorder(env)
    instances = {}

    rows = []
    progress = tqdm(total=len(seeds) * len(planners), desc="armait solve", unit="plan", disable=None, leave=False)
    for seed in seeds:
        instance = instances[seed] = env.sample_instance(seed=seed)
        line = []
        for name, planner in planners.items():
            info = planner.evaluate(flown, instance, seed=seed)
            if missions is not None:
                missions.plans.append((seed, name, info, flown.take(instance)))
            row = {
                "seed": seed,
                "planner": name,
                "energy_j": float(info["episode_energy_j"]),
                "boundary_violations": int(info["episode_boundary_violations"]),
                "solve_time_s": float(info["solve_time_s"]),
            }
            rows.append(row)
            line.append(
                f"{name} {row['energy_j']:,.0f} J"
                + (f" ({row['boundary_violations']} boundary violations)" if row["boundary_violations"] else "")
            )
            progress.update()
        progress.write(f"seed {seed}: " + ", ".join(line))
    progress.close()
    payload = {"scenario": "mec", **kwargs, "seeds": seeds, "planners": names, "results": rows}
    payload["checkpoints"] = {
        name: {"path": planner.metadata["checkpoint_path"], "sha256": planner.metadata["checkpoint_sha256"]}
        for name, planner in planners.items()
        if "checkpoint_sha256" in getattr(planner, "metadata", {})
    }
    status = write_results(out, payload)
    if missions is not None:
        write_missions(lambda: missions.write_tracks(env, instances, seeds), args.missions)
    return status
