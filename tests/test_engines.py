"""Where ``armait reproduce`` runs its units: the fork and Ray engines share one scheduler, give the same numbers,
and a killed Ray run resumes with the units it had not finished, each run once."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from armait.cli import main
from armait.experiments.engines import Unit, is_running, open_launcher, schedule

#: The timing fields of a unit's result, which differ from run to run.
TIMINGS = ("wall_s", "train_wall_s", "solve_time_s")


def numbers(result: Any) -> Any:
    """A unit's result without its timings."""
    if isinstance(result, dict):
        return {key: numbers(value) for key, value in result.items() if key not in TIMINGS}
    if isinstance(result, list):
        return [numbers(value) for value in result]
    return result


def unit_results(units: Path) -> dict[str, Any]:
    return {str(path.relative_to(units)): json.loads(path.read_text())["result"] for path in units.rglob("*.json")}


@pytest.mark.slow  # 25 s; the default run keeps Ray's resume and failure tests, which run Ray units too
def test_ray_runs_table5_smoke_with_the_numbers_of_the_fork_engine(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the Ray engine is the extra armait[cluster]")
    runs = {}
    for engine in ("fork", "ray"):
        out = tmp_path / engine
        argv = ["reproduce", "table5", "--smoke", "--seeds", "0", "--workers", "2", "--engine", engine]
        assert main([*argv, "--out", str(out)]) == 0
        runs[engine] = unit_results(out / "units")
        summary = json.loads((out / "table5-smoke.json").read_text())
        assert summary["engine"]["name"] == engine
        assert ("--engine ray" in summary["command"]) == (engine == "ray")
    assert len(runs["ray"]) == len(runs["fork"]) > 10
    assert {path: numbers(r) for path, r in runs["ray"].items()} == {
        path: numbers(r) for path, r in runs["fork"].items()
    }


#: A command with three units: ``a`` and ``b`` sleep until killed (or 10 minutes), ``c`` returns at once.
KILLED_RUN = """
import os, pathlib, sys, time
from armait.experiments.engines import Unit, open_launcher
from armait.experiments.framework import unit_records
folder = pathlib.Path(sys.argv[1])
def work(name):
    (folder / (name + ".pid")).write_text(str(os.getpid()))
    if not (folder / "resume").exists():
        time.sleep(600)
    return {"name": name}
units = [Unit(name + ".json", {"name": name}, lambda name=name: work(name), 1.0) for name in "abc"]
launcher = open_launcher("ray", 2)
try:
    records = unit_records(units, folder, log=print, workers=2, launcher=launcher)
finally:
    launcher.close()
print("results", sorted(record["result"]["name"] for record in records.values()))
"""


def test_a_killed_ray_run_resumes_with_its_unfinished_units_each_run_once(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the Ray engine is the extra armait[cluster]")
    command = subprocess.Popen([sys.executable, "-c", KILLED_RUN, str(tmp_path)])
    pids = [tmp_path / "a.pid", tmp_path / "b.pid"]
    for _ in range(1200):
        if all(path.is_file() and path.read_text() for path in pids):
            break
        time.sleep(0.1)
    else:
        command.kill()
        pytest.fail("the Ray tasks did not start within 2 minutes")
    command.kill()
    command.wait()
    workers = [int(path.read_text()) for path in pids]
    for _ in range(100):  # within a few seconds, not Ray's own delay of about ten
        if not any(is_running(pid) for pid in workers):
            break
        time.sleep(0.1)
    assert not any(is_running(pid) for pid in workers), "a killed command's units still run"
    assert not list(tmp_path.glob("*.json"))

    (tmp_path / "a.json").write_text(json.dumps({"config": {"name": "a"}, "result": {"name": "a"}, "wall_s": 1.0}))
    (tmp_path / "resume").write_text("")
    for path in pids:
        path.unlink()
    rerun = subprocess.run([sys.executable, "-c", KILLED_RUN, str(tmp_path)], capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    ran = [line for line in rerun.stdout.splitlines() if "to run]" in line]
    assert sorted(line.split()[3] for line in ran) == ["b.json:", "c.json:"]
    assert "[1/3] a.json: done before, skipped" in rerun.stdout
    assert not (tmp_path / "a.pid").exists()  # the finished unit did not run again
    assert "results ['a', 'b', 'c']" in rerun.stdout


def test_the_fork_and_in_process_launchers_share_the_scheduler(tmp_path: Path) -> None:
    order: list[str] = []
    units = [
        Unit("a.json", {}, lambda: order.append("a") or {"value": 1}, 1.0),
        Unit("b.json", {}, lambda: order.append("b") or {"value": 2}, 1.0, needs=("a.json",)),
    ]
    lines: list[str] = []
    schedule(units, [{}, {}], tmp_path, 1, open_launcher("fork", 1), lines.append)
    assert order == ["a", "b"]
    assert lines == ["[1/2 to run] a.json: 0.0 s", "[2/2 to run] b.json: 0.0 s"]


def test_the_engine_arguments_are_checked_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    argv = ["reproduce", "table5", "--smoke", "--seeds", "0", "--out", str(out)]
    assert main([*argv, "--ray-address", "auto"]) == 2
    assert capsys.readouterr().err.strip() == "armait reproduce: error: --ray-address 'auto' needs --engine ray"
    with pytest.raises(SystemExit) as exit_status:
        main([*argv, "--engine", "spark"])
    assert exit_status.value.code == 2
    assert "argument --engine: invalid choice: 'spark'" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    assert main([*argv, "--engine", "ray"]) == 2
    assert capsys.readouterr().err.strip() == (
        'armait reproduce: error: --engine ray needs Ray, which is not installed: pip install "armait[cluster]"'
    )
    assert main([*argv, "--quick"]) == 2
    assert "--smoke and --quick exclude each other" in capsys.readouterr().err
    monkeypatch.setattr("torch.cuda.is_available", lambda: False)
    assert main([*argv, "--device", "cuda"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("armait reproduce: error: --device cuda: torch") and "\n" not in error
    assert not out.exists()


def test_a_failed_ray_task_names_its_unit(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the Ray engine is the extra armait[cluster]")

    def fail() -> dict[str, int]:
        raise RuntimeError("boom")

    units = [Unit("ok.json", {}, lambda: {"value": 1}, 1.0), Unit("bad.json", {}, fail, 1.0, needs=("ok.json",))]
    launcher = open_launcher("ray", 1)
    try:
        with pytest.raises(RuntimeError, match=r"unit bad\.json failed \(its Ray task raised RuntimeError: boom\)"):
            schedule(units, [{}, {}], tmp_path, 1, launcher, lambda _: None)
    finally:
        launcher.close()
    assert json.loads((tmp_path / "ok.json").read_text())["result"] == {"value": 1}


def test_the_default_install_pulls_in_neither_ray_nor_mamba_ssm() -> None:
    """Ray and mamba_ssm are the extras ``cluster`` and ``cuda``: every requirement that names them is an extra's."""
    from importlib.metadata import requires

    from packaging.requirements import Requirement

    requirements = [Requirement(line) for line in requires("armait") or []]
    by_extra = {name: [str(r.marker) for r in requirements if r.name == name] for name in ("ray", "mamba-ssm")}
    assert by_extra == {"ray": ['extra == "cluster"'], "mamba-ssm": ['extra == "cuda"']}
