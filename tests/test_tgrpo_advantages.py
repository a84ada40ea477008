"""Returns and group-relative advantages (eqs. 22-25) and process supervision, on hand-made rewards."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_tgrpo.buffers import (
    GroupRolloutBuffer,
    discounted_returns,
    discounted_reward_to_go,
    group_relative_advantages,
    process_advantages,
    reward_to_go_advantages,
)


def test_group_advantages_hand_worked() -> None:
    # Group 1: R = (1, 2, 3, 6): mean 3, population variance (4 + 1 + 0 + 9) / 4 = 3.5.
    # Group 2: R = (0, 0, 0, 4): mean 1, variance (1 + 1 + 1 + 9) / 4 = 3.
    delta = 0.5
    advantages, std = group_relative_advantages(np.array([1.0, 2.0, 3.0, 6.0, 0.0, 0.0, 0.0, 4.0]), 4, delta)
    s1, s2 = math.sqrt(3.5 + delta), math.sqrt(3.0 + delta)  # eq. 24: delta inside the square root
    expected = [-2 / s1, -1 / s1, 0.0, 3 / s1, -1 / s2, -1 / s2, -1 / s2, 3 / s2]
    np.testing.assert_allclose(advantages, expected, rtol=1e-12)
    np.testing.assert_allclose(std, [s1, s2], rtol=1e-12)


def test_advantages_sum_to_zero_per_group_and_are_scale_free() -> None:
    rng = np.random.default_rng(0)
    returns = rng.normal(size=24)
    advantages, _ = group_relative_advantages(returns, 8, 1e-12)
    np.testing.assert_allclose(advantages.reshape(3, 8).sum(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(advantages.reshape(3, 8).std(axis=1), 1.0, rtol=1e-9)
    scaled, _ = group_relative_advantages(1000.0 * returns - 7.0, 8, 1e-12)
    np.testing.assert_allclose(scaled, advantages, rtol=1e-6)


@pytest.mark.parametrize("value", [0.0, 0.1, -123.456, 1e9])
def test_zero_variance_group_gives_zero_advantage(value: float) -> None:
    returns = np.array([value] * 4 + [1.0, 2.0, 3.0, 4.0])
    advantages, std = group_relative_advantages(returns, 4, 1e-8)
    assert np.all(np.isfinite(advantages)) and np.all(np.isfinite(std))
    assert np.all(advantages[:4] == 0.0)
    assert np.all(advantages[4:] != 0.0)


def test_discounted_returns_stop_at_the_first_done() -> None:
    rewards = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 5.0], [100.0, 7.0]])
    valid = np.array([[True, True], [True, True], [True, False], [False, False]])
    gamma = 0.9
    returns = discounted_returns(rewards, valid, gamma)
    np.testing.assert_allclose(returns, [1 + 0.9 + 0.81, 2 + 1.8])  # eq. 22 over each trajectory's own steps
    to_go = discounted_reward_to_go(rewards, valid, gamma)
    np.testing.assert_allclose(to_go[:, 0], [2.71, 1.9, 1.0, 0.0])
    np.testing.assert_allclose(to_go[:, 1], [3.8, 2.0, 0.0, 0.0])


def test_process_advantages_against_a_naive_loop() -> None:
    rng = np.random.default_rng(1)
    n_steps, n_envs, group_size, gamma, delta = 6, 4, 2, 0.95, 1e-6
    rewards = rng.normal(size=(n_steps, n_envs))
    lengths = np.array([6, 2, 4, 1])
    valid = np.arange(n_steps)[:, None] < lengths[None, :]
    advantages, _ = process_advantages(rewards, valid, group_size, gamma, delta)

    expected = np.zeros((n_steps, n_envs))
    for group in range(n_envs // group_size):
        members = range(group * group_size, (group + 1) * group_size)
        pooled = [rewards[t, e] for e in members for t in range(lengths[e])]
        mean = sum(pooled) / len(pooled)
        std = math.sqrt(sum((r - mean) ** 2 for r in pooled) / len(pooled) + delta)
        for e in members:
            for t in range(lengths[e]):
                expected[t, e] = sum(gamma ** (k - t) * (rewards[k, e] - mean) / std for k in range(t, lengths[e]))
    np.testing.assert_allclose(advantages, expected, rtol=1e-10, atol=1e-12)


def test_reward_to_go_advantages_against_a_naive_loop() -> None:
    rng = np.random.default_rng(2)
    n_steps, n_envs, group_size, gamma, delta = 5, 6, 3, 0.9, 1e-6
    rewards = rng.normal(size=(n_steps, n_envs))
    lengths = np.array([5, 3, 5, 2, 5, 4])
    valid = np.arange(n_steps)[:, None] < lengths[None, :]
    advantages, std = reward_to_go_advantages(rewards, valid, group_size, gamma, delta)

    def to_go(t: int, e: int) -> float:
        return sum(gamma ** (k - t) * rewards[k, e] for k in range(t, lengths[e]))

    expected = np.zeros((n_steps, n_envs))
    for group in range(n_envs // group_size):
        members = range(group * group_size, (group + 1) * group_size)
        deviations = {}
        for t in range(n_steps):
            alive = [e for e in members if t < lengths[e]]
            baseline = sum(to_go(t, e) for e in alive) / len(alive)
            deviations.update({(t, e): to_go(t, e) - baseline for e in alive})
        scale = math.sqrt(sum(d**2 for d in deviations.values()) / len(deviations) + delta)
        assert std[group] == pytest.approx(scale)
        for (t, e), deviation in deviations.items():
            expected[t, e] = deviation / scale
    np.testing.assert_allclose(advantages, expected, rtol=1e-10, atol=1e-12)


def test_reward_to_go_advantages_add_no_offset_to_sparse_rewards() -> None:
    # One reward per "slot" of two decisions; members 0 and 1 do the same, member 2 earns more in the last slot.
    rewards = np.array([[0.0, 0.0, 0.0], [-1.0, -1.0, -1.0], [0.0, 0.0, 0.0], [-2.0, -2.0, -1.0]])
    advantages, _ = reward_to_go_advantages(rewards, np.ones_like(rewards, dtype=bool), 3, 1.0, 1e-8)
    np.testing.assert_allclose(advantages[:, 0], advantages[:, 1])
    assert np.all(advantages[:, 2] > 0.0) and np.all(advantages[:, 0] < 0.0)
    np.testing.assert_allclose(advantages.sum(axis=1), 0.0, atol=1e-12)
    # Members that all do the same learn nothing; the step-reward normalisation of process=True still pushes them,
    # by an offset that depends on the step (the zero-reward steps count as above-average rewards).
    same = np.repeat(rewards[:, :1], 3, axis=1)
    assert np.all(reward_to_go_advantages(same, np.ones_like(same, dtype=bool), 3, 1.0, 1e-8)[0] == 0.0)
    offsets, _ = process_advantages(same, np.ones_like(same, dtype=bool), 3, 1.0, 1e-8)
    assert np.abs(offsets).max() > 0.5 and len(np.unique(offsets[:, 0].round(9))) > 1


def test_process_advantages_zero_variance_group() -> None:
    rewards = np.ones((3, 4))
    advantages, _ = process_advantages(rewards, np.ones((3, 4), dtype=bool), 2, 0.99, 1e-8)
    assert np.all(advantages == 0.0)


def _filled_buffer(process: bool) -> GroupRolloutBuffer:
    buffer = GroupRolloutBuffer(
        5,
        spaces.Box(-1, 1, (2,)),
        spaces.Discrete(3),
        n_envs=4,
        group_size=2,
        gamma=1.0,
        process=process,
        store_dist_params=False,
    )
    lengths = [3, 5, 1, 1]
    for t in range(5):
        valid = np.array([t < length for length in lengths])
        obs = np.full((4, 2), t, dtype=np.float32)
        reward = np.array([1.0, 2.0, 3.0, 3.0]) * valid + 50.0 * ~valid  # rewards after a done must be ignored
        buffer.add(obs, np.zeros(4), None, reward, valid, th.zeros(4), None)
    buffer.compute_group_advantages()
    return buffer


def test_buffer_outcome_advantages_masked_and_broadcast() -> None:
    buffer = _filled_buffer(process=False)
    np.testing.assert_allclose(buffer.returns, [3.0, 10.0, 3.0, 3.0])
    a = 3.5 / math.sqrt(3.5**2 + 1e-8)  # returns (3, 10): deviations -+3.5, std 3.5
    assert buffer.n_valid == 3 + 5 + 1 + 1
    np.testing.assert_allclose(buffer.advantages[:3, 0], -a, rtol=1e-6)
    np.testing.assert_allclose(buffer.advantages[:, 1], a, rtol=1e-6)
    assert np.all(buffer.advantages[3:, 0] == 0.0) and np.all(buffer.advantages[:, 2:] == 0.0)
    samples = list(buffer.get(batch_size=4))
    assert [len(s.advantages) for s in samples] == [4, 4, 2]
    # every sample is a valid step: observation t came with t < length
    steps = np.concatenate([s.observations[:, 0].numpy() for s in samples])
    assert sorted(steps.tolist()) == sorted([0, 1, 2] + [0, 1, 2, 3, 4] + [0] + [0])


@pytest.mark.parametrize("lengths", [[6] * 8, [6, 2, 5, 6, 1, 3, 6, 4]])
def test_balanced_minibatches_split_every_group_evenly(lengths: list[int]) -> None:
    buffer = GroupRolloutBuffer(
        6, spaces.Box(-10, 10, (2,)), spaces.Discrete(3), n_envs=8, group_size=4, gamma=1.0, store_dist_params=False
    )
    for t in range(6):
        valid = np.array([t < length for length in lengths])
        obs = np.stack([np.arange(8), np.full(8, t)], axis=1).astype(np.float32)  # (env, step) of each sample
        buffer.add(obs, np.zeros(8), None, np.arange(8.0), valid, th.zeros(8), None)
    buffer.compute_group_advantages()
    np.random.seed(0)
    samples = list(buffer.get(batch_size=10, balanced=True))
    n_valid = sum(lengths)
    assert len(samples) == -(-n_valid // 10)  # as many minibatches as the uniform split
    steps = [s.observations.numpy().astype(int) for s in samples]
    # every valid step exactly once per epoch
    assert sorted(map(tuple, np.concatenate(steps))) == sorted((e, t) for e in range(8) for t in range(lengths[e]))
    for batch in steps:
        assert len(batch) <= 10
        assert np.all(np.diff(batch[:, 0]) >= 0)  # in env order: each group's rows lie together
        for group in range(2):
            share = sum(lengths[4 * group : 4 * group + 4]) / len(samples)
            assert abs(np.sum(batch[:, 0] // 4 == group) - share) < 1


def test_buffer_process_mode_uses_reward_to_go() -> None:
    buffer = _filled_buffer(process=True)
    # group 0 pools rewards (1, 1, 1, 2, 2, 2, 2, 2): mean 1.625, std sqrt(0.234375 + 1e-8)
    std = math.sqrt(0.234375 + 1e-8)
    np.testing.assert_allclose(buffer.advantages[0, 0], 3 * (1 - 1.625) / std, rtol=1e-6)
    np.testing.assert_allclose(buffer.advantages[3, 1], 2 * (2 - 1.625) / std, rtol=1e-6)
    assert np.all(buffer.advantages[:, 2:] == 0.0)  # identical single rewards: zero variance


def test_buffer_rejects_bad_group_size() -> None:
    with pytest.raises(ValueError, match="group_size=3"):
        GroupRolloutBuffer(5, spaces.Box(-1, 1, (2,)), spaces.Discrete(3), n_envs=4, group_size=3)
