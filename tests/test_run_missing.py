"""``armait run`` with a mission that leaves critical parameters out (issue 39 item 9): asked on a terminal, refused
off one with the words to add and the options, supplied by ``--set`` or taken from the paper by ``--paper-defaults``,
which the plan and the report record."""

from __future__ import annotations

import argparse
import io
import json
import os
from pathlib import Path

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import pytest  # noqa: E402
import yaml  # noqa: E402

from armait.cli import main  # noqa: E402

#: States neither the UAV storage nor the battery.
MISSION = "Dispatch 4 UAVs to collect data from 100 IoT devices in a 1000 x 1000 m area, minimising energy"
#: The same gaps, at a size the shipped dc50 checkpoint serves (4 UAVs, N <= 50), so a whole run trains nothing.
SHIPPED_MISSION = MISSION.replace("100 IoT devices", "20 IoT devices")


@pytest.fixture(scope="module")
def qdrant(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One knowledge-base folder for the module: ingesting it is most of a plan's time."""
    return str(tmp_path_factory.mktemp("qdrant"))


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run_args(*argv: str) -> argparse.Namespace:
    """``armait run`` options as the command parses and checks them (``--set`` parsed into ``overrides``)."""
    import armait.run

    parser = argparse.ArgumentParser()
    armait.run.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["run", *argv])
    armait.run.validate_args(args)
    return args


def _env_kwargs(plan: Path) -> dict:
    return yaml.safe_load((plan / "spec.yaml").read_text())["env_kwargs"]


def test_off_a_terminal_the_refusal_gives_the_words_and_the_options(
    tmp_path: Path, qdrant: str, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "run"
    assert main(["run", MISSION, "--out", str(out), "--qdrant-path", qdrant]) == 2
    err = capsys.readouterr().err
    # before: storage_mb and battery_mah with the paper's defaults, but no way to accept them or give others
    assert err.startswith("armait run: error: missing critical parameter(s) ['storage_mb', 'battery_mah']")
    assert "(stdin is not a terminal, so nobody can be asked)" in err
    assert 'add to the mission: "150 MB storage", "2550 mAh battery"' in err
    assert "--set storage_mb=VALUE --set battery_mah=VALUE" in err and "--paper-defaults" in err
    assert not out.exists()


def test_a_bad_set_is_refused_before_anything_is_planned(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    qdrant = tmp_path / "never-opened"
    out = tmp_path / "run"
    assert main(["run", MISSION, "--out", str(out), "--qdrant-path", str(qdrant), "--set", "storage_mb=lots"]) == 2
    assert "armait run: error: --set storage_mb must be a number, got 'lots'" in capsys.readouterr().err
    assert not qdrant.exists() and not out.exists()


def test_on_a_terminal_run_asks_as_plan_does(
    tmp_path: Path, qdrant: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import armait.run

    answers = iter(["a lot", "200", "3000"])  # an invalid answer is asked again
    prompts: list[str] = []
    monkeypatch.setattr("sys.stdin", _Terminal())
    monkeypatch.setattr("builtins.input", lambda prompt: prompts.append(prompt) or next(answers))
    plan = tmp_path / "plan"
    armait.run.plan_step(_run_args(MISSION, "--qdrant-path", qdrant), MISSION, plan)
    assert [prompt.split(" ")[0] for prompt in prompts] == ["storage_mb", "storage_mb", "battery_mah"]
    assert (_env_kwargs(plan)["storage_mb"], _env_kwargs(plan)["battery_mah"]) == (200.0, 3000.0)
    assert "invalid: storage_mb must be a number, got 'a lot'" in capsys.readouterr().err


def test_set_supplies_what_the_mission_leaves_out(tmp_path: Path, qdrant: str) -> None:
    import armait.run

    args = _run_args(MISSION, "--qdrant-path", qdrant, "--set", "storage_mb=200", "--set", "battery_mah=3000")
    plan = tmp_path / "plan"
    armait.run.plan_step(args, MISSION, plan)
    assert (_env_kwargs(plan)["storage_mb"], _env_kwargs(plan)["battery_mah"]) == (200.0, 3000.0)
    assert yaml.safe_load((plan / "spec.yaml").read_text())["paper_defaults"] == {}


def test_paper_defaults_run_records_the_values_taken(tmp_path: Path, qdrant: str) -> None:
    out = tmp_path / "run"
    argv = ["run", SHIPPED_MISSION, "--out", str(out), "--qdrant-path", qdrant, "--paper-defaults"]
    assert main([*argv, "--instances", "1", "--time-limit", "0.2", "--search", "greedy"]) == 0
    taken = {"storage_mb": 150.0, "battery_mah": 2550.0}
    spec = yaml.safe_load((out / "plan" / "spec.yaml").read_text())
    assert spec["paper_defaults"] == taken and {key: spec["env_kwargs"][key] for key in taken} == taken
    assert json.loads((out / "plan" / "trace.json").read_text())["paper_defaults"] == taken
    note = "storage_mb = 150 MB: the mission does not state it; the paper's value, taken by --paper-defaults"
    assert f"Note: {note}" in (out / "report.md").read_text()
    assert f"note: {note}" in (out / "run.log").read_text()
