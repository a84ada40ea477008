"""``armait solve --instances`` refuses, quickly and by name, what it cannot read as numbers (issue 26): a file or a
list beyond its documented bounds (docs/limits.md), JSON nested too deeply, integers no float64 holds, and strings or
booleans where numbers belong. Each is exit status 2 with one error line, and the ``--json`` file is left as it was."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import armait.solve as solve
from armait.cli import main

INSTANCE = {"depot_xy": [500.0, 500.0], "devices_xy": [[510.0, 500.0], [500.0, 530.0]], "data_mb": [1.0, 2.0]}


def refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str | None, path: Path | None = None) -> str:
    """Run ``solve`` on ``text`` (or on ``path``), check it is refused and the output kept, and return the error."""
    if path is None:
        path = tmp_path / "in.json"
        path.write_text(text)
    out = tmp_path / "out.json"
    out.write_text("previous")
    assert main(["solve", "--instances", str(path), "--planners", "greedy4", "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("armait solve: error: "), err
    assert out.read_text() == "previous"
    return err[0]


def test_the_file_size_and_the_instance_count_are_bounded(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(solve, "MAX_INSTANCES_BYTES", 4096)
    monkeypatch.setattr(solve, "MAX_INSTANCES", 3)
    assert "is larger than" in refused(tmp_path, capsys, json.dumps([INSTANCE] * 60))
    assert "is larger than" in refused(tmp_path, capsys, None, Path("/dev/zero"))  # an endless file: 4,097 bytes read
    assert "lists 4 instances, more than 3" in refused(tmp_path, capsys, json.dumps([INSTANCE] * 4))
    (tmp_path / "in.json").write_text(json.dumps([INSTANCE] * 3))
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy4", "--json", str(tmp_path / "o")]
    assert main(argv) == 0  # at the bounds


def test_deeply_nested_json_is_refused_by_name(tmp_path, capsys):
    assert "nests its JSON too deeply" in refused(tmp_path, capsys, "[" * 100_000 + "]" * 100_000)


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("data_mb", ["1", "2"], "instances[0].data_mb must be a numeric array, got dtype <U1"),
        ("data_mb", [True, 2.0], "instances[0].data_mb must hold real numbers only, got True"),
        ("depot_xy", [True, 500], "instances[0].depot_xy must hold real numbers only, got True"),
        ("devices_xy", [["510", 500.0], [500.0, 530.0]], "instances[0].devices_xy must be a numeric array"),
        ("devices_xy", [[False, 500.0], [500.0, 530.0]], "instances[0].devices_xy must hold real numbers only"),
    ],
)
def test_strings_and_booleans_are_refused_not_cast(tmp_path, capsys, field, value, fragment):
    assert fragment in refused(tmp_path, capsys, json.dumps([{**INSTANCE, field: value}]))


@pytest.mark.parametrize(
    ("field", "fragment"),
    [
        ("n_uavs", "instances[1].n_uavs must be a positive number, got <an integer of 5000 digits>"),
        ("data_mb", "instances[1].data_mb must hold real numbers only, got <an integer of 5000 digits>"),
    ],
)
def test_an_integer_of_thousands_of_digits_names_its_instance_and_field(tmp_path, capsys, field, fragment):
    marker = 123456789
    second = {**INSTANCE, "n_uavs": marker} if field == "n_uavs" else {**INSTANCE, "data_mb": [marker, 1.0]}
    text = json.dumps([INSTANCE, second]).replace(str(marker), "9" * 5000)
    assert fragment in refused(tmp_path, capsys, text)
