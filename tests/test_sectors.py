"""Sector instances (``layout="sectors"``): the sub-instances the learned planner's decomposition plans."""

from __future__ import annotations

import numpy as np
import pytest

from armait.decomposition import decompose
from armait_envs.batched import DataCollectionVecEnv
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.sectors import SectorSampler, sector_count


def sampler(**overrides) -> SectorSampler:
    return SectorSampler(
        **{"area_m": 1000.0, "data_low": 0.2, "data_high": 1.5, "storage_mb": 150.0, "max_devices": 192, **overrides}
    )


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_a_sampled_sector_is_a_part_of_the_planners_decomposition(seed: int) -> None:
    draw = sampler()
    sector = draw(np.random.default_rng(seed))
    parent = draw.parent(np.random.default_rng(seed))  # the same stream: the first draw's parent
    env = UavDataCollectionEnv(n_devices=len(parent["data_mb"]), n_uavs=64)
    parts = decompose(parent, env, fleet=len(parent["data_mb"]), direct_devices=200, trained_fleet=4).parts
    matches = [part for part in parts if len(part) == len(sector["data_mb"])]
    assert any(np.array_equal(parent["devices_xy"][part], sector["devices_xy"]) for part in matches)
    assert np.array_equal(sector["depot_xy"], [500.0, 500.0])
    # a wedge with the depot at its apex: the devices' bearings from the depot span less than half a turn
    offset = sector["devices_xy"] - sector["depot_xy"]
    bearings = np.sort(np.arctan2(offset[:, 1], offset[:, 0]))
    gaps = np.diff(np.concatenate([bearings, bearings[:1] + 2 * np.pi]))
    assert 2 * np.pi - gaps.max() < np.pi


def test_sector_count_rule() -> None:
    assert sector_count(1000, tours=6, fleet=10, direct_devices=200) == 6
    assert sector_count(1000, tours=3, fleet=10, direct_devices=200) == 5  # a tour's share would exceed 200 devices
    assert sector_count(1000, tours=6, fleet=4, direct_devices=200) == 4  # at most one per UAV


def test_sector_layout_in_the_env_and_its_batched_twin() -> None:
    env = UavDataCollectionEnv(n_devices=192, n_uavs=1, layout="sectors")
    sizes = [len(env.sample_instance(seed)["data_mb"]) for seed in range(40)]
    assert min(sizes) >= 100 and max(sizes) <= 192 and len(set(sizes)) > 5
    single = env.reset(seed=3)[0]
    batched = DataCollectionVecEnv(2, n_devices=192, n_uavs=1, layout="sectors")
    batched.seed(3)
    observation = batched.reset()
    for key, value in single.items():
        np.testing.assert_array_equal(observation[key][0], value)
    with pytest.raises(ValueError, match="layout must be one of"):
        UavDataCollectionEnv(layout="wedges")
    with pytest.raises(ValueError, match="raise max_devices"):
        UavDataCollectionEnv(n_devices=20, n_uavs=1, layout="sectors").sample_instance(0)


def test_a_sector_checkpoint_builds_the_tours_of_a_decomposed_instance(tmp_path) -> None:
    from armait.checkpoints import load_planner
    from armait.planner import LearnedPlanner, make_policy
    from armait.recipes import CPU_POLICY

    tiny = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
    whole_kwargs, sector_kwargs = {"n_devices": 16, "n_uavs": 4}, {"n_devices": 32, "n_uavs": 1, "layout": "sectors"}
    whole = LearnedPlanner(make_policy(whole_kwargs, tiny), whole_kwargs, metadata={"policy_kwargs": tiny})
    nearest = {**tiny, "distance_bias": 1000.0}  # the prior decides every step: nearest-neighbour tours
    sector = LearnedPlanner(make_policy(sector_kwargs, nearest), sector_kwargs, metadata={"policy_kwargs": nearest})
    whole_path, sector_path = whole.save(tmp_path / "whole.pt"), sector.save(tmp_path / "sector.pt")
    env = UavDataCollectionEnv(n_devices=60, n_uavs=8, data_mb_low=4.0, data_mb_high=6.0)  # sectors of ~25 devices
    instance = env.sample_instance(seed=4)
    plain = load_planner(whole_path, "greedy", n_devices=60)
    paired = load_planner(whole_path, "greedy", n_devices=60, sectors=sector_path)
    assert len(paired.decomposition(instance, env).parts) > 1 and paired.metadata["sector_checkpoint"] == "sector.pt"
    # the sector policy's plan: nearest neighbour inside each of the same sectors, whatever the whole policy does
    reference = load_planner(whole_path, "greedy", n_devices=60, distance_bias=1000.0)
    assert paired.solve(instance, env, seed=0) == reference.solve(instance, env, seed=0)
    assert plain.solve(instance, env, seed=0) != paired.solve(instance, env, seed=0)
    small = env.sample_instance(seed=4)
    small = {key: value[:10] if key != "depot_xy" else value for key, value in small.items()}
    assert paired.solve(small, env, seed=0) == plain.solve(small, env, seed=0)  # whole instances: its own policy
