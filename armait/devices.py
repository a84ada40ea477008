"""The torch device a command runs on: ``--device auto|cpu|cuda`` for ``train-planner``, ``solve``, ``run`` and
``reproduce``.

Checkpoints stay device-independent: they are written from CPU copies of the weights and read with
``map_location="cpu"``; a planner or model is moved to the device after loading.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch as th

#: The values of ``--device``: ``auto`` is CUDA when torch sees a CUDA device, else the CPU.
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> str:
    """The device ``name`` selects on this machine (``"cpu"`` or ``"cuda"``).

    :param name: one of :data:`DEVICES`
    :raises ValueError: for another name, or ``"cuda"`` on a machine where torch sees no CUDA device
    """
    if name not in DEVICES:
        raise ValueError(f"--device must be one of {', '.join(DEVICES)}, got {name!r}")
    import torch as th  # here, not above: torch takes seconds and every command's parser imports this module

    available = th.cuda.is_available()
    if name == "auto":
        return "cuda" if available else "cpu"
    if name == "cuda" and not available:
        build = "a CPU-only build" if th.version.cuda is None else f"built for CUDA {th.version.cuda}"
        raise ValueError(f"--device cuda: torch {th.__version__} ({build}) sees no CUDA device on this machine")
    return name


def torch_device(device: Any, name: str = "device") -> th.device:
    """The torch device a Python API's ``device=`` argument names, checked before anything moves there.

    torch's own errors for a bad name ("Expected one of cpu, cuda, ipu, ... device type"), a CUDA device on a
    CPU-only build (an ``AssertionError``) or a device index beyond the machine's name neither the argument nor the
    value; these do.

    :param device: ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or a ``torch.device`` of those kinds
    :param name: the argument's name in the error
    :return: the device
    :raises ValueError: naming ``name`` and the value, for another kind of value or device, or a CUDA device this
        machine lacks
    """
    import torch as th  # here, not above: torch takes seconds and every command's parser imports this module

    if isinstance(device, str) and device == "auto":
        return th.device(resolve_device("auto"))
    if isinstance(device, th.device):
        parsed = device
    elif isinstance(device, str):
        try:
            parsed = th.device(device)
        except (RuntimeError, ValueError):
            raise ValueError(f"{name} must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}") from None
    else:  # torch takes a bare integer for a CUDA index, which reads as a count or a flag
        raise ValueError(
            f"{name} must be 'auto', 'cpu', 'cuda', 'cuda:N' or a torch.device, got {device!r} "
            f"({type(device).__name__})"
        )
    if parsed.type == "cpu":
        return parsed
    if parsed.type != "cuda":
        raise ValueError(f"{name} must be a CPU or CUDA device, got {device!r} (armait runs on no {parsed.type!r})")
    if not th.cuda.is_available():
        build = "a CPU-only build" if th.version.cuda is None else f"built for CUDA {th.version.cuda}"
        raise ValueError(f"{name}={device!r}: torch {th.__version__} ({build}) sees no CUDA device on this machine")
    count = th.cuda.device_count()
    if parsed.index is not None and parsed.index >= count:
        raise ValueError(f"{name}={device!r}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return parsed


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
