"""Issue 39 item 5: every budget bounded before anything is allocated, in every entry point, naming the setting."""

from __future__ import annotations

from pathlib import Path

import pytest

from armait.cli import main
from armait.recipes import DEFAULT_MEMORY_LIMIT, MEMORY_LIMIT_ENV, RECIPES, get_recipe

MISSION = (
    "Dispatch 4 UAVs to collect data from 20 IoT devices in a 1000 x 1000 m area, 150 MB storage per UAV, "
    "2550 mAh battery, minimising total energy consumption"
)


def error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The one stderr line of a refused ``armait <command>``."""
    err = capsys.readouterr().err
    assert err.startswith(f"armait {command}: error: ") and len(err.splitlines()) == 1, err
    assert "Traceback" not in err and "unexpected" not in err, err
    return err


@pytest.mark.parametrize(
    ("assignments", "words"),
    [
        # before: 4.5 GB in 38 s, printing nothing
        (["n_groups=100000000"], "--set n_groups must be an integer in [1, 65,536], got '100000000'"),
        # before: 4.5 GB in 90 s
        (["n_validation=100000000"], "--set n_validation must be an integer in [1, 1,000], got '100000000'"),
        # before: refused by T-GRPO, after 20 s and 2 GB
        (["group_size=100000000"], "--set group_size must be an integer in [2, 1,024], got '100000000'"),
        (["n_groups=2.5"], "--set n_groups must be an integer, got '2.5'"),
        (["group_size=1024", "n_groups=1000"], "--set group_size=1024 x n_groups=1000 = 1,024,000 training envs"),
        # before: each within its bound, together 4.5 GB in 17 s
        (
            ["policy.n_layers=48", "policy.d_model=1024"],
            "recipe 'dc50-l6' with policy.n_layers=48, policy.d_model=1024",
        ),
        (["n_groups=1000"], "group_size=50, n_groups=1000, tgrpo.batch_size=None (52 tokens per observation)"),
        # before: accepted, and the state.json it wrote blocked the corrected rerun
        (["learning_rate=1e999"], "--set learning_rate must be finite, got '1e999'"),
        (["learning_rate=3"], "--set learning_rate must be a finite number in (0, 1], got '3'"),
        (["tgrpo.max_grad_norm=-1"], "--set tgrpo.max_grad_norm must be a finite number in (0, inf), got '-1'"),
        (["tgrpo.gamma=1e999"], "--set tgrpo.gamma must be finite, got '1e999'"),
        (["decay_timesteps=1e999"], "--set decay_timesteps must be finite, got '1e999'"),
    ],
)
def test_train_planner_refuses_a_budget_before_writing_anything(
    assignments: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    sets = [item for assignment in assignments for item in ("--set", assignment)]
    assert main(["train-planner", "--recipe", "dc50-l6", "--out", str(out), *sets]) == 2
    assert words in error_line(capsys, "train-planner")
    assert not out.exists()


def test_the_memory_estimate_names_the_settings_and_passes_every_recipe(monkeypatch: pytest.MonkeyPatch) -> None:
    for recipe in RECIPES.values():
        assert recipe.memory_estimate()["total"] < DEFAULT_MEMORY_LIMIT / 2, recipe.name
        recipe.check_budget()
    deep = get_recipe("dc50-l6").with_overrides(["policy.n_layers=48", "policy.d_model=512"])
    assert 100e6 < deep.memory_estimate()["parameter_count"] < 200e6  # about 12 d^2 a layer
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "0.05")
    with pytest.raises(ValueError, match=r"the limit is 0\.05 GiB \(ARMAIT_TRAINING_MEMORY_GB raises it\)"):
        get_recipe("dc50-l6").with_overrides([])
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "lots")
    with pytest.raises(ValueError, match="ARMAIT_TRAINING_MEMORY_GB must be a positive number of GiB, got 'lots'"):
        get_recipe("dc50-l6").check_budget()


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (["--seed", "-1"], "--seed must be an integer in [0, 2^32 - 1], got -1"),
        (["--pyvrp-s", "inf"], "--pyvrp-s must be a number of seconds in (0, 86400], got inf"),
        (["--timesteps", str(10**15)], "--timesteps must be an integer in [1, 10,000,000,000], got 1000000000000000"),
    ],
)
def test_train_planner_bounds_its_options(
    options: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train-planner", "--recipe", "dc50-l6", "--out", str(tmp_path / "run"), *options]) == 2
    assert words in error_line(capsys, "train-planner")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("options", "words"),
    [
        # before: "unexpected TypeError" after the plan, exit 1
        (["--seed", "-1"], "--seed must be an integer in [0, 2^32 - 1], got -1"),
        # before: no upper bound
        (["--instances", "100000"], "--instances must be an integer in [1, 1,000], got 100000"),
        (["--timesteps", str(10**15)], "--timesteps must be an integer in [1, 10,000,000,000], got 1000000000000000"),
        (["--time-limit", "inf"], "--time-limit must be a number of seconds in (0, 86400], got inf"),
    ],
)
def test_run_bounds_its_budgets_first(
    options: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["run", MISSION, "--out", str(tmp_path / "out"), *options]) == 2
    assert words in error_line(capsys, "run")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("options", "words"),
    [
        # before: accepted, and PyVRP searched for ever
        (["--time-limit", "inf"], "--time-limit must be a number of seconds in (0, 86400], got inf"),
        (["--time-limit", "1e308"], "--time-limit must be a number of seconds in (0, 86400], got 1e+308"),
        # before: "unexpected Error: Seed must be greater or equal to zero", exit 1
        (["--seed", "-1"], "--seed must be an integer in [0, 2^32 - 1], got -1"),
    ],
)
def test_solve_bounds_its_time_limit_and_seed(
    options: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["solve", "--n-devices", "5", "--out", str(tmp_path / "out"), *options]) == 2
    assert words in error_line(capsys, "solve")
    assert list(tmp_path.iterdir()) == []


def test_reproduce_bounds_its_seeds_and_workers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["reproduce", "table5", "--dry-run", "--out", str(tmp_path / "r")]
    # before: unbounded (2.1 GB for a dry run of 100,000 seeds)
    assert main([*argv, "--seeds", *map(str, range(1001))]) == 2
    assert "--seeds holds 1,001 seeds, above its upper bound 1,000" in error_line(capsys, "reproduce")
    assert main([*argv, "--workers", "100000"]) == 2
    assert "--workers 100000 is above its upper bound 256" in error_line(capsys, "reproduce")
    assert not (tmp_path / "r").exists()


def test_reproduce_warns_of_more_workers_than_cores(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("armait.bounds.usable_cores", lambda: 2)
    argv = ["reproduce", "table5", "--dry-run", "--seeds", "0", "--workers", "64", "--out", str(tmp_path / "r")]
    assert main(argv) == 0  # before: no word of it
    err = capsys.readouterr().err
    assert "armait reproduce: warning: --workers 64 runs 64 units at once on 2 cores" in err, err
    assert main([*argv[:-3], "2", "--out", str(tmp_path / "r")]) == 0
    assert "warning" not in capsys.readouterr().err
