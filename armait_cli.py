"""The ``armait`` command line: ``run`` (the main job), ``demo``, ``plan``, ``solve``, ``tune`` and ``enjoy``, each
from its own module."""

from __future__ import annotations

import argparse
import importlib
import sys

#: Modules that contribute subcommands through ``register(subparsers)``; heavy imports happen in the handlers.
COMMAND_MODULES = (
    "armait.run",
    "armait.solve",
    "armait.training",
    "rag.cli",
    "sb3_tgrpo.zoo.cli",
    "sb3_tgrpo.zoo.pipeline",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="armait", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
