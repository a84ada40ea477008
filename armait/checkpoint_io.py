"""Planner checkpoint files: the weights-only format every learned planner writes and reads, and the integrity checks.

A checkpoint is one ``.pt`` file of tensors and plain values, loaded with ``torch.load(weights_only=True)``, so a
checkpoint cannot run code (SB3's ``.zip`` models unpickle Python objects: load only trusted ones). Each records the
SHA-256 of its weights (:func:`weights_sha256`), checked on every read; a file of the shipped folder
(:data:`SHIPPED_FOLDER`, the ``armait.checkpoints`` package) is checked against its ``SHA256SUMS`` first
(:func:`verify_shipped`).

The planners (:mod:`armait.planner`, :mod:`armait.mec_planner`, :mod:`armait.mec_continuous`) and the shipped
folder's loaders (:mod:`armait.checkpoints`) sit on top of this module, which imports none of them.
"""

from __future__ import annotations

import hashlib
import io
import os
import warnings
from pathlib import Path
from typing import Any

import torch as th

from armait.outputs import atomic_write_bytes

CHECKPOINT_FORMAT = "armait-planner-1"
#: The mappings every checkpoint holds (a kind of planner may add its own fields).
CHECKPOINT_FIELDS = ("env_kwargs", "policy_kwargs", "metadata", "state_dict")
#: The shipped checkpoints' folder (the ``armait.checkpoints`` package), whose files are listed in ``SHA256SUMS``.
SHIPPED_FOLDER = Path(__file__).resolve().parent / "checkpoints"


class UncheckedCheckpointWarning(UserWarning):
    """A checkpoint written before checkpoints recorded the SHA-256 of their weights, which is not a shipped file or
    an exact copy of one: an alteration of its weights cannot be detected."""


def shipped_digests() -> dict[str, str]:
    """File name -> SHA-256 (hex) of every shipped checkpoint, from ``SHA256SUMS``."""
    digests = {}
    for line in (SHIPPED_FOLDER / "SHA256SUMS").read_text().splitlines():
        if line.strip():
            digest, name = line.split(maxsplit=1)
            digests[name.lstrip("*")] = digest
    return digests


def verify_shipped(path: Path, digest: str) -> bool:
    """Check a checkpoint file against ``SHA256SUMS`` (every read does: :func:`read_checkpoint`).

    :param path: the file (a link is followed: a link to a shipped file is checked as that file)
    :param digest: the SHA-256 (hex) of its content
    :return: whether it is a shipped file or an exact copy of one
    :raises ValueError: naming the file when it lies in the shipped folder and is not listed or its content differs
        from the recorded digest
    """
    digests = shipped_digests()
    resolved = Path(path).resolve()
    if resolved.parent != SHIPPED_FOLDER:
        return digest in digests.values()
    expected = digests.get(resolved.name)
    if expected is None:
        raise ValueError(f"{str(path)!r} is in the shipped checkpoint folder but not listed in its SHA256SUMS")
    if digest != expected:
        raise ValueError(f"shipped checkpoint {str(path)!r} is altered: SHA-256 {digest}, expected {expected}")
    return True


def is_shipped(path: str | Path) -> bool:
    """Whether ``path`` (links followed) lies in the shipped checkpoint folder, where only the package writes."""
    return Path(path).resolve().parent == SHIPPED_FOLDER


