"""``armait reproduce <name>``: the paper's experiments, one resumable command each (see docs/paper_results.md).

- ``table5``: Table V, the Case 2 encoders GNN, GPN, ATOM and MAIT trained by T-GRPO on equal budgets, with PyVRP,
  sweep and greedy as anchors (:mod:`armait.experiments.routing`);
- ``storage``: the storage-capacity figure over the paper's 340-512 MB and a range where storage binds;
- ``table3``: Table III, A2C, DDPG, SAC, PPO and T-GRPO on Case 1 (UAV-MEC) with the same MAIT features extractor,
  and the convergence figure (:mod:`armait.experiments.control`);
- ``table2``: Table II, T-GRPO on Case 1 with the Transformer, Linformer, Performer, MAIT-1 and MAIT-2 encoders;
- ``highway``: ``highway-fast-v0``, T-GRPO + MAIT against PPO + MLP and PPO + MAIT.

Each takes ``--smoke`` (every unit and code path on tiny sizes, <= 2 minutes on a 2-core CPU: a check of the engine
and the resumption, whose numbers mean nothing), ``--quick`` (<= 10 minutes), the default budget (<= 3 hours) or
``--paper-scale`` (the paper's scale; its estimated time is printed first), ``--seeds``, ``--out`` (default
``results``), ``--workers`` (units run at once; 2 for highway, whose default budget takes over 3 hours one unit at a
time, and 1 for the others), ``--engine fork|ray`` and ``--ray-address`` (where the units run:
:mod:`armait.experiments.engines`, docs/cluster.md), ``--device`` (the training units' torch device) and
``--dry-run`` (list the units and the estimated time). One command writes an ``--out`` folder at a time: a second
is refused, naming the first one's pid, or waits for it with ``--wait-lock`` (:mod:`armait.locks`). Results:
``<out>/<name>.{json,md,png}`` for the default budget, ``<out>/<name>-<mode>.*`` for the others (``smoke``,
``quick``, ``paper``); the units of work under ``<out>/units/`` (one small JSON file each, and a Case 2 training
unit's final weights beside it), training runs under ``<out>/runs/``.
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys

from armait.bounds import MAX_REPRODUCE_SEEDS, check_workers
from armait.devices import add_device_argument, resolve_device
from armait.experiments.engines import ENGINES, import_ray, probe_ray_address, ray_address
from armait.experiments.framework import Experiment, reproduce
from armait.locks import add_wait_argument, folder_lock
from armait.outputs import check_output_folder


def experiments() -> dict[str, Experiment]:
    """Every experiment by name."""
    # here, not above: the experiments load torch, SB3 and highway-env, and armait --help imports this module
    from armait.experiments.control import HIGHWAY, TABLE2, TABLE3
    from armait.experiments.routing import STORAGE, TABLE5

    return {experiment.name: experiment for experiment in (TABLE5, STORAGE, TABLE3, TABLE2, HIGHWAY)}


#: The experiment names, for argparse (kept in step with :func:`experiments` by tests/test_experiments.py).
NAMES = ("table5", "storage", "table3", "table2", "highway")


#: The flag of each budget but the default.
BUDGET_FLAGS = {"smoke": "--smoke", "quick": "--quick", "paper": "--paper-scale"}


def mode_of(args: argparse.Namespace) -> str:
    """The budget the flags select.

    :param args: the parsed arguments
    :raises ValueError: when two budget flags are given
    """
    given = [mode for mode, flag in BUDGET_FLAGS.items() if getattr(args, flag[2:].replace("-", "_"))]
    if len(given) > 1:
        raise ValueError(f"{' and '.join(BUDGET_FLAGS[mode] for mode in given)} exclude each other")
    return given[0] if given else "default"


def command_arguments(args: argparse.Namespace) -> list[str]:
    """The arguments that make these results again (recorded in them).

    :param args: the parsed arguments
    """
    mode = mode_of(args)
    flags = [BUDGET_FLAGS[mode]] if mode in BUDGET_FLAGS else []
    seeds = ["--seeds", *map(str, args.seeds)]
    workers = [] if args.workers is None else ["--workers", str(args.workers)]
    engine = [] if args.engine == "fork" else ["--engine", args.engine]
    if args.ray_address is not None:
        engine += ["--ray-address", args.ray_address]
    device = [] if args.device == "auto" else ["--device", args.device]
    return [args.name, *flags, *seeds, *workers, *engine, *device, "--out", str(args.out)]


def run(args: argparse.Namespace) -> int:
    """Handler of ``armait reproduce``.

    :param args: the parsed arguments
    :return: the exit status (2 for a bad argument)
    """
    import torch as th  # here, not above: torch takes seconds, and armait --help imports this module

    try:
        mode = mode_of(args)
        device = resolve_device(args.device)
        if args.engine == "ray":
            import_ray()
            address, source = ray_address(args.ray_address)
            if address is not None:  # before anything is made: Ray itself retries a dead address for ever
                probe_ray_address(address, source)
        elif args.ray_address is not None:
            raise ValueError(f"--ray-address {args.ray_address!r} needs --engine ray")
        # bounded before the units are listed: 100,000 seeds took 2.1 GB for a dry run
        if len(args.seeds) > MAX_REPRODUCE_SEEDS:
            raise ValueError(f"--seeds holds {len(args.seeds):,} seeds, above its upper bound {MAX_REPRODUCE_SEEDS:,}")
        # numpy's and torch's generators take a seed below 2^32: a larger one fails only once the run starts
        if (
            not args.seeds
            or len(set(args.seeds)) != len(args.seeds)
            or not 0 <= min(args.seeds) <= max(args.seeds) < 2**32
        ):
            raise ValueError(f"--seeds must be distinct integers in [0, 2^32 - 1], got {args.seeds}")
        if args.workers is not None:  # a cluster's workers are not this machine's cores
            joins = args.engine == "ray" and ray_address(args.ray_address)[0] is not None
            check_workers(args.workers, "--workers", local=not joins)
        # an empty --out would mean the current folder
        args.out = check_output_folder(args.out, "--out")
    except ValueError as error:
        print(f"armait reproduce: error: {error}", file=sys.stderr)
        return 2
    # One thread: the 2-core machine is shared, and torch's pool slows down by orders of magnitude when oversubscribed.
    th.set_num_threads(1)
    command = shlex.join(["armait", "reproduce", *command_arguments(args)])
    experiment = experiments()[args.name]
    with contextlib.ExitStack() as held:
        if not args.dry_run:  # one writer per results folder (a dry run writes nothing, so it takes no lock)
            held.enter_context(folder_lock(args.out, "--out", wait=args.wait_lock))
        reproduce(
            experiment,
            mode,
            list(args.seeds),
            args.out,
            command,
            dry_run=args.dry_run,
            workers=args.workers,
            engine=args.engine,
            ray_address=args.ray_address,
            device=device,
        )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait reproduce``.

    :param subparsers: the ``armait`` command parsers
    """
    parser = subparsers.add_parser("reproduce", help="reproduce one of the paper's experiments (resumable)")
    parser.add_argument("name", choices=NAMES, help="the experiment")
    parser.add_argument(
        "--smoke", action="store_true", help="every unit on tiny sizes (<= 2 min): checks the engine, not results"
    )
    parser.add_argument("--quick", action="store_true", help="the <= 10 min budget")
    parser.add_argument("--paper-scale", action="store_true", help="the paper's scale (its time estimate first)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default: 0 1 2)")
    parser.add_argument("--out", default="results", help="results folder (default: results)")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="units run at once (default: 2 for highway, 1 for the others)",
    )
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="fork",
        help="where the units run: fork (processes of this machine, the default) or ray (Ray tasks; armait[cluster])",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        help="with --engine ray, the cluster to join (ray start --head prints it); default: $RAY_ADDRESS when set "
        "(said on stderr), else a local Ray of --workers CPUs",
    )
    add_device_argument(parser)
    add_wait_argument(parser)
    parser.add_argument("--dry-run", action="store_true", help="list the units and the estimated time, run nothing")
    parser.set_defaults(handler=run)
