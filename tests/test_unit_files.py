"""The files of ``armait reproduce`` units are checked before they are used: a damaged or wrong-shaped unit file is
named, numbers no run can give never enter a table, and a training unit's ``.pt`` holding another checkpoint's
weights is refused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch as th

from armait.checkpoint_io import read_checkpoint
from armait.experiments import routing
from armait.experiments.engines import Unit
from armait.experiments.framework import run_units
from armait.planner import LearnedPlanner, make_policy


def finished_unit(folder: Path, result: dict[str, Any]) -> Unit:
    """A unit whose file is there already (so a run reads it instead of computing it)."""
    unit = Unit("train/a.json", {"name": "a"}, lambda: pytest.fail("a finished unit ran again"), 1.0)
    (folder / "train").mkdir(parents=True, exist_ok=True)
    (folder / unit.path).write_text(json.dumps({"config": {"name": "a"}, "result": result, "wall_s": 1.0}))
    return unit


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("", "is not a unit file \\(not JSON"),
        ('{"config": {"name": "a"}, "res', "is not a unit file \\(not JSON"),
        ("[]", "is not a unit file: it holds no object with a config and a result"),
        ('{"config": {"name": "a"}, "result": 3, "wall_s": 1}', "is not a unit file: it holds no object"),
        ('{"config": {"name": "a"}, "result": {}, "wall_s": "x"}', "is not a unit file: its wall_s is 'x'"),
    ],
    ids=["empty", "truncated", "list", "result-not-an-object", "wall-not-a-number"],
)
def test_a_damaged_unit_file_is_named(tmp_path: Path, text: str, why: str) -> None:
    """Before: a raw JSON error, AttributeError or KeyError, without the file's name."""
    unit = finished_unit(tmp_path, {})
    (tmp_path / unit.path).write_text(text)
    with pytest.raises(ValueError, match=rf"^{tmp_path / unit.path} {why}.*remove it to compute the unit again"):
        run_units([unit], tmp_path, log=lambda _: None)


@pytest.mark.parametrize(
    ("result", "entry"),
    [
        ({"plans": [{"energy_wh": 10.0}, {"energy_wh": -3.0}]}, r"result\.plans\[1\]\.energy_wh is -3\.0"),
        ({"curve": [{"timesteps": 5, "energy_j": float("nan")}]}, r"result\.curve\[0\]\.energy_j is nan"),
        ({"energy_j": [1.0, float("inf")]}, r"result\.energy_j\[1\] is inf"),
        ({"inference_s": -0.5}, r"result\.inference_s is -0\.5"),
        ({"curve": [{"crash_rate": 1.5}]}, r"result\.curve\[0\]\.crash_rate is 1\.5, a share above 1"),
        ({"curve": [{"energy_gap": -2.0}]}, r"result\.curve\[0\]\.energy_gap is -2\.0, a gap below -100 %"),
        ({"plans": [{"uncollected": -1}]}, r"result\.plans\[0\]\.uncollected is -1"),
    ],
    ids=["negative-energy", "nan", "inf", "negative-time", "share", "gap", "negative-count"],
)
def test_numbers_no_run_can_give_never_enter_a_table(tmp_path: Path, result: dict[str, Any], entry: str) -> None:
    unit = finished_unit(tmp_path, result)
    with pytest.raises(ValueError, match=rf"^{tmp_path / unit.path}: {entry}"):
        run_units([unit], tmp_path, log=lambda _: None)


def test_numbers_that_runs_do_give_pass(tmp_path: Path) -> None:
    result = {"curve": [{"energy_gap": -0.2, "return": -4.0, "timesteps": 0}], "plans": [{"energy_wh": 0.0}]}
    assert run_units([finished_unit(tmp_path, result)], tmp_path, log=lambda _: None)["train/a.json"] == result


def tiny_unit_planner(recipe: dict[str, Any], seed: int, torch_seed: int) -> LearnedPlanner:
    """An untrained planner that records ``recipe`` and ``seed`` as a train-planner run's planner.pt does."""
    th.manual_seed(torch_seed)
    env_kwargs = dict(recipe["env_kwargs"])
    metadata = {"recipe": recipe["name"], "seed": seed, "timesteps": 8, "policy_kwargs": recipe["policy_kwargs"]}
    return LearnedPlanner(make_policy(env_kwargs, recipe["policy_kwargs"]), env_kwargs, metadata=metadata)


def test_another_checkpoint_copied_over_a_units_weights_is_refused(tmp_path: Path) -> None:
    recipes = routing.settings("smoke")["recipes"]
    mait, gnn = recipes["MAIT"], recipes["GNN"]
    weights, trained = tmp_path / "MAIT-s0.pt", tmp_path / "MAIT-s0.json"
    sha256 = read_checkpoint(tiny_unit_planner(mait, 0, 0).save(weights))["weights_sha256"]
    result = {"timesteps": 8, "train_wall_s": 1.0, "curve": [], "weights_sha256": sha256}
    trained.write_text(json.dumps({"config": {}, "result": result, "wall_s": 1.0}))
    env_kwargs = {"n_devices": 6, "n_uavs": 4}

    def evaluate() -> dict[str, Any]:
        return routing.evaluate_learned(weights, env_kwargs, 1, trained=trained, recipe=mait, seed=0)

    assert len(evaluate()["plans"]) == 1
    tiny_unit_planner(mait, 0, 1).save(weights)  # the same recipe and seed, other weights
    with pytest.raises(ValueError, match=rf"^{weights} holds other weights than its training unit {trained}"):
        evaluate()
    tiny_unit_planner(mait, 1, 0).save(weights)  # another seed's
    with pytest.raises(ValueError, match=rf"^{weights} holds the weights of another checkpoint \(seed 1, the unit's"):
        evaluate()
    tiny_unit_planner(gnn, 0, 0).save(weights)  # another method's
    with pytest.raises(ValueError, match=rf"^{weights} holds the weights of another checkpoint \(recipe 'table5-GNN'"):
        evaluate()
    result.pop("weights_sha256")  # a unit written before units recorded the SHA-256: checked by recipe and seed
    trained.write_text(json.dumps({"config": {}, "result": result, "wall_s": 1.0}))
    tiny_unit_planner(mait, 0, 1).save(weights)
    assert len(evaluate()["plans"]) == 1
