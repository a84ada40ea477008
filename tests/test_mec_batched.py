"""Displacement actions (envs/mec_actions.py), the batched greedy matching and ``MecVecEnv`` against the single env."""

from __future__ import annotations

import math

import numpy as np
import pytest

from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions, displacement_moves, displacement_toward
from armait_envs.mec_batched import MecVecEnv
from armait_envs.mec_matching import greedy_matching, greedy_matching_batch
from armait_envs.mec_model import SlotCosts, propulsion_power
from sb3_tgrpo.tgrpo import set_reset_seeds

AREA = np.array([400.0, 400.0])
SMALL = {"n_ues": 12, "n_uavs": 3, "n_slots": 5}


def test_zero_hovers_and_the_unit_disc_spans_every_heading_and_distance():
    uav = np.array([[200.0, 200.0]] * 4)
    action = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, -0.4], [1.0, 1.0]])
    polar, stopped = displacement_moves(action, uav, 30.0, AREA)
    assert polar[0, 1] == 0.0
    np.testing.assert_allclose(polar[1], [0.0, 30.0])
    np.testing.assert_allclose(polar[2], [math.atan2(-0.4, 0.3), 15.0])  # |(0.3, -0.4)| = 0.5 of d_max
    np.testing.assert_allclose(polar[3], [math.pi / 4, 30.0])  # a corner is scaled back onto the disc
    assert not stopped.any()


def test_the_geofence_shortens_a_move_to_the_edge_along_its_heading():
    uav = np.array([[390.0, 100.0], [5.0, 395.0]])
    action = np.array([[1.0, 0.0], [-0.6, 0.8]])  # east from 10 m before the edge; north-west, 5 m from both edges
    polar, stopped = displacement_moves(action, uav, 30.0, AREA)
    np.testing.assert_allclose(polar[0], [0.0, 10.0])
    # delta = 30 (-0.6, 0.8) = (-18, 24): x leaves after 5/18, y after 5/24 of it; the smaller wins: 30 * 5/24.
    np.testing.assert_allclose(polar[1], [math.atan2(0.8, -0.6), 30.0 * 5.0 / 24.0])
    assert stopped.all()


def test_a_geofenced_move_never_violates_and_pays_only_the_distance_flown():
    env = DisplacementActions(UavMecEnv(**SMALL))
    env.reset(seed=3)
    base = env.unwrapped
    base._uav_xy = np.array([[395.0, 200.0], [100.0, 100.0], [200.0, 2.0]])
    energy_before = base.uav_energy
    _, _, _, _, info = env.step(np.array([[1.0, 0.0], [0.0, 0.0], [0.0, -1.0]], dtype=np.float32))
    np.testing.assert_allclose(base.uav_xy, [[400.0, 200.0], [100.0, 100.0], [200.0, 0.0]], atol=1e-9)
    assert info["boundary_violations"] == 0 and info["boundary_stops"] == 2
    flown = np.array([5.0, 0.0, 2.0])
    expected = propulsion_power(flown / base.t_max, **base._propulsion) * base.t_max  # eqs. (51)-(52)
    np.testing.assert_allclose(energy_before - base.uav_energy, expected, rtol=1e-9)


def test_displacement_toward_reaches_a_near_target_and_heads_for_a_far_one():
    uav = np.array([[100.0, 100.0], [100.0, 100.0]])
    action = displacement_toward(uav, np.array([[110.0, 100.0], [100.0, 400.0]]), 30.0)
    np.testing.assert_allclose(action, [[1 / 3, 0.0], [0.0, 1.0]], rtol=1e-6)


def test_a_bad_displacement_is_refused_with_its_field():
    env = DisplacementActions(UavMecEnv(**SMALL))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 2)))


@pytest.mark.parametrize("seed", range(6))
def test_batched_greedy_matching_equals_algorithm_3(seed):
    rng = np.random.default_rng(seed)
    batch, n_ues, n_uavs = 7, 20, 3
    candidate = rng.random((batch, n_ues, n_uavs)) < 0.6
    energy_local = rng.uniform(1.0, 10.0, (batch, n_ues))
    energy_offload = rng.uniform(0.0, 1.0, (batch, n_ues, n_uavs))
    cpu = rng.uniform(1.0, 4.0, (batch, n_ues, n_uavs))
    costs = SlotCosts(candidate, energy_local, energy_offload, cpu, candidate)
    v_max, f_max = 4, 9.0  # both bind, and UEs switch UAVs
    batched = greedy_matching_batch(costs, v_max, f_max)
    for b in range(batch):
        single = SlotCosts(candidate[b], energy_local[b], energy_offload[b], cpu[b], candidate[b])
        np.testing.assert_array_equal(batched[b], greedy_matching(single, v_max, f_max))


