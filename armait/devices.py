"""The torch device a command runs on: ``--device auto|cpu|cuda`` for ``train-planner``, ``solve``, ``run`` and
``reproduce``.

Checkpoints stay device-independent: they are written from CPU copies of the weights and read with
``map_location="cpu"``; a planner or model is moved to the device after loading.
"""

from __future__ import annotations

import argparse

#: The values of ``--device``: ``auto`` is CUDA when torch sees a CUDA device, else the CPU.
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> str:
    """The device ``name`` selects on this machine (``"cpu"`` or ``"cuda"``).

    :param name: one of :data:`DEVICES`
    :raises ValueError: for another name, or ``"cuda"`` on a machine where torch sees no CUDA device
    """
    if name not in DEVICES:
        raise ValueError(f"--device must be one of {', '.join(DEVICES)}, got {name!r}")
    import torch as th

    available = th.cuda.is_available()
    if name == "auto":
        return "cuda" if available else "cpu"
    if name == "cuda" and not available:
        build = "a CPU-only build" if th.version.cuda is None else f"built for CUDA {th.version.cuda}"
        raise ValueError(f"--device cuda: torch {th.__version__} ({build}) sees no CUDA device on this machine")
    return name


def add_device_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--device`` to a command's parser (the handler resolves it with :func:`resolve_device`).

    :param parser: the command's parser
    """
    parser.add_argument(
        "--device",
        choices=DEVICES,
        default="auto",
        help="torch device: auto (CUDA when available, the default), cpu or cuda",
    )
