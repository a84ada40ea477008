"""What git tracks: git keeps every blob for good, so the only binaries are the shipped checkpoints and, for each
run that spans sessions, at most one weights-only resume file (``training_state/*.pt``, listed with its run in
``training_state/carried.json`` and removed once the run ships or is dropped), and no file is over 10 MB. Training
snapshots and units' weights are remade by their recorded commands (docs/pretrained.md)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path, PurePosixPath

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIMIT_BYTES = 10 * 2**20
CHECKPOINTS = PurePosixPath("armait/checkpoints")
#: Where the resume files of runs spanning sessions are kept.
RESUME = PurePosixPath("training_state")
#: The carried files, each with its run and when it is removed.
CARRIED = RESUME / "carried.json"


def tracked_files() -> list[PurePosixPath]:
    if not (ROOT / ".git").exists() or shutil.which("git") is None:
        pytest.skip(reason="not a git checkout (an installed copy): nothing is tracked")
    listing = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    return [PurePosixPath(name) for name in listing.decode().split("\0") if name]


def test_no_tracked_file_is_over_10_mb() -> None:
    sizes = {str(name): (ROOT / name).stat().st_size for name in tracked_files() if (ROOT / name).is_file()}
    assert sizes, "git ls-files listed nothing"
    assert [name for name, size in sizes.items() if size > LIMIT_BYTES] == []


def test_the_only_tracked_weights_are_the_shipped_checkpoints_and_one_resume_file_per_run() -> None:
    from armait.checkpoint_io import read_checkpoint

    weights = [name for name in tracked_files() if name.suffix in (".pt", ".pth", ".zip", ".safetensors")]
    assert weights, "no shipped checkpoint is tracked"
    carried = sorted(name for name in weights if name.parent != CHECKPOINTS)
    assert all(name.parent == RESUME and name.suffix == ".pt" for name in carried), carried
    listed = json.loads((ROOT / CARRIED).read_text()) if carried or (ROOT / CARRIED).is_file() else {}
    assert sorted(RESUME / name for name in listed) == carried, "training_state/carried.json lists every carried file"
    runs = [entry["run"] for entry in listed.values()]
    assert len(set(runs)) == len(runs), f"one resume file per run: {runs}"
    assert all(entry.get("until") for entry in listed.values()), "each carried file says when it is removed"
    for name in carried:  # weights only: a planner checkpoint, not a pickled SB3 model with its optimiser
        assert "state_dict" in read_checkpoint(ROOT / name)
