"""The ``armait`` command line, one program for the whole toolkit.

- ``run``: the main job (plan, learned planner, comparison, report); ``demo``: ``run`` on the default mission;
- ``plan``: the agentic planner's spec and rl-zoo YAML; ``ingest``: (re)build its knowledge base;
- ``train``, ``tune``, ``enjoy``: rl-zoo training (``train.py``'s options), Optuna studies, replay plots;
- ``solve``: plan data-collection missions; ``train-planner``: train a learned planner from a recipe;
  ``set-prior``: give a planner checkpoint the pointer's distance prior;
- ``reproduce``: the paper's experiments, one resumable command each.

Every command reports a bad argument or a bad input as ``armait <command>: error: ...`` on stderr with exit
status 2, never a traceback (``ARMAIT_DEBUG=1`` shows the traceback of an unexpected error).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any, NoReturn

import yaml

from armait.resumable import stop_signals, stop_status
from armait_rag.redact import redact_text

#: Modules that contribute subcommands through ``register(subparsers)``; heavy imports happen in the handlers.
COMMAND_MODULES = (
    "armait.run",
    "armait.plan_cli",
    "armait.zoo.cli",
    "armait.solve_cli",
    "armait.prior",
    "armait.training",
    "armait.experiments",
)

DESCRIPTION = (
    "armait: plan a multi-UAV mission in plain language, train and compare trajectory planners. Errors read "
    "'armait <command>: error: ...' (exit status 2 for a bad argument or input)."
)

#: Exit status of a bad argument or input (argparse's).
USAGE_ERROR = 2
#: Exit status of an error nobody anticipated, which is a bug rather than bad input.
INTERNAL_ERROR = 1


class ArmaitArgumentParser(argparse.ArgumentParser):
    """An argument parser whose errors lead with ``<prog>: error:``, as the commands' own errors do.

    argparse prints the usage first; the error first makes every failure of every command read the same way.
    Subparsers inherit the class (``add_subparsers`` uses the parent's class), so ``prog`` is ``armait <command>``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: the command parsers by name (filled by :func:`build_parser`)
        self.commands: dict[str, argparse.ArgumentParser] = {}

    def error(self, message: str) -> NoReturn:
        """Print ``<prog>: error: <message>`` and the usage to stderr, then exit 2.

        :param message: argparse's description of the problem.
        """
        self.exit(USAGE_ERROR, f"{self.prog}: error: {message}\n{self.format_usage()}")


def build_parser() -> ArmaitArgumentParser:
    """The ``armait`` parser with every command registered.

    :return: the parser.
    """
    parser = ArmaitArgumentParser(prog="armait", description=DESCRIPTION)
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(subparsers)
    parser.commands = dict(subparsers.choices)
    return parser


def _fail(command: str, message: str, status: int) -> int:
    # an error of a storage or LLM client may quote its URL, password included
    print(f"armait {command}: error: {redact_text(message)}", file=sys.stderr)
    return status


def _interrupted(prog: str, stop: BaseException | None = None) -> int:
    """Say ``<prog>: interrupted`` (Ctrl-C) or ``<prog>: terminated`` (SIGTERM), no traceback, and return the shell's
    status of that signal's death: 130 or 143."""
    status = 130 if stop is None else stop_status(stop)
    print(f"{prog}: {'terminated (SIGTERM)' if status == 143 else 'interrupted'}", file=sys.stderr)
    return status


def armait_warnings(command: str, shown: Any) -> Any:
    """A ``warnings.showwarning`` that prints a warning of a class armait defines as one ``armait <command>: warning:
    ...`` line, like its errors (Python's format adds a file, a line number and a source line).

    :param command: the running command.
    :param shown: the ``showwarning`` that shows every other warning.
    :return: the function.
    """

    def show(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        if category.__module__.split(".")[0] == "armait":
            print(f"armait {command}: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, *args, **kwargs)

    return show


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command. SIGTERM stops it as Ctrl-C does (:func:`armait.resumable.stop_signals`):
    the same cleanups run, one line is printed, and the status is 143 (130 for Ctrl-C).

    :param argv: the arguments without the program name (default: ``sys.argv[1:]``).
    :return: the exit status: 0, 2 for a bad argument or input, 1 for an unexpected error, 130 / 143 when stopped.
    """
    with stop_signals():
        return run_command(argv)


def run_command(argv: Sequence[str] | None = None) -> int:
    """:func:`main` without the SIGTERM handler."""
    try:  # registering the commands imports their modules, which takes seconds: Ctrl-C there is no error either
        parser = build_parser()
        args, extra = parser.parse_known_args(sys.argv[1:] if argv is None else list(argv))
    except KeyboardInterrupt as stop:
        return _interrupted("armait", stop)
    command = str(args.command)
    if extra:
        if not getattr(args, "pass_through", False):
            parser.commands[command].error(f"unrecognized arguments: {' '.join(extra)}")
        args.extra_args = extra
    elif getattr(args, "pass_through", False):
        args.extra_args = []
    shown = warnings.showwarning
    warnings.showwarning = armait_warnings(command, shown)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM (armait.resumable.Terminated)
        return _interrupted(f"armait {command}", stop)
    except (ValueError, OSError) as error:  # bad input: a value, a missing or unreadable file
        return _fail(command, str(error) or type(error).__name__, USAGE_ERROR)
    except Exception as error:
        if isinstance(error, yaml.YAMLError):  # a file that is not YAML is bad input too
            return _fail(command, f"not valid YAML: {error}", USAGE_ERROR)
        if os.environ.get("ARMAIT_DEBUG"):
            raise
        return _fail(
            command,
            f"unexpected {type(error).__name__}: {error} (ARMAIT_DEBUG=1 shows the traceback)",
            INTERNAL_ERROR,
        )
    finally:  # main may run again in the same process (the tests do)
        warnings.showwarning = shown


if __name__ == "__main__":
    sys.exit(main())
