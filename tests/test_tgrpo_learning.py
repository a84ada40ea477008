"""Learning checks for T-GRPO (slow: run with ``pytest -m slow tests/test_tgrpo_learning.py``).

Also home of :class:`MaskedAssignmentEnv`, the masked MultiDiscrete toy the other T-GRPO tests import.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_tgrpo import TGRPO


class MaskedAssignmentEnv(gym.Env):
    """Each step, every one of ``n_agents`` agents picks one of ``n_choices`` slots; only masked-in slots are legal.

    The observation holds the slots' values (uniform in [0, 1]) and a random ``action_mask`` (every agent has at
    least one legal slot). The reward is the sum of the picked values, -1 per illegal pick. An episode lasts
    ``horizon`` steps; ``reset(seed=s)`` draws the same episode for the same ``s``. The best policy picks the most
    valuable legal slot of each agent.
    """

    def __init__(self, n_agents: int = 2, n_choices: int = 5, horizon: int = 8):
        self.n_agents, self.n_choices, self.horizon = n_agents, n_choices, horizon
        self.observation_space = spaces.Dict(
            {
                "slot_values": spaces.Box(0.0, 1.0, (n_choices,), dtype=np.float32),
                "action_mask": spaces.Box(0.0, 1.0, (n_agents, n_choices), dtype=np.float32),
            }
        )
        self.action_space = spaces.MultiDiscrete([n_choices] * n_agents)

    def _draw(self) -> None:
        self.values = self.np_random.uniform(0.0, 1.0, self.n_choices).astype(np.float32)
        mask = self.np_random.random((self.n_agents, self.n_choices)) < 0.5
        mask[np.arange(self.n_agents), self.np_random.integers(self.n_choices, size=self.n_agents)] = True
        self.mask = mask

    def _obs(self) -> dict[str, np.ndarray]:
        return {"slot_values": self.values.copy(), "action_mask": self.mask.astype(np.float32)}

    def best_step_reward(self) -> float:
        """Reward of the best legal picks in the current step."""
        return float(np.where(self.mask, self.values[None, :], -np.inf).max(axis=1).sum())

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.t = 0
        self._draw()
        return self._obs(), {}

    def step(self, action: np.ndarray):
        action = np.asarray(action)
        legal = self.mask[np.arange(self.n_agents), action]
        reward = float(np.where(legal, self.values[action], -1.0).sum())
        self.t += 1
        self._draw()
        return self._obs(), reward, self.t >= self.horizon, False, {"illegal": int((~legal).sum())}


def masked_toy_reference_rewards(n_episodes: int = 200) -> tuple[float, float]:
    """Mean episode reward of the best policy and of a uniform policy over the legal slots (Monte Carlo)."""
    env = MaskedAssignmentEnv()
    best, uniform = [], []
    for episode in range(n_episodes):
        env.reset(seed=10_000 + episode)
        total_best = total_uniform = 0.0
        for _ in range(env.horizon):
            total_best += env.best_step_reward()
            total_uniform += float((env.mask * env.values[None, :]).sum(axis=1).dot(1 / env.mask.sum(axis=1)))
            env.step(np.zeros(env.n_agents, dtype=int))
        best.append(total_best)
        uniform.append(total_uniform)
    return float(np.mean(best)), float(np.mean(uniform))


# Pendulum: process supervision (per-step rewards matter on a fixed 200-step episode) and a large learning rate.
PENDULUM = dict(n_envs=16, group_size=8, learning_rate=3e-3, kl_coef=0.0, process=True)
PENDULUM_LEVEL = -600.0
MASKED_TOY_STEPS = 30_000


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Small MLPs train faster on one thread, and a shared machine is not oversubscribed."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


def _evaluate(model: TGRPO, env_id, n_episodes: int = 20) -> float:
    mean_return, _ = evaluate_policy(model, make_vec_env(env_id, n_envs=1, seed=1234), n_eval_episodes=n_episodes)
    return float(mean_return)


@pytest.mark.slow
def test_cartpole_reaches_450_within_100k_steps() -> None:
    env = make_vec_env("CartPole-v1", n_envs=8, seed=0)
    model = TGRPO("MlpPolicy", env, group_size=4, n_steps=500, kl_coef=0.2, seed=0)
    model.learn(100_000)
    assert model.num_timesteps <= 100_000 + 8 * 500  # the last round may run past the budget
    assert _evaluate(model, "CartPole-v1") >= 450.0


@pytest.mark.slow
def test_pendulum_learns_with_process_supervision() -> None:
    # A uniformly random policy scores about -1200; PPO (rl-zoo3 settings, no gSDE) reaches about -200 at 100k.
    env = make_vec_env("Pendulum-v1", n_envs=PENDULUM["n_envs"], seed=0)
    kwargs = {key: value for key, value in PENDULUM.items() if key != "n_envs"}
    model = TGRPO("MlpPolicy", env, n_steps=200, seed=0, **kwargs)
    model.learn(100_000)
    assert _evaluate(model, "Pendulum-v1") >= PENDULUM_LEVEL


@pytest.mark.slow
def test_masked_multidiscrete_toy_learns() -> None:
    best, uniform = masked_toy_reference_rewards()
    env = make_vec_env(MaskedAssignmentEnv, n_envs=16, seed=0)
    model = TGRPO("MultiInputPolicy", env, group_size=8, n_steps=8, learning_rate=1e-3, seed=0)
    model.learn(MASKED_TOY_STEPS)
    score = _evaluate(model, MaskedAssignmentEnv, n_episodes=100)
    # stated level: at least 80% of the way from the uniform legal policy to the best one
    assert score >= uniform + 0.8 * (best - uniform), (score, uniform, best)
