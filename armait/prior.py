"""``armait set-prior``: give a planner checkpoint the pointer's distance prior, ``u - alpha log d``.

    armait set-prior runs/dc50-l6/planner.pt --distance-bias 1 --out runs/dc50-l6/planner-prior.pt

The prior (:class:`armait_policies.heads.PointerHead`) has no weights, so the copy holds the same tensors and plans
with ``exp(u) d^-alpha`` from then on. ``benchmarks/distance_prior.py`` measures alpha on validation instances. The
copy records the alpha in its ``policy_kwargs`` and its metadata (``distance_bias``, and ``distance_bias_of``: the
source file's name); it is written atomically, so a failed call leaves ``--out`` as it was. The shipped
checkpoints (``armait/checkpoints``) are read SHA-256 checked and never written: replacing one means copying the new
file there and updating ``SHA256SUMS`` (docs/pretrained.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from armait.checkpoint_io import is_shipped, read_checkpoint, write_checkpoint
from armait.outputs import check_output_target
from armait.planner import LearnedPlanner, check_distance_bias


def set_distance_bias(source: str | Path, alpha: float, out: str | Path) -> Path:
    """Write a copy of a Case 2 planner checkpoint whose pointer head has the distance prior ``alpha``.

    :param source: the checkpoint to copy
    :param alpha: the prior's exponent, a finite number >= 0 (0 removes it; :func:`armait.planner.check_distance_bias`)
    :param out: the ``.pt`` file to write: never ``source`` itself (the copy without the prior would be lost), a
        shipped file or a file in an installed package
    :return: ``out``
    :raises ValueError: naming the argument, when alpha is not a number in [0,
        :data:`armait.planner.MAX_DISTANCE_BIAS`], the source is not a planner checkpoint or fails its SHA-256 check,
        or ``out`` is a folder, ``source`` or in the shipped checkpoint folder
    """
    alpha = check_distance_bias(alpha)
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"out {str(out)!r} is a folder, not a .pt file")
    if is_shipped(out):  # its SHA256SUMS would no longer match, and every later read would refuse it
        raise ValueError(f"out {str(out)!r} is in the shipped checkpoint folder, which only the package writes")
    check_output_target(out, "out", {"checkpoint": source})
    payload = read_checkpoint(source)
    policy_kwargs = {**payload["policy_kwargs"], "distance_bias": alpha}
    metadata = {
        **payload["metadata"],
        "policy_kwargs": policy_kwargs,
        "distance_bias": alpha,
        "distance_bias_of": Path(source).name,
    }
    try:
        planner = LearnedPlanner.from_payload(
            {**payload, "policy_kwargs": policy_kwargs, "metadata": metadata}, source=str(source)
        )
    except ValueError as error:  # a Case 1 checkpoint has no pointer head
        raise ValueError(f"{str(source)!r} is not a Case 2 planner checkpoint with a pointer head: {error}") from error
    return write_checkpoint(out, planner.policy, payload["env_kwargs"], metadata)


def run(args: argparse.Namespace) -> int:
    """Handler of ``armait set-prior``."""
    try:
        path = set_distance_bias(args.checkpoint, args.distance_bias, args.out)
    except ValueError as error:
        print(f"armait set-prior: error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {path} (distance_bias {args.distance_bias:g})")
    return 0


def register(subparsers: Any) -> None:
    """Add ``armait set-prior``."""
    parser = subparsers.add_parser("set-prior", help="give a planner checkpoint the pointer's distance prior")
    parser.add_argument("checkpoint", help="the planner checkpoint (.pt) to copy")
    parser.add_argument("--distance-bias", type=float, required=True, help="alpha of u - alpha log d (>= 0)")
    parser.add_argument(
        "--out", required=True, help="the .pt file to write (never the checkpoint itself or a file of the package)"
    )
    parser.set_defaults(handler=run)
