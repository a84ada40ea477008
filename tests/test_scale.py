"""Any fleet and any N: the learned planner's decomposition into sweep sectors (armait.decomposition)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from armait.checkpoints import load_planner, shipped_path
from armait.decomposition import MAX_PART_DEVICES, Decomposition, decompose
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.solvers import sweep_sectors, tours_needed


def served_once(routes: list[list[int]], n_devices: int) -> bool:
    visits = [device for route in routes for device in route]
    return sorted(visits) == list(range(n_devices))


def test_merge_maps_part_indices_back_and_drops_empty_routes():
    decomposition = Decomposition((np.array([4, 0, 2]), np.array([1, 3])), fleet=1)
    assert decomposition.largest == 3
    assert decomposition.merge([[[2, 0], []], [[1, 0]]]) == [[2, 4], [3, 1]]
    instance = {"depot_xy": np.zeros(2), "devices_xy": np.arange(10.0).reshape(5, 2), "data_mb": np.arange(1.0, 6.0)}
    part = decomposition.sub_instance(instance, 1)
    np.testing.assert_array_equal(part["devices_xy"], [[2.0, 3.0], [6.0, 7.0]])
    np.testing.assert_array_equal(part["data_mb"], [2.0, 4.0])


def test_decompose_plans_small_instances_whole_with_at_most_the_trained_fleet():
    env = UavDataCollectionEnv(n_devices=150, n_uavs=8)
    instance = env.sample_instance(seed=5)
    whole = decompose(instance, env, fleet=8, direct_devices=200, trained_fleet=4)
    assert len(whole.parts) == 1 and whole.fleet == 4
    np.testing.assert_array_equal(whole.parts[0], np.arange(150))
    assert decompose(instance, env, fleet=2, direct_devices=200, trained_fleet=4).fleet == 2


def test_decompose_cuts_one_sweep_sector_per_tour_each_flown_by_one_uav():
    env = UavDataCollectionEnv(n_devices=1000, n_uavs=10)
    instance = env.sample_instance(seed=7)
    decomposition = decompose(instance, env, fleet=10, direct_devices=200, trained_fleet=4)
    tours = tours_needed(instance, env)
    assert decomposition.fleet == 1 and len(decomposition.parts) == tours == 6
    # the parts are the sweep sectors: every device in exactly one, each sector's data within one tour's storage
    sector = sweep_sectors(instance, tours)
    for k, part in enumerate(decomposition.parts):
        np.testing.assert_array_equal(part, np.flatnonzero(sector == k))
        assert instance["data_mb"][part].sum() <= 150.0
    assert sorted(np.concatenate(decomposition.parts).tolist()) == list(range(1000))
    # a fleet smaller than the tours: one (overfull) sector per UAV
    assert len(decompose(instance, env, fleet=3, direct_devices=200, trained_fleet=4).parts) == 3


def test_decompose_refuses_sectors_above_the_limit_and_names_it():
    env = UavDataCollectionEnv(n_devices=2 * MAX_PART_DEVICES + 10, n_uavs=2)
    instance = env.sample_instance(seed=0)
    with pytest.raises(ValueError, match=f"n_uavs=2 is too small for {2 * MAX_PART_DEVICES + 10} devices") as error:
        decompose(instance, env, fleet=2, direct_devices=200, trained_fleet=4)
    assert f"at most {MAX_PART_DEVICES} (MAX_PART_DEVICES)" in str(error.value)


@pytest.mark.parametrize("n_uavs", [2, 8])
def test_a_shipped_planner_serves_other_fleet_sizes(n_uavs):
    planner = load_planner(shipped_path("dc50"), "greedy", n_devices=50)
    env = UavDataCollectionEnv(n_devices=50, n_uavs=n_uavs)
    instance = env.sample_instance(seed=2**31 + 77)
    info = planner.evaluate(env, instance)
    assert info["invalid_actions"] == 0 and info["uncollected"] == 0
    assert served_once(info["routes"], 50)
    assert 1 <= sum(1 for route in info["routes"] if route) <= min(n_uavs, 4)


def test_a_decomposed_plan_is_the_union_of_its_sectors_plans():
    """Independent check: plan every sweep sector as an instance of its own, with one UAV, and join the routes."""
    planner = load_planner(shipped_path("dc200"), "greedy", n_devices=600)
    env = UavDataCollectionEnv(n_devices=600, n_uavs=10)
    instance = env.sample_instance(seed=2**31 + 5)
    info = planner.evaluate(env, instance)
    assert info["invalid_actions"] == 0 and info["uncollected"] == 0 and served_once(info["routes"], 600)
    sector = sweep_sectors(instance, tours_needed(instance, env))
    assert planner.sector_planner is not None  # a shipped planner's sectors are planned by dcsec.pt
    joined = []
    for k in range(int(sector.max()) + 1):
        part = np.flatnonzero(sector == k)
        sub = UavDataCollectionEnv(n_devices=len(part), n_uavs=1)
        sub_instance = {"depot_xy": instance["depot_xy"], "devices_xy": instance["devices_xy"][part]}
        sub_instance["data_mb"] = instance["data_mb"][part]
        joined += [[int(part[d]) for d in route] for route in planner.sector_planner.solve(sub_instance, sub) if route]
    assert [route for route in info["routes"] if route] == joined
    total = sum(env.replay_routes([route], instance=instance)["energy_j"] for route in joined)
    assert info["energy_j"] == pytest.approx(total, rel=1e-9)


def test_devices_a_sector_cannot_reach_are_planned_with_the_spare_uavs():
    # A battery that flies about half a sector's tour: the first pass leaves devices behind, the repair passes fly them.
    env = UavDataCollectionEnv(n_devices=400, n_uavs=12, battery_mah=700.0)
    instance = env.sample_instance(seed=3)
    planner = load_planner(shipped_path("dc200"), "greedy", n_devices=400)
    tours = tours_needed(instance, env)
    assert len(planner.decomposition(instance, env).parts) == tours
    info = planner.evaluate(env, instance)
    assert info["invalid_actions"] == 0 and info["uncollected"] == 0
    assert sum(1 for route in info["routes"] if route) > tours
    short = UavDataCollectionEnv(n_devices=400, n_uavs=tours, battery_mah=700.0)
    assert planner.evaluate(short, instance)["uncollected"] > 0  # no UAV to spare: left uncollected, and counted


MEMORY_PROBE = """
import json, resource, sys
from armait.checkpoints import checkpoint_for, load_planner
from armait_envs.data_collection import UavDataCollectionEnv
n, m = int(sys.argv[1]), int(sys.argv[2])
env = UavDataCollectionEnv(n_devices=n, n_uavs=m)
instance = env.sample_instance(seed=2**31 + 9)
info = load_planner(checkpoint_for(n), "greedy", n_devices=n, polish=True).evaluate(env, instance)
peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"peak_gb": peak_kb / 2**20, "uncollected": info["uncollected"], "invalid": info["invalid_actions"]}))
"""


@pytest.mark.slow
@pytest.mark.parametrize(("n", "m"), [(5000, 50), (10_000, 100)])
def test_planning_the_largest_instances_with_polish_stays_under_4_gb(n: int, m: int):
    probe = [sys.executable, "-c", MEMORY_PROBE, str(n), str(m)]
    done = subprocess.run(probe, capture_output=True, text=True, check=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["uncollected"] == 0 and result["invalid"] == 0
    assert result["peak_gb"] <= 4.0, result


def test_armait_run_flies_the_shipped_planner_for_ten_uavs_and_a_thousand_devices():
    from types import SimpleNamespace

    from armait.pipeline import shipped_planner

    spec = SimpleNamespace(scenario="data_collection", env_kwargs={"n_devices": 1000, "n_uavs": 10})
    planner = shipped_planner(spec, "greedy")
    assert planner is not None and planner.metadata["checkpoint"] == "dc200.pt" and planner.polish >= 1
    env = UavDataCollectionEnv(n_devices=1000, n_uavs=10)
    assert len(planner.decomposition(env.sample_instance(seed=1), env).parts) == 6
