"""``armait.outputs.atomic_write_bytes``: whole files or none, with the permissions an ordinary write gives."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from armait.outputs import atomic_write_bytes


def test_a_new_file_follows_the_umask(tmp_path: Path) -> None:
    saved = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "out" / "a.json", b"{}")
    finally:
        os.umask(saved)
    assert (tmp_path / "out" / "a.json").read_bytes() == b"{}"
    assert (tmp_path / "out" / "a.json").stat().st_mode & 0o777 == 0o640


def test_a_replaced_file_keeps_its_permissions(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    path.write_bytes(b"old")
    path.chmod(0o604)
    atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new" and path.stat().st_mode & 0o777 == 0o604


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.txt"
    path.write_bytes(b"old")

    def fail(*_: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
