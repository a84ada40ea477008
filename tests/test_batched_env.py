"""``DataCollectionVecEnv`` against ``DummyVecEnv(Monitor(UavDataCollectionEnv))``: same seeds, same actions, same
observations, rewards, dones and final infos, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from armait_envs.batched import DataCollectionVecEnv
from armait_envs.data_collection import UavDataCollectionEnv, dihedral
from sb3_tgrpo.tgrpo import set_reset_seeds

SUMMARY_KEYS = ("energy_j", "energy_flight_j", "energy_hover_j", "uncollected", "penalty_j", "invalid_actions")


def reference(n_envs: int, **kwargs) -> DummyVecEnv:
    return DummyVecEnv([lambda: Monitor(UavDataCollectionEnv(**kwargs)) for _ in range(n_envs)])


def assert_same_obs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_devices": 12, "n_uavs": 3},
        {"n_devices": 9, "n_uavs": 2, "max_devices": 14, "storage_mb": 3.0, "battery_mah": 60.0, "area_m": 400.0},
    ],
)
def test_matches_dummy_vec_env_step_for_step(kwargs):
    n_envs = 5
    batched, dummy = DataCollectionVecEnv(n_envs, **kwargs), reference(n_envs, **kwargs)
    batched.seed(7)
    dummy.seed(7)
    obs_b, obs_d = batched.reset(), dummy.reset()
    assert_same_obs(obs_b, obs_d)
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(80):
        # Mostly allowed stops, sometimes a forbidden one (it must be counted and turned into a return).
        actions = np.array([rng.choice(np.flatnonzero(mask[0])) for mask in obs_d["action_mask"]])
        actions[rng.random(n_envs) < 0.1] = kwargs.get("max_devices", kwargs["n_devices"])
        obs_b, rew_b, done_b, info_b = batched.step(actions)
        obs_d, rew_d, done_d, info_d = dummy.step(actions)
        assert_same_obs(obs_b, obs_d)
        np.testing.assert_array_equal(rew_b, rew_d)
        np.testing.assert_array_equal(done_b, done_d)
        for ib, id_ in zip(info_b, info_d, strict=True):
            assert ib["invalid_actions"] == id_["invalid_actions"]
            assert ib["energy_step_j"] == id_["energy_step_j"]
        for i in np.flatnonzero(done_d):
            finished += 1
            for key in SUMMARY_KEYS + ("routes", "route_lengths_m", "battery_left_j", "storage_left_mb"):
                assert info_b[i][key] == info_d[i][key], key
            assert info_b[i]["episode"]["r"] == info_d[i]["episode"]["r"]
            assert info_b[i]["episode"]["l"] == info_d[i]["episode"]["l"]
            assert_same_obs(info_b[i]["terminal_observation"], info_d[i]["terminal_observation"])
    assert finished >= n_envs


def test_explicit_instance_option_and_bad_input():
    env = DataCollectionVecEnv(2, n_devices=3, n_uavs=1)
    instance = UavDataCollectionEnv(n_devices=3, n_uavs=1).sample_instance(seed=3)
    env.set_options({"instance": instance})
    obs = env.reset()
    np.testing.assert_allclose(obs["nodes"][0, :, 0:2], instance["devices_xy"] / 1000.0, rtol=1e-6)
    with pytest.raises(ValueError, match="one stop per sub-env"):
        env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="sequential only"):
        DataCollectionVecEnv(2, n_devices=3, construction="parallel")
    with pytest.raises(ValueError, match="n_envs must be an integer"):
        DataCollectionVecEnv(0, n_devices=3)
    env.set_options({"bogus": 1})
    with pytest.raises(ValueError, match="bogus"):
        env.reset()


def test_symmetric_sub_envs_see_one_instance_and_price_it_the_same():
    """Sub-envs reset with one seed under different symmetries: the coordinates they observe are the symmetries of one
    instance, and the same stops give the same energy, step for step (distances are kept)."""
    kwargs = {"n_devices": 10, "n_uavs": 2, "area_m": 600.0}
    env = DataCollectionVecEnv(8, symmetries=list(range(8)), **kwargs)
    set_reset_seeds(env, [11] * 8)  # as T-GRPO starts a group
    obs = env.reset()
    instance = UavDataCollectionEnv(**kwargs).sample_instance(seed=11)
    for k in range(8):
        expected = dihedral(instance["devices_xy"], 600.0, k) / 600.0
        np.testing.assert_allclose(obs["nodes"][k, :, 0:2], expected, rtol=1e-6, atol=1e-7)
    rng = np.random.default_rng(3)
    done = np.zeros(8, dtype=bool)
    while not done.all():
        allowed = np.flatnonzero(obs["action_mask"][0])
        np.testing.assert_array_equal(obs["action_mask"], np.repeat(obs["action_mask"][:1], 8, axis=0))
        obs, rewards, terminated, infos = env.step(np.full(8, rng.choice(allowed)))
        np.testing.assert_allclose(rewards, rewards[0], rtol=1e-9)
        done |= terminated
    np.testing.assert_allclose([info["energy_j"] for info in infos], infos[0]["energy_j"], rtol=1e-9)
    assert all(info["routes"] == infos[0]["routes"] for info in infos)
    with pytest.raises(ValueError, match="symmetries must be 2 integers in \\[0, 8\\)"):
        DataCollectionVecEnv(2, symmetries=[0, 8], n_devices=3)
    with pytest.raises(ValueError, match="symmetries must be 2 integers"):
        DataCollectionVecEnv(2, symmetries=[0], n_devices=3)
