"""The main job end to end: ``armait run`` plans, trains through rl-zoo and compares, on a tiny mission; ``armait demo``
is ``armait run`` on the default mission."""

from __future__ import annotations

import csv

from armait.cli import main
from armait.pipeline import DEFAULT_MISSION
from armait_envs.solvers import SOLVERS

MISSION = (
    "Dispatch 2 UAVs to collect data from 8 IoT devices in a 300 x 300 m area, 20 MB storage per UAV, "
    "2550 mAh battery, minimising total energy consumption"
)


def test_run_plans_trains_and_compares(tmp_path):
    out = tmp_path / "demo"
    argv = ["run", MISSION, "--timesteps", "64", "--instances", "1", "--time-limit", "0.1"]
    argv += ["--out", str(out), "--qdrant-path", str(tmp_path / "qdrant"), "--threads", "1"]
    assert main(argv) == 0
    assert {p.name for p in (out / "plan").iterdir()} >= {"spec.yaml", "hyperparams.yml", "trace.json"}
    with (out / "energy.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert [row["planner"] for row in rows] == ["mait+tgrpo", *SOLVERS]
    pyvrp, learned = float(rows[1]["energy_wh"]), float(rows[0]["energy_wh"])
    assert pyvrp > 0 and learned > 0
    for row in rows:
        assert (out / f"routes_{row['planner']}.png").stat().st_size > 0


def test_demo_rejects_bad_arguments_and_missions(tmp_path, capsys):
    assert main(["demo", "--timesteps", "0", "--out", str(tmp_path / "x")]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("armait demo: error: --timesteps") and captured.out == ""
    assert main(["run", "asdf qwerty", "--out", str(tmp_path / "y")]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("armait run: error: ") and "mission" in captured.err and captured.out == ""
    assert not (tmp_path / "y").exists()


def test_solve_writes_plots_and_table_and_rejects_bad_input(tmp_path):
    out = tmp_path / "solve"
    assert main(["solve", "--n-devices", "12", "--n-uavs", "2", "--time-limit", "0.1", "--out", str(out)]) == 0
    with (out / "energy.csv").open() as stream:
        assert [row["solver"] for row in csv.DictReader(stream)] == list(SOLVERS)
    assert all((out / f"routes_{name}.png").is_file() for name in SOLVERS)
    assert main(["solve", "--n-devices", "0", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_demo_runs_the_default_mission_with_the_shipped_checkpoint(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--instances", "1", "--time-limit", "0.1", "--search", "greedy"]
    argv += ["--out", str(out), "--qdrant-path", str(tmp_path / "qdrant"), "--threads", "1"]
    assert main(argv) == 0
    assert "shipped checkpoint dc50" in capsys.readouterr().out
    assert f"Mission: {DEFAULT_MISSION}" in (out / "report.md").read_text()
    assert not (out / "logs").exists()  # nothing was trained
    with (out / "energy.csv").open() as stream:
        rows = {row["planner"]: row for row in csv.DictReader(stream)}
    assert float(rows["mait+tgrpo"]["uncollected"]) == 0.0
    assert main([*argv[:-4], "--search", "beam", "--out", str(tmp_path / "z")]) == 2
