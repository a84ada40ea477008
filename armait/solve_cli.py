"""``armait solve``: plan missions of a scenario with its learned and classical planners, and compare them.

The options shared by every scenario (``--device``, ``--search``, ``--time-limit``, ``--seed``, ``--distance-bias``)
are checked here; the scenario's own ``solve`` (:meth:`armait.scenarios.Scenario.solve`) does the rest:
:func:`armait.solve.solve_routes` for data collection, :func:`armait.solve_mec.solve_mec` for MEC.
"""

from __future__ import annotations

import argparse
import sys

from armait.bounds import check_seconds, check_seed
from armait.devices import add_device_argument, resolve_device
from armait.planner import SEARCHES, check_distance_bias
from armait.scenarios import get_scenario, scenario_names
from armait.solve import PLANNERS, POLISH_SUFFIX, InputError
from armait.solve_mec import DEFAULT_MEC_PLANNERS


def run_solve(args: argparse.Namespace) -> int:
    """Handler of ``armait solve``."""
    try:
        try:  # first: a device this machine lacks fails before anything is read or written
            args.device = resolve_device(args.device)
        except ValueError as error:
            raise InputError(str(error)) from error
        if args.search not in SEARCHES:
            raise InputError(f"--search must be one of {list(SEARCHES)}, got {args.search!r}")
        try:  # inf or 1e308 let PyVRP search for ever; a negative seed failed deep in numpy
            check_seconds(args.time_limit, "--time-limit")
            check_seed(args.seed, "--seed")
        except ValueError as error:
            raise InputError(str(error)) from error
        if args.distance_bias is not None:
            try:
                check_distance_bias(args.distance_bias, "--distance-bias")
            except ValueError as error:
                raise InputError(str(error)) from error
        return get_scenario(args.scenario).solve(args)
    except InputError as error:
        print(f"armait solve: error: {error}", file=sys.stderr)
        return 2


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait solve``."""
    solve = subparsers.add_parser("solve", help="plan missions with the learned and classical planners")
    solve.add_argument(
        "--scenario",
        choices=scenario_names(),
        default="data_collection",
        help="a registered scenario: data_collection (Case 2, routes; the default), mec (Case 1, trajectories; see "
        "armait.solve_mec), ...",
    )
    solve.add_argument("--instances", default=None, help="JSON list of instances (see armait.solve)")
    solve.add_argument(
        "--planners",
        default=None,
        help=f"comma-separated subset of {','.join(PLANNERS)} (a {POLISH_SUFFIX} suffix adds local-search "
        f"polishing); with --scenario mec, of {DEFAULT_MEC_PLANNERS} (the default lists)",
    )
    solve.add_argument("--seeds", default=None, help="--scenario mec: comma-separated instance seeds")
    solve.add_argument("--n-ues", type=int, default=100, help="--scenario mec: UEs N")
    solve.add_argument("--n-slots", type=int, default=60, help="--scenario mec: slots T")
    solve.add_argument("--search", default="augment", help="learned planner's search: greedy, sample, augment, ...")
    solve.add_argument(
        "--checkpoint",
        default=None,
        help="learned (or, with --scenario mec, continuous) planner checkpoint (.pt); default: the shipped one",
    )
    solve.add_argument(
        "--sector-checkpoint",
        default=None,
        help="a checkpoint trained on sweep sectors (recipe dcsec-l6) whose policy builds the sectors' tours of "
        "instances above the learned planner's trained N, or 'own' for the learned planner's own policy; default: the "
        "shipped dcsec.pt with a shipped checkpoint, the checkpoint's own policy with another",
    )
    solve.add_argument(
        "--distance-bias",
        type=float,
        default=None,
        help="alpha of the learned planner's distance prior (logits - alpha log d); default: the checkpoint's own",
    )
    solve.add_argument("--json", default=None, help="output JSON file (with --instances or --scenario mec)")
    solve.add_argument(
        "--missions",
        default=None,
        metavar="DIR",
        help="also write each plan as mission files (QGroundControl .plan, QGC WPL 110 .waypoints, GeoJSON) into "
        "DIR/<planner>/ (docs/usage.md, 'From a map to a flight'); the instances must lie on the map",
    )
    solve.add_argument(
        "--anchor-latlon",
        default=None,
        metavar="LAT,LON",
        help="with --missions: where metric instances lie, their depot's latitude and longitude (with --scenario "
        "mec, the area's centre)",
    )
    solve.add_argument("--n-devices", type=int, default=500, help="random instance size (without --instances)")
    solve.add_argument("--n-uavs", type=int, default=4)
    solve.add_argument("--seed", type=int, default=0)
    solve.add_argument(
        "--time-limit",
        type=float,
        default=10.0,
        help="PyVRP search time in seconds; the whole wall time of pyvrp-warm and learned+pyvrp",
    )
    solve.add_argument("--out", default="solve_out", help="folder for routes_*.png, energy.md and energy.csv")
    add_device_argument(solve)
    solve.set_defaults(handler=run_solve)
