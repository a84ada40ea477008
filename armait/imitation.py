"""Behaviour cloning, the warm start of the Case 1 training cases (:mod:`armait.scenarios.mec`): an expert's
(observation, action) pairs over seeded episodes, and a policy fitted to them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th

#: Behaviour cloning's Adam step size and minibatch, where a recipe sets none (``Recipe.imitation_learning_rate``,
#: ``Recipe.imitation_batch_size``): the settings ``mec100.pt`` was cloned with.
LEARNING_RATE = 1e-3
BATCH_SIZE = 512


def expert_episodes(
    env: Any,
    episodes: int,
    seed: int,
    act: Callable[[Any, dict[str, np.ndarray]], Any],
    on_reset: Callable[[Any], None] | None = None,
) -> tuple[list[dict[str, np.ndarray]], list[Any]]:
    """An expert's (observation, action) pairs over ``episodes`` episodes of ``env``, episode ``k`` from seed
    ``seed * 100_003 + k``.

    :param act: ``act(env, obs)``: the expert's action
    :param on_reset: ``on_reset(env)`` after each reset (an expert that plans per episode)
    """
    observations: list[dict[str, np.ndarray]] = []
    actions: list[Any] = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 100_003 + episode)
        if on_reset is not None:
            on_reset(env)
        done = False
        while not done:
            action = act(env, obs)
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    return observations, actions


def behaviour_clone(
    policy: Any,
    observations: list[dict[str, np.ndarray]],
    targets: th.Tensor,
    steps: int,
    seed: int,
    loss: Callable[[Any, th.Tensor], th.Tensor],
    learning_rate: float | None = None,
    batch_size: int | None = None,
) -> None:
    """Fit ``policy`` to an expert's actions: Adam on ``steps`` minibatches of decisions drawn by a CPU generator
    seeded with ``seed`` (the same minibatches on every device).

    :param targets: the expert's action per observation
    :param loss: ``loss(distribution, targets)``: the loss per decision, averaged over the minibatch
    :param learning_rate: Adam's step size (``None``: :data:`LEARNING_RATE`)
    :param batch_size: decisions per minibatch (``None``: :data:`BATCH_SIZE`)
    """
    batch = observation_batch(observations, policy.device)
    targets = targets.to(policy.device)
    optimizer = th.optim.Adam(policy.parameters(), lr=LEARNING_RATE if learning_rate is None else learning_rate)
    size = BATCH_SIZE if batch_size is None else batch_size
    generator = th.Generator().manual_seed(seed)
    policy.set_training_mode(True)
    for _ in range(steps):
        rows = th.randint(0, len(targets), (size,), generator=generator).to(policy.device)
        value = loss(policy.get_distribution({key: value[rows] for key, value in batch.items()}), targets[rows])
        optimizer.zero_grad()
        value.mean().backward()
        optimizer.step()
    policy.set_training_mode(False)


def observation_batch(observations: list[dict[str, np.ndarray]], device: th.device) -> dict[str, th.Tensor]:
    """Observations stacked key by key into one batch of tensors on ``device`` (the policy's).

    :param observations: one observation dict per decision
    :param device: where the policy is
    """
    return {key: th.as_tensor(np.stack([o[key] for o in observations]), device=device) for key in observations[0]}
