"""Sector instances (``layout="sectors"``): the sub-instances the learned planner's decomposition plans."""

from __future__ import annotations

import numpy as np
import pytest

from armait.decomposition import decompose
from envs.batched import DataCollectionVecEnv
from envs.data_collection import UavDataCollectionEnv
from envs.sectors import SectorSampler, sector_count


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
