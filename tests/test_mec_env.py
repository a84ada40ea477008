"""Tests of ``armait/UavMec-v0`` (envs/mec.py) and its physics (envs/mec_model.py)."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import armait_envs  # noqa: F401 - registers the armait/ ids
from armait_envs.mec import UavMecEnv
from armait_envs.mec_model import slot_costs

# The paper's constants (Table I), written out here so the tests do not read them from the env.
B, P_TR, Z, T_MAX, KAPPA = 10e6, 0.1, 75.0, 1.0, 1e-28
SIGMA2_W = 1e-3 * 10 ** (-90 / 10)  # -90 dBm
ALPHA = 1.42e-4 * 2.2846 / SIGMA2_W
KB = 8 * 1024


def hand_rate(horizontal_m: float) -> float:
    return B * math.log2(1.0 + ALPHA * P_TR / (Z**2 + horizontal_m**2))


def mean_local_energy(low: float = 2e9, high: float = 2e10) -> float:
    """E[k F^3 / T^2] for F ~ U[low, high], integrated by hand: k (high^4 - low^4) / (4 (high - low) T^2)."""
    return KAPPA * (high**4 - low**4) / (4.0 * (high - low)) / T_MAX**2


def one_slot_instance(ue_xy, uav_xy, task_kb, task_cycles):
    return {
        "ue_xy": np.asarray(ue_xy, dtype=float),
        "uav_xy": np.asarray(uav_xy, dtype=float),
        "task_kb": np.asarray([task_kb], dtype=float),
        "task_cycles": np.asarray([task_cycles], dtype=float),
    }


def test_check_env_and_registration():
    check_env(UavMecEnv(n_ues=20, n_slots=5))
    env = gym.make("armait/UavMec-v0", n_ues=12, max_ues=16, n_slots=3)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (4, 2)
    np.testing.assert_allclose(env.action_space.low[0], [-np.pi, 0.0], rtol=1e-6)
    np.testing.assert_allclose(env.action_space.high[0], [np.pi, 30.0], rtol=1e-6)
    assert UavMecEnv.N_STATIC_NODE_FEATURES == 2


def test_hand_computed_offload_and_local_energy():
    """UE 0 straight under the UAV offloads; UE 1 (268 m away) is out of the 75 m coverage and computes locally."""
    env = UavMecEnv(n_ues=2, n_uavs=1, n_slots=1)
    instance = one_slot_instance([[200.0, 200.0], [10.0, 10.0]], [[200.0, 200.0]], [50.0, 20.0], [1e10, 2e9])
    obs, _ = env.reset(options={"instance": instance})
    np.testing.assert_array_equal(obs["nodes"][:, 4], [1.0, 0.0])
    _, reward, terminated, _, info = env.step(np.zeros((1, 2)))

    rate = hand_rate(0.0)
    assert rate == pytest.approx(124.94e6, rel=1e-3)  # ~125 Mb/s below the UAV (reference notes)
    e_offload = P_TR * 50 * KB / rate
    assert e_offload == pytest.approx(3.278e-4, rel=1e-3)
    e_local = KAPPA * (2e9) ** 3 / T_MAX**2
    assert e_local == pytest.approx(0.8)

    np.testing.assert_array_equal(env.last_assignment, [0, -1])
    assert info["n_offloaded"] == 1 and info["n_local"] == 1
    assert info["energy_offload_j"] == pytest.approx(e_offload, rel=1e-12)
    assert info["energy_local_j"] == pytest.approx(e_local, rel=1e-12)
    assert info["energy_step_j"] == pytest.approx(e_offload + e_local, rel=1e-12)
    assert reward == pytest.approx(-(e_offload + e_local) / (2 * mean_local_energy()), rel=1e-12)
    assert terminated and info["episode_energy_j"] == pytest.approx(e_offload + e_local, rel=1e-12)
    assert info["episode_all_local_energy_j"] == pytest.approx(KAPPA * 1e30 + e_local, rel=1e-12)


def test_coverage_edge_and_offset_rate():
    """74 m away is inside R^max = 75 tan(pi/4) = 75 m, 76 m is outside."""
    env = UavMecEnv(n_ues=2, n_uavs=1, n_slots=1)
    instance = one_slot_instance([[174.0, 100.0], [100.0, 176.0]], [[100.0, 100.0]], [30.0, 30.0], [1e10, 1e10])
    env.reset(options={"instance": instance})
    _, _, _, _, info = env.step(np.zeros((1, 2)))
    np.testing.assert_array_equal(env.last_assignment, [0, -1])
    assert info["energy_offload_j"] == pytest.approx(P_TR * 30 * KB / hand_rate(74.0), rel=1e-12)
    assert hand_rate(75.0) == pytest.approx(115e6, rel=1e-2)  # ~115 Mb/s at the coverage edge


def test_slot_costs_match_scalar_formulas():
    rng = np.random.default_rng(3)
    ue_xy, uav_xy = rng.uniform(0, 200, (9, 2)), rng.uniform(0, 200, (3, 2))
    bits, cycles = rng.uniform(0, 50 * KB, 9), rng.uniform(2e9, 6e10, 9)
    distance = np.linalg.norm(ue_xy[:, None] - uav_xy[None], axis=2)
    costs = slot_costs(
        distance, bits, cycles, coverage_radius=75.0, altitude=Z, bandwidth=B, tx_power=P_TR, alpha=ALPHA,
        t_max=T_MAX, kappa=KAPPA, cpu_exponent=3.0, f_max=5e10,
    )  # fmt: skip
    for i in range(9):
        e_local = KAPPA * cycles[i] ** 3 / T_MAX**2
        assert costs.energy_local[i] == pytest.approx(e_local, rel=1e-12)
        for j in range(3):
            horizontal = math.dist(ue_xy[i], uav_xy[j])
            rate = hand_rate(horizontal)
            f_c = cycles[i] / (T_MAX - bits[i] / rate)
            assert costs.energy_offload[i, j] == pytest.approx(P_TR * bits[i] / rate, rel=1e-12)
            assert costs.cpu_frequency[i, j] == pytest.approx(f_c, rel=1e-12)
            expected = horizontal <= 75.0 and f_c <= 5e10 and e_local > P_TR * bits[i] / rate
            assert bool(costs.candidate[i, j]) == expected


def test_moves_boundary_rejection_and_penalty():
    env = UavMecEnv(n_ues=3, n_uavs=2, n_slots=2)
    instance = {
        "ue_xy": np.array([[390.0, 390.0], [395.0, 395.0], [380.0, 380.0]]),
        "uav_xy": np.array([[5.0, 200.0], [100.0, 100.0]]),
        "task_kb": np.full((2, 3), 20.0),
        "task_cycles": np.full((2, 3), 1e10),
    }
    env.reset(options={"instance": instance})
    # UAV 0 would fly to x = -25 (rejected, hovers); UAV 1 flies 20 m north.
    _, reward, _, _, info = env.step(np.array([[np.pi, 30.0], [np.pi / 2, 20.0]]))
    np.testing.assert_allclose(info["uav_xy"], [[5.0, 200.0], [100.0, 120.0]], atol=1e-9)
    assert info["boundary_violations"] == 1
    assert info["n_offloaded"] == 0  # every UE is far from both UAVs
    scale = 3 * mean_local_energy()
    assert reward == pytest.approx(-(3 * KAPPA * 1e30 + 100.0) / scale, rel=1e-12)
    # Distances beyond d_max are clipped to d_max = 30 m.
    _, _, terminated, _, info = env.step(np.array([[0.0, 500.0], [0.0, 0.0]]))
    np.testing.assert_allclose(info["uav_xy"], [[35.0, 200.0], [100.0, 120.0]], atol=1e-9)
    assert terminated and info["episode_boundary_violations"] == 1


def test_float32_move_onto_the_wall_is_applied():
    """A float32 action ending exactly on the boundary is not rejected because of cos/sin rounding."""
    env = UavMecEnv(n_ues=1, n_uavs=1, n_slots=1, d_max=50.0)
    env.reset(options={"instance": one_slot_instance([[0.0, 0.0]], [[370.0, 370.0]], [10.0], [2e9])})
    action = np.array([[math.pi / 4, 30.0 * math.sqrt(2.0)]], dtype=np.float32)  # y overshoots 400 by ~6e-7 m
    _, _, _, _, info = env.step(action)
    assert info["boundary_violations"] == 0
    np.testing.assert_allclose(info["uav_xy"], [[400.0, 400.0]], atol=1e-5)
    assert np.all(info["uav_xy"] <= 400.0)


def test_uav_energy_follows_propulsion_power():
    """Hover draws P_o + P_s = 168.49 W; 30 m/s level flight about 361 W (eq. 51, reference notes)."""
    env = UavMecEnv(n_ues=2, n_uavs=2, n_slots=1)
    instance = one_slot_instance([[0.0, 0.0], [1.0, 1.0]], [[100.0, 100.0], [200.0, 200.0]], [10, 10], [2e9, 2e9])
    env.reset(options={"instance": instance})
    obs, _, _, _, _ = env.step(np.array([[0.0, 0.0], [0.0, 30.0]]))
    v = 30.0
    x = v**2 / (2 * 4.03**2)
    p_30 = (
        79.86 * (1 + 3 * v**2 / 120.0**2)
        + 88.63 * math.sqrt(math.sqrt(1 + x**2) - x)
        + 0.5 * math.pi * 0.6 * 1.25 * 0.05 * 0.4**2 * v**3
    )
    assert p_30 == pytest.approx(361.0, rel=2e-3)
    np.testing.assert_allclose(env.uav_energy, [1e6 - (79.86 + 88.63), 1e6 - p_30], rtol=1e-12)
    np.testing.assert_allclose(obs["uavs"][:, 2], env.uav_energy / 1e6, rtol=1e-6)


def test_determinism_and_sample_instance():
    a, b, c = UavMecEnv(n_ues=15, n_slots=8), UavMecEnv(n_ues=15, n_slots=8), UavMecEnv(n_ues=15, n_slots=8)
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    obs_c, _ = c.reset(options={"instance": a.sample_instance(7)})
    for key, value in a.sample_instance(7).items():
        np.testing.assert_array_equal(a.instance[key], value)
    actions = np.random.default_rng(0).uniform(a.action_space.low, a.action_space.high, size=(8, 4, 2))
    for action in actions:
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
            np.testing.assert_array_equal(obs_a[key], obs_c[key])
        obs_a, r_a, *_ = a.step(action)
        obs_b, r_b, *_ = b.step(action)
        obs_c, r_c, *_ = c.step(action)
        assert r_a == r_b == r_c
    assert not np.array_equal(a.sample_instance(7)["ue_xy"], a.sample_instance(8)["ue_xy"])


def test_observation_contents_padding_and_totals():
    env = UavMecEnv(n_ues=10, n_uavs=2, n_slots=4, max_ues=16)
    obs, _ = env.reset(seed=5)
    instance = env.instance
    assert obs["nodes"].shape == (16, 5) and obs["nodes"].dtype == np.float32
    np.testing.assert_array_equal(obs["node_mask"], [1.0] * 10 + [0.0] * 6)
    np.testing.assert_array_equal(obs["nodes"][10:], 0.0)
    np.testing.assert_allclose(obs["nodes"][:10, :2], instance["ue_xy"] / 400.0, rtol=1e-6)
    totals = dict.fromkeys(("energy_step_j", "energy_local_j", "energy_offload_j", "n_offloaded", "n_local"), 0.0)
    for t in range(4):
        assert obs["step"][0] == t
        np.testing.assert_allclose(obs["nodes"][:10, 2], instance["task_kb"][t] / 50.0, rtol=1e-6)
        np.testing.assert_allclose(obs["nodes"][:10, 3], instance["task_cycles"][t] / 2e10, rtol=1e-6)
        distance = np.linalg.norm(instance["ue_xy"][:, None] - env.uav_xy[None], axis=2)
        np.testing.assert_array_equal(obs["nodes"][:10, 4], (distance <= 75.0).any(axis=1))
        np.testing.assert_allclose(obs["uavs"][:, :2], env.uav_xy / 400.0, rtol=1e-6)
        obs, _, terminated, truncated, info = env.step(np.zeros((2, 2)))
        assert terminated == (t == 3) and not truncated
        for key in totals:
            totals[key] += info[key]
    np.testing.assert_array_equal(obs["nodes"][:, 2:4], 0.0)  # no task follows the last slot
    for key, value in totals.items():
        # The slot's energy_step_j adds up to the episode's episode_energy_j.
        assert info[f"episode_{key.replace('_step', '')}"] == pytest.approx(value, rel=1e-12)
    assert info["episode_energy_per_ue_slot_j"] == pytest.approx(totals["energy_step_j"] / 40, rel=1e-12)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 2)))


def test_default_reward_scale_makes_all_local_slots_about_minus_one():
    env = UavMecEnv(matching="local")
    assert env.reward_scale == pytest.approx(100 * mean_local_energy(), rel=1e-12)
    env.reset(seed=0)
    rewards = [env.step(np.zeros((4, 2)))[1] for _ in range(60)]
    assert np.mean(rewards) == pytest.approx(-1.0, abs=0.05)


@pytest.mark.parametrize("matching", ["greedy", "min_cost"])
def test_two_hundred_ues_run(matching):
    env = UavMecEnv(n_ues=200, n_slots=60 if matching == "greedy" else 4, matching=matching)
    obs, _ = env.reset(seed=2)
    terminated = False
    while not terminated:
        obs, reward, terminated, _, info = env.step(env.action_space.sample())
        assert np.isfinite(reward) and env.observation_space.contains(obs)
    assert info["episode_n_offloaded"] + info["episode_n_local"] == 200 * env.n_slots
    assert info["episode_energy_j"] <= info["episode_all_local_energy_j"]


@pytest.mark.parametrize(
    ("kwargs", "fragments"),
    [
        ({"n_ues": 0}, ["n_ues", "0"]),
        ({"n_uavs": 2.5}, ["n_uavs", "2.5"]),
        ({"d_max": -5.0}, ["d_max", "-5.0"]),
        ({"theta_max": 2.0}, ["theta_max", "2.0"]),
        ({"v_max": -1}, ["v_max", "-1"]),
        ({"noise_dbm": float("nan")}, ["noise_dbm", "nan"]),
        ({"reward_scale": 0.0}, ["reward_scale", "0.0"]),
        ({"task_kb_low": 60.0}, ["task_kb_low", "60.0"]),
        ({"task_cycles_low": 3e10}, ["task_cycles_low", repr(3e10)]),
        ({"max_ues": 50}, ["max_ues", "50"]),
        ({"matching": "hungarian"}, ["matching", "hungarian"]),
    ],
)
def test_bad_configuration_names_parameter_and_value(kwargs, fragments):
    with pytest.raises(ValueError) as error:
        UavMecEnv(**kwargs)
    for fragment in fragments:
        assert fragment in str(error.value)


def test_bad_instances_options_and_actions():
    env = UavMecEnv(n_ues=3, n_uavs=2, n_slots=2)
    good = env.sample_instance(0)
    cases = [
        ({**good, "depot_xy": np.zeros(2)}, "depot_xy"),
        ({k: v for k, v in good.items() if k != "task_kb"}, "task_kb"),
        ({**good, "ue_xy": np.zeros((4, 2))}, "ue_xy"),
        ({**good, "uav_xy": np.array([[10.0, 10.0], [500.0, 10.0]])}, "uav_xy"),
        ({**good, "task_cycles": -good["task_cycles"]}, "task_cycles"),
        ({**good, "task_kb": np.full((2, 3), np.nan)}, "task_kb"),
    ]
    for instance, key in cases:
        with pytest.raises(ValueError, match=key):
            env.reset(options={"instance": instance})
    with pytest.raises(ValueError, match="starts"):
        env.reset(options={"starts": 1})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="action"):
        env.step(np.full((2, 2), np.inf))


def test_instances_with_fewer_ues_pad_up_to_max_ues():
    env = UavMecEnv(n_ues=10, n_uavs=2, n_slots=3, max_ues=16)
    instance = UavMecEnv(n_ues=7, n_uavs=2, n_slots=3).sample_instance(1)
    obs, _ = env.reset(options={"instance": instance})
    assert env.n_ues == 7 and env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs["node_mask"], [1.0] * 7 + [0.0] * 9)
    assert env.reward_scale == pytest.approx(7 * mean_local_energy(), rel=1e-12)
    for _ in range(3):
        obs, _, terminated, _, info = env.step(np.zeros((2, 2)))
        assert info["n_offloaded"] + info["n_local"] == 7
    assert terminated and info["episode_energy_per_ue_slot_j"] == pytest.approx(info["episode_energy_j"] / 21)
    too_many = UavMecEnv(n_ues=17, n_uavs=2, n_slots=3).sample_instance(1)
    with pytest.raises(ValueError, match="ue_xy"):
        env.reset(options={"instance": too_many})
    with pytest.raises(ValueError, match="task_kb"):
        env.reset(options={"instance": {**instance, "task_kb": np.ones((3, 8))}})
    obs, _ = env.reset(seed=0)
    assert env.n_ues == 10 and obs["node_mask"].sum() == 10


def test_params_are_the_constructors_one_declaration_and_match_the_docs():
    env = UavMecEnv()
    assert env.config == {**{param.name: param.default for param in UavMecEnv.PARAMS}, "matching": "greedy"}
    assert UavMecEnv(n_ues=7, matching="local").config["n_ues"] == 7
    with pytest.raises(ValueError, match=r"unknown UavMecEnv parameter\(s\) \['n_users'\]"):
        UavMecEnv(n_users=7)
    with pytest.raises(ValueError, match="theta_max must be <= 1.5708, got 2.0"):
        UavMecEnv(theta_max=2.0)
    with pytest.raises(TypeError):
        UavMecEnv(100)  # type: ignore[misc]  # keywords only: a positional number would be no parameter's
    made = gym.make("armait/UavMec-v0", n_ues=5, n_slots=3).unwrapped
    assert (made.n_ues, made.n_slots) == (5, 3)
    table = (Path(__file__).resolve().parents[1] / "docs" / "mec.md").read_text()
    for param in UavMecEnv.PARAMS:
        default = "None" if param.default is None else f"{param.default:g}"
        assert f"| `{param.name}` | {default} |" in table, param.name


def test_render_rgb_array_and_bad_render_mode():

    env = UavMecEnv(n_ues=10, n_uavs=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="render_mode must be one of"):
        UavMecEnv(render_mode="human")
