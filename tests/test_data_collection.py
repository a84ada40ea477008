"""Tests of ``armait/UavDataCollection-v0``: API, hand-worked energies, invariants, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env

import armait_envs  # noqa: F401  (registers the ids)
from armait_envs.data_collection import UavDataCollectionEnv

ENV_ID = "armait/UavDataCollection-v0"
PARALLEL = {"construction": "parallel"}


def masked_random_action(obs: dict[str, np.ndarray], rng: np.random.Generator, p_depot: float = 0.05) -> np.ndarray:
    action = []
    for row in obs["action_mask"]:
        devices = np.flatnonzero(row[1:]) + 1
        if len(devices) and (rng.random() > p_depot or not row[0]):
            action.append(int(rng.choice(devices)))
        else:
            action.append(0)
    return np.array(action)


def run_episode(env: gym.Env, seed: int, policy_seed: int) -> tuple[list[float], dict]:
    rng = np.random.default_rng(policy_seed)
    obs, _ = env.reset(seed=seed)
    rewards, done, info = [], False, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(masked_random_action(obs, rng))
        rewards.append(reward)
        done = terminated or truncated
    return rewards, info


@pytest.mark.parametrize("construction", ["sequential", "parallel"])
def test_check_env_passes(construction):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # SB3 only remarks that the token arrays are 2-D
        check_env(UavDataCollectionEnv(n_devices=20, n_uavs=3, construction=construction))


def test_registered_and_spaces():
    env = gym.make(ENV_ID, n_devices=30, n_uavs=2, max_devices=40, **PARALLEL)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.action_space.nvec.tolist() == [41, 41]
    assert obs["nodes"].shape == (40, 4) and obs["node_mask"].sum() == 30
    assert not obs["action_mask"][:, 31:].any() and obs["action_mask"][:, 0].all()
    assert env.unwrapped.action_masks().shape == (2 * 41,)


def test_sequential_is_the_default_and_observes_the_current_uav():
    env = gym.make(ENV_ID, n_devices=30, n_uavs=2, max_devices=40)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.action_space.n == 41
    assert obs["uavs"].shape == (1, 5) and obs["action_mask"].shape == (1, 41)
    # Grounded with devices to serve: the depot is not allowed (every UAV that takes off serves a device).
    assert obs["action_mask"][0, 0] == 0.0 and obs["action_mask"][0, 1:31].all()
    assert obs["uavs"][0, 4] == pytest.approx(0.5)  # one of the two UAVs still waits on the ground


def test_sequential_hands_over_to_the_next_uav():
    env = UavDataCollectionEnv(n_devices=2, n_uavs=2)
    obs, _ = env.reset(options={"instance": two_device_instance()})
    obs, _, _, _, _ = env.step(1)  # UAV 0 collects A
    assert obs["action_mask"][0].tolist() == [1.0, 0.0, 1.0]  # airborne and not the last UAV: may return
    obs, _, terminated, _, _ = env.step(0)  # UAV 0 flies home; UAV 1 takes over at the depot
    assert not terminated and env.current == 1 and obs["uavs"][0, 4] == 0.0
    assert obs["action_mask"][0].tolist() == [0.0, 0.0, 1.0]  # the last UAV serves what it can
    _, _, terminated, _, info = env.step(2)
    assert terminated and info["routes"] == [[0], [1]] and info["uncollected"] == 0


@pytest.mark.parametrize("action", [1.5, float("nan"), "1", None])
def test_non_integer_actions_are_invalid_not_truncated(action):
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1)
    env.reset(options={"instance": two_device_instance()})
    _, _, terminated, _, info = env.step(np.array([action], dtype=object))
    assert info["invalid_actions"] == 1 and env.collected.sum() == 0


def test_sequential_and_parallel_price_a_plan_alike():
    instance = UavDataCollectionEnv(n_devices=25, n_uavs=3).sample_instance(seed=4)
    routes = [list(range(0, 9)), list(range(9, 25))]
    parallel = UavDataCollectionEnv(n_devices=25, n_uavs=3, **PARALLEL).replay_routes(routes, instance=instance)
    sequential = UavDataCollectionEnv(n_devices=25, n_uavs=3)
    obs, _ = sequential.reset(options={"instance": instance})
    info, total = {}, 0.0
    for route in routes:
        for device in route:
            _, reward, _, _, info = sequential.step(device + 1)
            total += reward
        if route is not routes[-1]:
            _, reward, _, _, info = sequential.step(0)
            total += reward
    assert info["energy_j"] == pytest.approx(parallel["energy_j"], rel=1e-12)
    assert info["routes"][:2] == parallel["routes"][:2]
    assert total == pytest.approx(-info["energy_j"] / sequential.reward_scale_j, rel=1e-12)


def test_same_seed_same_instance_and_episode():
    env_a, env_b = gym.make(ENV_ID, n_devices=40), gym.make(ENV_ID, n_devices=40)
    obs_a, _ = env_a.reset(seed=7)
    obs_b, _ = env_b.reset(seed=7)
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    np.testing.assert_array_equal(env_a.unwrapped.sample_instance(7)["devices_xy"], env_a.unwrapped.devices_xy)
    rewards_a, info_a = run_episode(env_a, seed=7, policy_seed=3)
    rewards_b, info_b = run_episode(env_b, seed=7, policy_seed=3)
    assert rewards_a == rewards_b and info_a["routes"] == info_b["routes"]
    other, _ = gym.make(ENV_ID, n_devices=40).reset(seed=8)
    assert not np.array_equal(other["nodes"], obs_a["nodes"])


def two_device_instance() -> dict[str, np.ndarray]:
    # Depot (100, 100); A at distance 50 from it, B at distance 40 from A and 30 from the depot.
    return {
        "depot_xy": np.array([100.0, 100.0]),
        "devices_xy": np.array([[130.0, 140.0], [130.0, 100.0]]),
        "data_mb": np.array([1.0, 0.5]),
    }


def test_hand_worked_two_device_energy():
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1)
    env.reset(options={"instance": two_device_instance()})
    _, _, terminated, _, _ = env.step(np.array([1]))
    assert not terminated
    _, reward, terminated, _, info = env.step(np.array([2]))
    assert terminated  # every device collected: the UAV flies home in the same step
    # Flight: 75 W / 10 m/s = 7.5 J/m over 50 + 40 + 30 m, plus a 20 m climb and a 20 m descent: 7.5 * 160 = 1200 J.
    assert info["energy_flight_j"] == pytest.approx(1200.0)
    # Hover at A (1 MB): t_col = 1 s, t_ch = 0.5 W * 1 s / 50 W = 0.01 s -> 50 * 1.01 + 50 * 0.01 + 0.5 * 1 = 51.5 J.
    # Hover at B (0.5 MB): t_col = 0.5 s, t_ch = 0.005 s -> 50 * 0.505 + 50 * 0.005 + 0.5 * 0.5 = 25.75 J.
    assert info["energy_hover_j"] == pytest.approx(77.25)
    assert info["energy_j"] == pytest.approx(1277.25)
    assert info["energy_wh"] == pytest.approx(1277.25 / 3600.0)
    assert info["routes"] == [[0, 1]] and info["uncollected"] == 0
    assert info["route_lengths_m"] == [pytest.approx(120.0)]
    # Last step: A -> B (300 J), hover at B (25.75 J), B -> depot and descent (7.5 * 50 = 375 J).
    assert reward == pytest.approx(-(300.0 + 25.75 + 375.0) / 1000.0)


def test_conflict_goes_to_lower_index_and_is_counted():
    env = UavDataCollectionEnv(n_devices=2, n_uavs=2, **PARALLEL)
    env.reset(options={"instance": two_device_instance()})
    _, _, _, _, info = env.step(np.array([1, 1]))
    assert info["conflicts"] == 1
    assert env.routes == [[0], []]
    assert env.airborne.tolist() == [True, False]


def test_forbidden_action_becomes_return_and_is_counted():
    env = UavDataCollectionEnv(n_devices=2, n_uavs=2, **PARALLEL)
    env.reset(options={"instance": two_device_instance()})
    env.step(np.array([1, 0]))  # UAV 0 collects A; UAV 1 ends its (empty) route
    _, _, terminated, _, info = env.step(np.array([1, 2]))  # A is collected: forbidden for UAV 0; UAV 1 is home
    assert info["invalid_actions"] == 2
    assert terminated and info["uncollected"] == 1
    assert info["penalty_j"] == pytest.approx(env.uncollected_penalty_j)


def test_battery_mask_matches_hand_check():
    # 20 J of battery cannot even cover a climb (300 J): nothing but the depot is allowed.
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1, battery_mah=0.5, battery_v=11.1, **PARALLEL)
    obs, _ = env.reset(options={"instance": two_device_instance()})
    assert obs["action_mask"].tolist() == [[1.0, 0.0, 0.0]]
    # Storage smaller than A's data but larger than B's: only B.
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1, storage_mb=0.7, **PARALLEL)
    obs, _ = env.reset(options={"instance": two_device_instance()})
    assert obs["action_mask"].tolist() == [[1.0, 0.0, 1.0]]


def naive_mask(env: UavDataCollectionEnv) -> np.ndarray:
    """Per UAV and device, in plain Python floats, straight from the model's formulas; in sequential mode the current
    UAV's row with the depot rule (allowed when airborne and not last, or when no device is feasible)."""
    per_m = 75.0 / 10.0
    climb = per_m * 20.0
    mask = np.zeros((env.n_uavs, env.max_devices + 1), dtype=bool)
    for k in range(env.n_uavs):
        mask[k, 0] = True
        if not env.active[k]:
            continue
        for i in range(env.n_devices):
            if env.collected[i] or env.data_mb[i] > env.storage_mb[k]:
                continue
            out = per_m * math.dist(env.uav_xy[k], env.devices_xy[i]) + (0.0 if env.airborne[k] else climb)
            t_col = env.data_mb[i]
            hover = 50.0 * (t_col + 0.01 * t_col) + 50.0 * 0.01 * t_col + 0.5 * t_col
            home = per_m * math.dist(env.devices_xy[i], env.depot_xy) + climb
            mask[k, i + 1] = out + hover + home <= env.battery_left_j[k] + 1e-9
    if env.sequential:
        k = min(env.current, env.n_uavs - 1)
        row = mask[k : k + 1].copy()
        row[0, 0] = not row[0, 1:].any() or (bool(env.airborne[k]) and k < env.n_uavs - 1)
        return row
    return mask


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_devices=st.integers(1, 25),
    n_uavs=st.integers(1, 4),
    storage=st.floats(0.5, 20.0),
    battery_mah=st.floats(5.0, 400.0),
    p_depot=st.floats(0.0, 0.3),
    construction=st.sampled_from(["sequential", "parallel"]),
)
def test_invariants_under_random_masked_play(seed, n_devices, n_uavs, storage, battery_mah, p_depot, construction):
    env = UavDataCollectionEnv(
        n_devices=n_devices,
        n_uavs=n_uavs,
        storage_mb=storage,
        battery_mah=battery_mah,
        area_m=300.0,
        construction=construction,
    )
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    done, info, total_reward = False, {}, 0.0
    while not done:
        np.testing.assert_array_equal(obs["action_mask"].astype(bool), naive_mask(env))
        obs, reward, done, truncated, info = env.step(masked_random_action(obs, rng, p_depot))
        assert not truncated
        total_reward += reward
        assert (env.storage_mb >= -1e-9).all() and (env.battery_left_j >= -1e-6).all()
        assert info["energy_step_j"] >= 0.0
    visits = [d for route in info["routes"] for d in route]
    assert len(visits) == len(set(visits)) == n_devices - info["uncollected"]
    assert env.collected.sum() == len(visits)
    assert info["energy_flight_j"] >= 0.0 and info["energy_hover_j"] >= 0.0
    assert info["invalid_actions"] == 0
    np.testing.assert_allclose(env.uav_xy, np.tile(env.depot_xy, (n_uavs, 1)))
    assert not env.active.any() and not env.airborne.any()
    expected = -(info["energy_j"] + info["penalty_j"]) / env.reward_scale_j
    assert total_reward == pytest.approx(expected, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"n_devices": 0}, "n_devices must be >= 1, got 0"),
        ({"n_devices": 2.5}, "n_devices must be an integer, got 2.5"),
        ({"storage_mb": -1.0}, "storage_mb must be > 0, got -1.0"),
        ({"area_m": 0.0}, "area_m must be > 0, got 0.0"),
        ({"speed_mps": float("nan")}, "speed_mps must be finite"),
        ({"n_devices": 10, "max_devices": 5}, "max_devices must be >= n_devices=10, got 5"),
        ({"data_mb_low": 2.0, "data_mb_high": 1.0}, "data_mb_high must be >= data_mb_low=2.0, got 1.0"),
        ({"n_uavs": "4"}, "n_uavs must be a number, got '4'"),
        ({"bogus": 1}, "unknown UavDataCollectionEnv parameter(s) ['bogus']"),
    ],
)
def test_bad_configuration_names_parameter_and_value(kwargs, fragment):
    with pytest.raises(ValueError) as excinfo:
        UavDataCollectionEnv(**kwargs)
    assert fragment in str(excinfo.value)


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        ({"seed": 3}, "unknown option key(s) ['seed']"),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [[1, 1]]}}, "missing key(s) ['data_mb']"),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [[1, 1]], "data_mb": [1.0], "x": 1}}, "['x']"),
        (
            {"instance": {"depot_xy": [0, 0, 0], "devices_xy": [[1, 1]], "data_mb": [1.0]}},
            "'depot_xy'] must have shape",
        ),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [1, 1], "data_mb": [1.0]}}, "'devices_xy'] must have shape"),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [[1, 1]], "data_mb": [1.0, 2.0]}}, "'data_mb'] must have"),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [[1, 1]], "data_mb": [-1.0]}}, "'data_mb'] must be > 0"),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [[1, 5000]], "data_mb": [1.0]}}, "must lie in [0, area_m"),
        ({"instance": {"depot_xy": [0, 0], "devices_xy": [["a", 1]], "data_mb": [1.0]}}, "must be a numeric array"),
        ({"instance": "nope"}, "instance must be a mapping"),
    ],
)
def test_bad_reset_options_raise(options, fragment):
    env = UavDataCollectionEnv(n_devices=3, n_uavs=1)
    with pytest.raises(ValueError) as excinfo:
        env.reset(options=options)
    assert fragment in str(excinfo.value)


def test_bad_action_shape_raises():
    env = UavDataCollectionEnv(n_devices=3, n_uavs=2, **PARALLEL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must have 2 entries"):
        env.step(np.array([0, 0, 0]))


def test_smaller_instance_in_padded_env():
    env = UavDataCollectionEnv(n_devices=10, n_uavs=2, max_devices=16)
    obs, _ = env.reset(options={"instance": two_device_instance()})
    assert obs["node_mask"].tolist() == [1.0, 1.0] + [0.0] * 14
    assert not obs["nodes"][2:].any()
    assert obs["action_mask"][:, 3:].sum() == 0


def test_render_rgb_array():
    env = UavDataCollectionEnv(n_devices=5, n_uavs=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_maskable_ppo_never_takes_a_forbidden_action():
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(UavDataCollectionEnv(n_devices=12, n_uavs=2))
    model = MaskablePPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    model.learn(128)
    obs, _ = env.reset(seed=3)
    done, info = False, {}
    while not done:
        action, _ = model.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, _, done, _, info = env.step(action)
    assert info["invalid_actions"] == 0