def write_checkpoint(
    path: str | Path, policy: Any, env_kwargs: dict[str, Any], metadata: dict[str, Any], **fields: Any
) -> Path:
    """Write a policy's weights and plain values as a checkpoint (atomically: a temporary file renamed into place).

    :param path: the ``.pt`` file
    :param policy: the policy whose ``state_dict`` is saved
    :param env_kwargs: the training env's arguments
    :param metadata: what the checkpoint records about its training (``policy_kwargs`` rebuilds the policy)
    :param fields: further plain values of the payload (a kind of planner's own settings)
    """
    path = Path(path)
    state_dict = {key: value.detach().cpu() for key, value in policy.state_dict().items()}
    payload = {
        "format": CHECKPOINT_FORMAT,
        "env_kwargs": env_kwargs,
        "policy_kwargs": metadata.get("policy_kwargs", {}),
        "metadata": metadata,
        "state_dict": state_dict,
        "weights_sha256": weights_sha256(state_dict),
        **fields,
    }
    buffer = io.BytesIO()
    th.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def weights_sha256(state_dict: dict[str, th.Tensor]) -> str:
    """SHA-256 (hex) of a state dict: every tensor's name, dtype, shape and bytes, in name order.

    :param state_dict: the weights
    """
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        tensor = state_dict[key].detach().cpu().contiguous()
        digest.update(f"{key}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(th.uint8).numpy().tobytes())
    return digest.hexdigest()


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The contents of a planner checkpoint, read weights only (no code runs), with its weights checked.

    A file of the shipped folder must match the package's ``SHA256SUMS``; a checkpoint that records the SHA-256 of
    its weights must match it. One that records none (written before checkpoints did) and is no exact copy of a
    shipped file loads with an :class:`UncheckedCheckpointWarning`.

    :raises ValueError: when the file is missing, altered, or not a complete armait planner checkpoint
    """
    return read_checkpoint_file(path)[0]


def read_checkpoint_file(path: str | Path) -> tuple[dict[str, Any], str]:
    """:func:`read_checkpoint`, with the SHA-256 (hex) of the very bytes it read: what a result records of the
    checkpoint that flew (hashing the file again could hash another file that replaced it meanwhile).

    :raises ValueError: as :func:`read_checkpoint`
    """
    path = checkpoint_path(path)
    data = path.read_bytes()
    if not data:
        raise ValueError(f"checkpoint {str(path)!r} is an empty file, not a planner checkpoint")
    digest = hashlib.sha256(data).hexdigest()
    shipped = verify_shipped(path, digest)
    try:
        with warnings.catch_warnings():  # torch warns of a pickle protocol in text that suggests weights_only=False
            warnings.simplefilter("ignore")
            payload = th.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as error:
        # A corrupt or foreign file. torch's own text suggests weights_only=False, which would run the file's code.
        message = f"checkpoint {str(path)!r} is not a planner checkpoint (not a weights-only armait file)"
        raise ValueError(message) from error
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {str(path)!r} is not a planner checkpoint (no {CHECKPOINT_FORMAT!r} format)")
    absent = [key for key in CHECKPOINT_FIELDS if not isinstance(payload.get(key), dict)]
    if absent:
        raise ValueError(f"checkpoint {str(path)!r} is incomplete: it has no {', '.join(absent)}")
    if not all(isinstance(value, th.Tensor) for value in payload["state_dict"].values()):
        raise ValueError(f"checkpoint {str(path)!r} is incomplete: its state_dict holds values that are not tensors")
    recorded = payload.get("weights_sha256")
    if recorded is not None and recorded != weights_sha256(payload["state_dict"]):
        raise ValueError(f"checkpoint {str(path)!r} is altered: its weights differ from their recorded SHA-256")
    if recorded is None and not shipped:
        warnings.warn(
            f"checkpoint {str(path)!r} records no SHA-256 of its weights (written before armait recorded one) and "
            "is no copy of a shipped file, so an alteration cannot be detected; resave a file you trust with "
            "`armait set-prior` to record one",
            UncheckedCheckpointWarning,
            stacklevel=3,
        )
    return payload, digest


def checkpoint_path(path: Any, name: str = "checkpoint") -> Path:
    """``path`` as the path of an existing checkpoint file.

    ``Path("")`` is the current folder, and a folder is no file either, so both used to read as a checkpoint that
    "does not exist".

    :param path: a ``str`` or ``os.PathLike``
    :param name: how the error names the argument (``checkpoint``, ``sectors``)
    :raises ValueError: naming ``name`` and the value, for another type, an empty name, a folder or a missing file
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"{name} must be a path (str or os.PathLike), got {path!r} ({type(path).__name__})")
    if not str(os.fspath(path)).strip():
        raise ValueError(f"{name} is empty ({path!r}): name a planner checkpoint (.pt) file")
    path = Path(path)
    if path.is_dir():
        inside = sorted(child.name for child in path.glob("*.pt"))[:3]
        hint = f" (it holds {', '.join(inside)})" if inside else ""
        raise ValueError(f"{name} {str(path)!r} is a folder, not a checkpoint file: name the .pt file in it{hint}")
    if not path.is_file():
        what = "is not a regular file" if path.exists() else "does not exist"
        raise ValueError(f"{name} {str(path)!r} {what}")
    return path


def load_weights(policy: th.nn.Module, state_dict: dict[str, th.Tensor], source: str = "checkpoint") -> None:
    """Load a checkpoint's weights into the policy its arguments built.

    :param source: how errors name the checkpoint (its path)
    :raises ValueError: naming the first missing, unexpected or misshapen weights (torch's error spans many lines)
    """
    try:
        result = policy.load_state_dict(state_dict, strict=False)
    except RuntimeError as error:  # a weight of another shape
        detail = " ".join(str(error).split("\n\t")[1:2]) or str(error).splitlines()[0]
        raise ValueError(f"{source!r} does not fit its policy: {detail.strip()}") from error
    for kind, keys in (("lacks", result.missing_keys), ("has unexpected", result.unexpected_keys)):
        if keys:
            raise ValueError(f"{source!r} {kind} weights {keys[:3]}{' ...' if len(keys) > 3 else ''}")
