"""``armait train``, ``armait tune`` and ``armait enjoy``: the rl-zoo layer's commands of the ``armait`` command line.

:mod:`armait.cli` calls :func:`register` with its subparsers; each subcommand sets ``handler(args) -> int``, and
a ``ValueError`` it raises becomes ``armait <command>: error: ...`` with exit status 2 there.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from armait.devices import add_device_argument
from armait.locks import add_wait_argument
from armait.zoo.registry import DEFAULT_ALGO, DEFAULT_ENV

#: the environment variable of the study storage (as in :mod:`armait.zoo.tune`, which is heavy to import here)
STORAGE_ENV = "ARMAIT_STORAGE"


def _add_tune_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True, help="env id with a section in the config (e.g. armait/UavMec-v0)")
    parser.add_argument("--algo", default=DEFAULT_ALGO, help="algorithm key (default: tgrpo)")
    parser.add_argument("--n-trials", type=int, default=20, help="trials for this worker")
    parser.add_argument("--max-total-trials", type=int, default=None, help="trial budget of the whole study")
    parser.add_argument("-n", "--n-timesteps", type=int, default=-1, help="training steps per trial (default: YAML)")
    parser.add_argument("--n-evaluations", type=int, default=None, help="evaluations per trial (pruning points)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    parser.add_argument(
        "--storage",
        default=None,
        help="journal file ending in .log (default: <log-folder>/optuna/<study>.log) or an RDB URL "
        "(postgresql://user:password@host/db) for workers on several machines; without this flag the "
        f"{STORAGE_ENV} environment variable gives it (the flag wins), which keeps a password off the command line. "
        "Use an RDB storage for studies shared by workers that may die: its heartbeats fail and retry a dead "
        "worker's trial. Passwords are redacted from everything tune writes or prints",
    )
    parser.add_argument(
        "--study-name",
        default=None,
        help="study name (default: <algo>-<env>); workers share it. A name, not a path: letters, digits, '.', '_', "
        "'-'. The study records its env id, env kwargs and budget (-n, --n-evaluations, --eval-episodes); a worker "
        "with others is refused",
    )
    parser.add_argument("--sampler", default="tpe", choices=["random", "tpe"])
    parser.add_argument("--pruner", default="median", choices=["halving", "median", "none"])
    parser.add_argument("--n-startup-trials", type=int, default=10, help="random trials before TPE takes over")
    parser.add_argument("--n-jobs", type=int, default=1, help="threads in this worker")
    parser.add_argument("--seed", type=int, default=-1, help="sampler seed; give each worker its own (-1: random)")
    parser.add_argument("--heartbeat-interval", type=int, default=60, help="RDB storages: seconds between heartbeats")
    parser.add_argument("--grace-period", type=int, default=None, help="RDB: seconds until a silent trial fails")
    parser.add_argument("--max-retry", type=int, default=3, help="RDB: re-runs of a stale trial's parameters")
    parser.add_argument(
        "--fail-stale",
        action="store_true",
        help="mark the study's RUNNING trials FAIL before this worker starts, printing how many: the trials of "
        "killed workers, which a journal storage (no heartbeat) keeps RUNNING forever and a --max-total-trials "
        "budget keeps counting. Only safe when no other worker of the study is alive: it fails their trials too",
    )
    parser.add_argument("-f", "--log-folder", default="logs", help="log folder")
    parser.add_argument("-conf", "--conf-file", default=None, help="hyperparameter file (default: zoo_configs)")
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", default=None, help="overrides, e.g. n_envs:8 (values: Python literals)"
    )
    parser.add_argument(
        "--env-kwargs", nargs="+", default=None, help="env constructor overrides, e.g. n_ues:50 (Python literals)"
    )
    add_device_argument(parser)
    parser.add_argument("--num-threads", type=int, default=-1, help="torch threads (1 is fastest on busy CPUs)")
    parser.add_argument("--verbose", type=int, default=1)
    add_wait_argument(parser)


def tune_argv(args: argparse.Namespace) -> list[str]:
    """The ``train.py`` command line that runs the study ``args`` describes."""
    argv = ["--algo", args.algo, "--env", args.env, "-optimize", "--no-optim-plots"]
    argv += ["--n-trials", str(args.n_trials), "-n", str(args.n_timesteps), "--eval-episodes", str(args.eval_episodes)]
    argv += ["--sampler", args.sampler, "--pruner", args.pruner, "--n-startup-trials", str(args.n_startup_trials)]
    argv += ["--n-jobs", str(args.n_jobs), "--seed", str(args.seed), "-f", args.log_folder, "--device", args.device]
    argv += ["--verbose", str(args.verbose), "--num-threads", str(args.num_threads)]
    optional = {
        "--max-total-trials": args.max_total_trials,
        "--n-evaluations": args.n_evaluations,
        "--storage": args.storage,
        "--study-name": args.study_name,
        "--conf-file": args.conf_file,
    }
    for flag, value in optional.items():
        if value is not None:
            argv += [flag, str(value)]
    for flag, values in {"--hyperparams": args.hyperparams, "--env-kwargs": args.env_kwargs}.items():
        if values:
            argv += [flag, *values]
    return argv


def tune_handler(args: argparse.Namespace) -> int:
    """Run (or join) an Optuna study over the layer ratio and write its report; 2 on a bad storage or option."""
    import sys

    from armait.devices import resolve_device
    from armait.zoo.experiment import parse_store_dict, run_train
    from armait.zoo.tune import StudyOptions, check_storage, check_study_arguments, check_study_name, resolve_storage

    storage = resolve_storage(args.storage)
    try:
        check_study_arguments(args.n_trials, args.max_total_trials, args.n_jobs, args.eval_episodes, args.n_evaluations)
        if args.study_name is not None:
            check_study_name(args.study_name)
        for flag, values in (("-params", args.hyperparams), ("--env-kwargs", args.env_kwargs)):
            parse_store_dict(values or [], flag)
        resolve_device(args.device)
        if storage is not None:
            try:
                check_storage(storage)
            except ValueError as error:
                source = "--storage" if args.storage is not None else STORAGE_ENV
                raise ValueError(f"{source}: {error}") from None
        options = StudyOptions(
            args.heartbeat_interval,
            args.grace_period,
            None if args.max_retry < 0 else args.max_retry,
            fail_stale=args.fail_stale,
        )
    except ValueError as error:
        print(f"armait tune: error: {error}", file=sys.stderr)
        return 2
    from armait.locks import folder_lock
    from armait.outputs import check_output_folder

    # one writer per log folder: two studies writing one folder race for rl-zoo's run numbers and the report
    log_folder = check_output_folder(args.log_folder, "-f/--log-folder")
    with folder_lock(log_folder, "-f/--log-folder", wait=getattr(args, "wait_lock", False)):
        return run_train(tune_argv(args), study_options=options)


def _add_enjoy_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default=DEFAULT_ENV, help="env id of the run")
    parser.add_argument("--algo", default=DEFAULT_ALGO, help="algorithm key of the run")
    parser.add_argument("-f", "--log-folder", default="logs", help="train.py's log folder")
    parser.add_argument("--exp-id", type=int, default=0, help="run number (0: the latest)")
    parser.add_argument("--load-best", action="store_true", help="load best_model.zip instead of the final model")
    parser.add_argument("--seed", type=int, default=0, help="reset seed: it fixes the instance")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the mode")
    parser.add_argument("--out", default=None, help="PNG path (default: <run>/trajectory_seed<seed>.png)")


def enjoy_handler(args: argparse.Namespace) -> int:
    """Replay one episode of a trained agent and save the trajectory plot.

    :param args: the parsed ``armait enjoy`` arguments.
    :return: 0.
    :raises ValueError: naming the run, model or algorithm that is missing.
    """
    from armait.zoo.enjoy import enjoy

    enjoy(
        args.algo,
        args.env,
        log_folder=args.log_folder,
        exp_id=args.exp_id,
        load_best=args.load_best,
        seed=args.seed,
        deterministic=not args.stochastic,
        out=args.out,
    )
    return 0


def train_handler(args: argparse.Namespace) -> int:
    """Run rl-zoo's trainer (``train.py``) on the arguments after ``armait train``.

    :param args: the parsed arguments; ``args.extra_args`` holds rl-zoo's options, which rl-zoo parses itself.
    :return: 0.
    :raises ValueError: naming the config or option that is wrong.
    """
    from armait.zoo.experiment import run_train

    return run_train(list(args.extra_args), prog="armait train")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train``, ``tune`` and ``enjoy`` to the ``armait`` command line.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned.
    """
    train = subparsers.add_parser(
        "train",
        help="train with rl-zoo (train.py's options; armait train --help lists them)",
        description="rl-baselines3-zoo's trainer with T-GRPO and the armait envs registered; every option of "
        "rl-zoo's train.py works. Defaults: --algo tgrpo, --env armait/UavDataCollection-v0, --conf-file "
        "<zoo_configs>/<algo>.yml.",
        # rl-zoo parses the options itself, --help included
        add_help=False,
    )
    train.set_defaults(handler=train_handler, pass_through=True)
    tune = subparsers.add_parser(
        "tune",
        help="Optuna study over MAIT's attention:Mamba layer ratio (rl-zoo -optimize)",
        description="Run or join an Optuna study (T-GRPO sampler: attention_ratio, n_layers, d_model, learning rate, "
        "group_size, clip range, KL coefficient) and write a report with the best trial and a PNG of the "
        "objective against attention_ratio.",
    )
    _add_tune_arguments(tune)
    tune.set_defaults(handler=tune_handler)
    enjoy = subparsers.add_parser("enjoy", help="replay a trained agent and save a trajectory plot (PNG)")
    _add_enjoy_arguments(enjoy)
    enjoy.set_defaults(handler=enjoy_handler)


def enjoy_main(argv: Sequence[str] | None = None) -> int:
    """``enjoy.py``'s entry point: the ``armait enjoy`` arguments, without the subcommand.

    :param argv: the arguments (default: ``sys.argv[1:]``).
    :return: the exit status: 0, or 2 with ``enjoy.py: error: ...`` on stderr.
    """
    import sys

    parser = argparse.ArgumentParser(prog="enjoy.py", description=enjoy_handler.__doc__)
    _add_enjoy_arguments(parser)
    try:
        return enjoy_handler(parser.parse_args(argv))
    except (ValueError, OSError) as error:
        print(f"enjoy.py: error: {error}", file=sys.stderr)
        return 2
