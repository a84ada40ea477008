"""Tests of the MEC env's classical baselines (envs/mec_baselines.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import armait_envs  # noqa: F401 - registers the armait/ ids
from armait_envs.baselines import PolicyBaseline
from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import MEC_BASELINES, GreedyMove, KMeansHover, RandomMoves

EPISODE_KEYS = ("episode_energy_j", "episode_n_offloaded", "episode_boundary_violations", "solve_time_s")


def small_env(**kwargs) -> UavMecEnv:
    return UavMecEnv(**{"n_ues": 30, "n_slots": 12, **kwargs})


def test_registry_builds_every_baseline():
    assert set(MEC_BASELINES) == {"all_local", "hover", "random_moves", "kmeans_hover", "greedy_move"}
    for name, make in MEC_BASELINES.items():
        baseline = make()
        assert isinstance(baseline, PolicyBaseline) and baseline.name == name


@pytest.mark.parametrize("name", sorted(MEC_BASELINES))
def test_baselines_are_deterministic_and_bounded_by_all_local(name):
    env = small_env()
    instance = env.sample_instance(3)
    first = MEC_BASELINES[name]().evaluate(env, instance, seed=3)
    second = MEC_BASELINES[name]().evaluate(env, instance, seed=3)
    for key in EPISODE_KEYS:
        assert key in first
    assert first["episode_energy_j"] == second["episode_energy_j"]
    # All-local, computed here from the task trace: k F^3 / T^2 summed over UEs and slots.
    all_local = float(np.sum(1e-28 * instance["task_cycles"] ** 3))
    assert first["episode_energy_j"] <= all_local * (1 + 1e-12)
    if name == "all_local":
        assert first["episode_energy_j"] == pytest.approx(all_local, rel=1e-12)
        assert first["episode_n_offloaded"] == 0


def test_all_local_works_through_gym_make_wrappers():
    env = gym.make("armait/UavMec-v0", n_ues=10, n_slots=3)
    instance = env.unwrapped.sample_instance(0)
    info = MEC_BASELINES["all_local"]().evaluate(env, instance, seed=0)
    assert info["episode_energy_j"] == pytest.approx(float(np.sum(1e-28 * instance["task_cycles"] ** 3)))


def test_random_moves_are_seeded_and_in_the_action_space():
    env = small_env()
    env.reset(seed=0)
    first, second = RandomMoves(), RandomMoves()
    first.reset(env, seed=11)
    second.reset(env, seed=11)
    for _ in range(5):
        action = first.act({}, env)
        assert env.action_space.contains(action)
        np.testing.assert_array_equal(action, second.act({}, env))


def test_kmeans_hover_reaches_weighted_centres_and_hovers():
    """The targets are a fixed point of weighted Lloyd iterations (each is the weighted mean of its UEs)."""
    env = UavMecEnv(n_ues=40, n_uavs=3, n_slots=25)
    instance = env.sample_instance(4)
    # Heavier tasks for the first ten UEs, so the weighting matters.
    instance["task_cycles"][:, :10] *= 3.0
    baseline = KMeansHover()
    info = baseline.evaluate(env, instance, seed=4)
    weights = (1e-28 * instance["task_cycles"] ** 3).mean(axis=0)
    nearest = np.argmin(np.linalg.norm(instance["ue_xy"][:, None] - baseline.targets[None], axis=2), axis=1)
    for k, target in enumerate(baseline.targets):
        members = nearest == k
        centroid = (weights[members, None] * instance["ue_xy"][members]).sum(axis=0) / weights[members].sum()
        np.testing.assert_allclose(target, centroid, atol=1.0)
    # 25 slots of 30 m cover any flight inside the 400 m square (diagonal 566 m).
    np.testing.assert_allclose(info["uav_xy"], baseline.targets, atol=1e-3)
    assert info["episode_boundary_violations"] == 0


def test_greedy_move_stays_inside_and_covers_high_energy_ues():
    env = small_env()
    obs, info = env.reset(seed=2)
    baseline = GreedyMove()
    baseline.reset(env, seed=2)
    for _ in range(env.n_slots):
        action = baseline.act(obs, env)
        assert env.action_space.contains(action)
        obs, _, _, _, info = env.step(action)
        assert info["boundary_violations"] == 0
    assert info["episode_n_offloaded"] > 0


def test_planned_baselines_beat_random_moves_at_the_paper_scale():
    env = UavMecEnv()
    energy = {name: [] for name in ("random_moves", "kmeans_hover", "greedy_move")}
    for seed in range(2):
        instance = env.sample_instance(seed)
        for name in energy:
            energy[name].append(MEC_BASELINES[name]().evaluate(env, instance, seed=seed)["episode_energy_j"])
    assert np.mean(energy["kmeans_hover"]) < np.mean(energy["random_moves"])
    assert np.mean(energy["greedy_move"]) < np.mean(energy["random_moves"])


def test_bad_baseline_arguments():
    with pytest.raises(ValueError, match="n_init"):
        KMeansHover(n_init=0)
    with pytest.raises(ValueError, match="n_headings"):
        GreedyMove(n_headings=0)
    with pytest.raises(ValueError, match="distance_fractions"):
        GreedyMove(distance_fractions=(0.0,))
