"""What git tracks: git keeps every blob for good, so the only binaries are the shipped checkpoints, and no file is
over 10 MB. Training snapshots and units' weights are remade by their recorded commands (docs/pretrained.md)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path, PurePosixPath

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIMIT_BYTES = 10 * 2**20
CHECKPOINTS = PurePosixPath("armait/checkpoints")


def tracked_files() -> list[PurePosixPath]:
    if not (ROOT / ".git").exists() or shutil.which("git") is None:
        pytest.skip(reason="not a git checkout (an installed copy): nothing is tracked")
    listing = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    return [PurePosixPath(name) for name in listing.decode().split("\0") if name]


def test_no_tracked_file_is_over_10_mb() -> None:
    sizes = {str(name): (ROOT / name).stat().st_size for name in tracked_files() if (ROOT / name).is_file()}
    assert sizes, "git ls-files listed nothing"
    assert [name for name, size in sizes.items() if size > LIMIT_BYTES] == []


def test_the_only_tracked_weights_are_the_shipped_checkpoints() -> None:
    weights = [name for name in tracked_files() if name.suffix in (".pt", ".pth", ".zip", ".safetensors")]
    assert weights, "no shipped checkpoint is tracked"
    assert [str(name) for name in weights if name.parent != CHECKPOINTS] == []