def test_batched_greedy_matching_breaks_ties_as_algorithm_3():
    rng = np.random.default_rng(7)
    batch, n_ues, n_uavs = 9, 16, 3
    candidate = rng.random((batch, n_ues, n_uavs)) < 0.7
    # savings on a coarse grid, so many UEs tie on a UAV's list and the lower UE index must come first
    energy_local = rng.integers(2, 5, (batch, n_ues)).astype(float)
    energy_offload = rng.integers(0, 4, (batch, n_ues, n_uavs)) * 0.5
    cpu = rng.integers(1, 4, (batch, n_ues, n_uavs)).astype(float)
    costs = SlotCosts(candidate, energy_local, energy_offload, cpu, candidate)
    v_max, f_max = 3, 7.0
    batched = greedy_matching_batch(costs, v_max, f_max)
    for b in range(batch):
        single = SlotCosts(candidate[b], energy_local[b], energy_offload[b], cpu[b], candidate[b])
        np.testing.assert_array_equal(batched[b], greedy_matching(single, v_max, f_max))


@pytest.mark.parametrize("kwargs", [SMALL, {"n_ues": 30, "n_uavs": 4, "n_slots": 4, "max_ues": 40, "v_max": 3}])
def test_matches_the_single_env_step_for_step(kwargs):
    n_envs = 4
    batched = MecVecEnv(n_envs, **kwargs)
    singles = [DisplacementActions(UavMecEnv(**kwargs)) for _ in range(n_envs)]
    set_reset_seeds(batched, [11, 11, 12, 13])
    obs = batched.reset()
    reference = [env.reset(seed=seed)[0] for env, seed in zip(singles, [11, 11, 12, 13], strict=True)]
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(2 * kwargs["n_slots"]):  # two episodes: the auto-reset draws from each env's own RNG
        for i, single_obs in enumerate(reference):
            for key, value in single_obs.items():
                np.testing.assert_array_equal(obs[key][i], value, err_msg=key)
        actions = rng.uniform(-1.5, 1.5, (n_envs, kwargs["n_uavs"], 2)).astype(np.float32)
        obs, rewards, dones, infos = batched.step(actions)
        for i, env in enumerate(singles):
            single_obs, reward, terminated, _, info = env.step(actions[i])
            assert rewards[i] == pytest.approx(reward, rel=1e-6)
            assert dones[i] == terminated
            assert infos[i]["energy_step_j"] == pytest.approx(info["energy_step_j"], rel=1e-12)
            if terminated:
                finished += 1
                for key, value in infos[i]["terminal_observation"].items():
                    np.testing.assert_array_equal(value, single_obs[key], err_msg=key)
                for key in ("episode_energy_j", "episode_n_offloaded", "episode_boundary_stops"):
                    assert infos[i][key] == pytest.approx(info[key], rel=1e-12), key
                assert infos[i]["episode_boundary_violations"] == info["episode_boundary_violations"] == 0
                single_obs, _ = env.reset()
            reference[i] = single_obs
    assert finished == 2 * n_envs


def test_price_is_what_the_step_charges_and_changes_nothing():
    batched = MecVecEnv(3, **SMALL)
    set_reset_seeds(batched, [5, 5, 5])
    batched.reset()
    rng = np.random.default_rng(1)
    for _ in range(SMALL["n_slots"]):
        actions = rng.uniform(-1.2, 1.2, (3, SMALL["n_uavs"], 2))
        before = {name: getattr(batched, name).copy() for name in ("uav_xy", "uav_energy", "covered", "slot")}
        priced = batched.price(actions)
        for name, value in before.items():
            np.testing.assert_array_equal(getattr(batched, name), value, err_msg=name)
        _, _, _, infos = batched.step(actions)
        np.testing.assert_allclose(priced, [info["energy_step_j"] for info in infos], rtol=1e-12)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="greedy"):
        MecVecEnv(2, matching="min_cost", **SMALL)
    with pytest.raises(ValueError, match="n_envs"):
        MecVecEnv(0, **SMALL)
    env = MecVecEnv(1, **SMALL)
    other = UavMecEnv(**{**SMALL, "n_ues": 5}).sample_instance(seed=0)
    env._options = [{"instance": other}]
    with pytest.raises(ValueError, match="n_ues=12"):
        env.reset()
    env = MecVecEnv(1, **SMALL)
    env.reset()
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full((1, 3, 2), np.inf))
