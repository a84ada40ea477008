"""Rollout storage for T-GRPO: one trajectory per env per round, grouped, with a validity mask.

Envs ``[k * G, (k + 1) * G)`` form group ``k``: they start a round from the same initial state (eq. 21). A step is
*valid* while its env has not yet finished its first episode of the round; later steps belong to an auto-reset
episode and are masked out of the returns and the loss. A valid step may also be *forced* (not a policy decision,
e.g. POMO's distinct first actions): it counts in the return but not in the loss.

Memory: T-GRPO sizes the buffer by the longest round the env allows (``min(n_steps, longest episode)``), and the 0/1
mask keys of a Dict observation (:data:`COMPACT_KEYS`) are stored as ``bool``, a quarter of float32, and restored to
the space's dtype when sampled, so a data-collection round stores its masks as N x M booleans per step.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.preprocessing import get_action_dim, get_obs_shape
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize

COMPACT_KEYS = ("action_mask", "node_mask")
"""Dict observation keys stored as ``bool`` while they hold only 0 and 1 (the armait token convention)."""


def dist_params_width(action_space: spaces.Space) -> int:
    """Floats per step that :func:`sb3_tgrpo.kl.distribution_params` stores for an action space (an upper bound)."""
    if isinstance(action_space, spaces.Discrete):
        return int(action_space.n)
    if isinstance(action_space, spaces.MultiDiscrete):
        return int(np.sum(action_space.nvec))
    if isinstance(action_space, spaces.MultiBinary):
        return int(np.prod(action_space.shape))
    return 2 * int(np.prod(action_space.shape))  # a Gaussian's mean and std


def bytes_per_step(
    observation_space: spaces.Space, action_space: spaces.Space, store_dist_params: bool, compact: bool = True
) -> int:
    """Bytes the buffer stores for one step of one env: observation, actions, bookkeeping, distribution parameters.

    :param observation_space: Observation space (Box, Discrete, ... or Dict).
    :param action_space: Action space.
    :param store_dist_params: Whether the old distribution's parameters are stored (analytic KL).
    :param compact: Whether the :data:`COMPACT_KEYS` are stored as bool.
    """
    subspaces = observation_space.spaces if isinstance(observation_space, spaces.Dict) else {"": observation_space}
    obs = 0
    for key, space in subspaces.items():
        itemsize = 1 if compact and _compactable(key, space) else np.dtype(space.dtype).itemsize
        obs += int(np.prod(get_obs_shape(space))) * itemsize
    # actions and pre-tanh actions (float32); reward, log-prob and advantage (float32); valid and trainable (bool)
    per_step = obs + 2 * 4 * get_action_dim(action_space) + 3 * 4 + 2
    return per_step + (4 * dist_params_width(action_space) if store_dist_params else 0)


def _compactable(key: str, space: spaces.Space) -> bool:
    return key in COMPACT_KEYS and isinstance(space, spaces.Box) and space.dtype != np.bool_


def splits_into_groups(n_envs: int, group_size: int) -> bool:
    """Whether ``n_envs`` parallel envs split into whole groups of ``group_size``: every group of consecutive envs
    shares one start, so ``n_envs`` must be ``n_groups * group_size``. The one place this rule is written: the
    algorithm, its buffer, the agentic planner's spec and the rl-zoo study's sampler call it or
    :func:`check_whole_groups`.

    :param n_envs: the parallel envs.
    :param group_size: G, the rollouts that share a start.
    """
    return n_envs % group_size == 0


def check_whole_groups(n_envs: int, group_size: int) -> None:
    """Refuse parallel envs that do not split into whole groups (:func:`splits_into_groups`).

    :param n_envs: the parallel envs.
    :param group_size: G, the rollouts that share a start.
    :raises ValueError: naming both settings and their values.
    """
    if not splits_into_groups(n_envs, group_size):
        raise ValueError(
            f"n_envs={n_envs} is not a multiple of group_size={group_size}: T-GRPO needs n_envs = n_groups * "
            "group_size parallel envs"
        )


class GroupRolloutBufferSamples(NamedTuple):
    """A minibatch of valid steps.

    ``gaussian_actions`` holds the pre-tanh sample for squashed-Gaussian policies (otherwise it equals ``actions``);
    ``old_dist_params`` is ``None`` when the old distribution was not stored (k3 KL estimator).
    """

    observations: th.Tensor | TensorDict
    actions: th.Tensor
    gaussian_actions: th.Tensor
    old_log_prob: th.Tensor
    old_dist_params: th.Tensor | None
    advantages: th.Tensor


def group_relative_advantages(returns: np.ndarray, group_size: int, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """Group-normalised advantages of eqs. 23-25 for consecutive groups of ``group_size`` values.

    :param returns: shape ``(n_groups * group_size,)``, the trajectory returns R^(j) (eq. 22).
    :param group_size: G.
    :param delta: the constant inside the square root of eq. 24.
    :return: the advantages A^(j) (same shape as ``returns``) and sigma_R per group.
    """
    grouped = returns.reshape(-1, group_size)
    mean = grouped.mean(axis=1, keepdims=True)  # eq. 23
    std = np.sqrt(((grouped - mean) ** 2).mean(axis=1, keepdims=True) + delta)  # eq. 24 (population std)
    advantages = (grouped - mean) / std  # eq. 25
    # Mathematically zero when every return of the group is equal; make it exactly zero despite rounding in the mean.
    advantages[np.ptp(grouped, axis=1) == 0.0] = 0.0
    return advantages.reshape(-1), std.reshape(-1)


def discounted_returns(rewards: np.ndarray, valid: np.ndarray, gamma: float) -> np.ndarray:
    """Return of each env's trajectory, ``R = sum_t gamma^t r_t`` over its valid steps (eq. 22).

    :param rewards: shape ``(n_steps, n_envs)``.
    :param valid: boolean, same shape.
    :param gamma: discount factor.
    :return: shape ``(n_envs,)``.
    """
    discounts = gamma ** np.arange(rewards.shape[0], dtype=np.float64)[:, None]
    return (discounts * np.where(valid, rewards, 0.0)).sum(axis=0)


def discounted_reward_to_go(rewards: np.ndarray, valid: np.ndarray, gamma: float) -> np.ndarray:
    """``sum_{t' >= t} gamma^(t' - t) r_t'`` over valid steps, for every step (process supervision).

    :param rewards: shape ``(n_steps, n_envs)``.
    :param valid: boolean, same shape (each column valid on a prefix).
    :param gamma: discount factor.
    :return: shape ``(n_steps, n_envs)``, zero on invalid steps.
    """
    to_go = np.zeros(rewards.shape, dtype=np.float64)
    running = np.zeros(rewards.shape[1], dtype=np.float64)
    for t in reversed(range(rewards.shape[0])):
        running = np.where(valid[t], rewards[t] + gamma * running, 0.0)
        to_go[t] = running
    return to_go


def process_advantages(
    rewards: np.ndarray, valid: np.ndarray, group_size: int, gamma: float, delta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Process supervision: normalise every step reward by the mean and std of all valid step rewards of its group
    (eqs. 23-24 applied to step rewards), then take the discounted reward-to-go of the normalised rewards.

    :param rewards: shape ``(n_steps, n_envs)``.
    :param valid: boolean, same shape.
    :param group_size: G.
    :param delta: the constant inside the square root of eq. 24.
    :return: per-step advantages ``(n_steps, n_envs)`` and the std of the step rewards per group.
    """
    n_steps, n_envs = rewards.shape
    grouped_rewards = rewards.reshape(n_steps, n_envs // group_size, group_size)
    grouped_valid = valid.reshape(grouped_rewards.shape)
    count = grouped_valid.sum(axis=(0, 2))
    mean = np.where(grouped_valid, grouped_rewards, 0.0).sum(axis=(0, 2)) / count
    var = np.where(grouped_valid, (grouped_rewards - mean[None, :, None]) ** 2, 0.0).sum(axis=(0, 2)) / count
    std = np.sqrt(var + delta)
    normalised = (grouped_rewards - mean[None, :, None]) / std[None, :, None]
    normalised[:, var == 0.0] = 0.0
    return discounted_reward_to_go(normalised.reshape(n_steps, n_envs), valid, gamma), std


def reward_to_go_advantages(
    rewards: np.ndarray, valid: np.ndarray, group_size: int, gamma: float, delta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Process supervision with a per-step group baseline: each step's discounted reward-to-go minus the mean
    reward-to-go of its group's members at the same step (POMO's shared baseline, step by step), divided by the std
    of those deviations over the group's valid steps (eq. 24's role).

    Unlike :func:`process_advantages`, a reward that only some steps carry (one per slot of several decisions, say)
    adds no step-dependent offset: members that did the same get zero.

    :param rewards: shape ``(n_steps, n_envs)``.
    :param valid: boolean, same shape.
    :param group_size: G.
    :param delta: the constant inside the square root of eq. 24.
    :return: per-step advantages ``(n_steps, n_envs)`` and the std of the deviations per group.
    """
    n_steps, n_envs = rewards.shape
    to_go = discounted_reward_to_go(rewards, valid, gamma).reshape(n_steps, n_envs // group_size, group_size)
    grouped_valid = valid.reshape(to_go.shape)
    members = np.maximum(grouped_valid.sum(axis=2, keepdims=True), 1)
    baseline = np.where(grouped_valid, to_go, 0.0).sum(axis=2, keepdims=True) / members
    deviation = np.where(grouped_valid, to_go - baseline, 0.0)
    var = (deviation**2).sum(axis=(0, 2)) / np.maximum(grouped_valid.sum(axis=(0, 2)), 1)
    std = np.sqrt(var + delta)
    advantages = deviation / std[None, :, None]
    advantages[:, var == 0.0] = 0.0
    return advantages.reshape(n_steps, n_envs), std


#: ``process`` values of :class:`GroupRolloutBuffer` and ``TGRPO``: the advantage of each step.
PROCESS_MODES = (False, True, "reward_to_go")


class GroupRolloutBuffer(BaseBuffer):
    """Per-round storage of ``n_envs = n_groups * group_size`` trajectories of at most ``buffer_size`` steps.

    :param buffer_size: the horizon ``n_steps`` (most steps one round may take).
    :param observation_space: Observation space (Box, Discrete, ... or Dict).
    :param action_space: Action space.
    :param device: PyTorch device of the sampled tensors.
    :param n_envs: Number of parallel environments.
    :param group_size: G, the number of consecutive envs that share an initial state.
    :param gamma: Discount factor of eq. 22.
    :param process: ``False``: the outcome advantage of eq. 25; ``True``: process supervision with normalised step
        rewards (:func:`process_advantages`); ``"reward_to_go"``: process supervision with a per-step group baseline
        (:func:`reward_to_go_advantages`).
    :param std_delta: The constant inside the square root of eq. 24.
    :param store_dist_params: Whether ``add`` receives the old distribution's parameters (analytic KL).
    :param compact_masks: Store the 0/1 :data:`COMPACT_KEYS` of a Dict observation as ``bool`` (a key that turns
        out to hold another value is switched back to its space's dtype, so sampling is exact either way).
    """

    observations: np.ndarray | dict[str, np.ndarray]

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        group_size: int = 2,
        gamma: float = 0.99,
        process: bool | str = False,
        std_delta: float = 1e-8,
        store_dist_params: bool = True,
        compact_masks: bool = True,
    ):
        if isinstance(buffer_size, bool) or not isinstance(buffer_size, (int, np.integer)) or buffer_size < 1:
            raise ValueError(f"buffer_size={buffer_size!r} must be an integer >= 1 (the horizon n_steps)")
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs)
        if group_size < 2:
            raise ValueError(f"group_size={group_size} must be >= 2 (a group compares its rollouts)")
        check_whole_groups(n_envs, group_size)
        self.group_size = group_size
        self.gamma = gamma
        self.process = process
        self.std_delta = std_delta
        self.store_dist_params = store_dist_params
        self.dist_params: np.ndarray | None = None  # allocated on the first add: its width depends on the policy
        self.compact_keys: set[str] = set()
        if compact_masks and isinstance(observation_space, spaces.Dict):
            self.compact_keys = {key for key, space in observation_space.spaces.items() if _compactable(key, space)}
        self.reset()

    @property
    def n_groups(self) -> int:
        return self.n_envs // self.group_size

    def _obs_dtype(self, key: str) -> np.dtype:
        return np.dtype(bool) if key in self.compact_keys else np.dtype(self.observation_space[key].dtype)

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs)
        if isinstance(self.obs_shape, dict):
            self.observations = {
                key: np.zeros((*shape, *obs_shape), dtype=self._obs_dtype(key))
                for key, obs_shape in self.obs_shape.items()
            }
        else:
            self.observations = np.zeros((*shape, *self.obs_shape), dtype=self.observation_space.dtype)
        self.actions = np.zeros((*shape, self.action_dim), dtype=np.float32)
        self.gaussian_actions = np.zeros((*shape, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros(shape, dtype=np.float32)
        self.log_probs = np.zeros(shape, dtype=np.float32)
        self.valid = np.zeros(shape, dtype=bool)
        self.trainable = np.zeros(shape, dtype=bool)
        self.advantages = np.zeros(shape, dtype=np.float32)
        if self.dist_params is not None:
            self.dist_params = np.zeros((*shape, self.dist_params.shape[-1]), dtype=np.float32)
        self.returns = np.zeros(self.n_envs, dtype=np.float64)
        self.group_std = np.zeros(self.n_groups, dtype=np.float64)
        self._flat: dict[str, np.ndarray] | None = None
        self._flat_envs = np.zeros(0, dtype=np.int64)  # the env of each row of _flat
        super().reset()

    def _store_observation(self, key: str, value: np.ndarray) -> None:
        """Write one step of observation ``key``; a compact key that holds a value other than 0 and 1 is widened."""
        target = self.observations[key]  # type: ignore[index]
        if key in self.compact_keys and not ((value == 0) | (value == 1)).all():
            self.compact_keys.discard(key)
            widened = np.zeros(target.shape, dtype=self._obs_dtype(key))
            widened[: self.pos] = target[: self.pos]
            self.observations[key] = target = widened  # type: ignore[index]
        target[self.pos] = value.reshape(target.shape[1:])

    def add(
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        action: np.ndarray,
        gaussian_action: np.ndarray | None,
        reward: np.ndarray,
        valid: np.ndarray,
        log_prob: th.Tensor,
        dist_params: th.Tensor | None,
        trainable: np.ndarray | None = None,
    ) -> None:
        """Store one step of every env.

        :param obs: Observations the actions were taken in.
        :param action: The policy's actions (in [-1, 1] for squashed Gaussians), shape ``(n_envs, action_dim)``.
        :param gaussian_action: Pre-tanh sample of a squashed Gaussian, or ``None``.
        :param reward: Rewards.
        :param valid: Whether each env is still in its first episode of the round.
        :param log_prob: Log-probabilities of the actions under the behaviour policy.
        :param dist_params: Parameters of the behaviour distribution (see :mod:`sb3_tgrpo.kl`), or ``None``.
        :param trainable: Which valid steps enter the loss (``None``: all of them); a forced step is valid only.
        """
        if self.full:
            raise ValueError(f"GroupRolloutBuffer is full: buffer_size={self.buffer_size} steps were already added")
        if isinstance(self.observations, dict):
            for key in self.observations:
                self._store_observation(key, np.asarray(obs[key]))
        else:
            self.observations[self.pos] = np.asarray(obs).reshape(self.observations.shape[1:])
        action = np.asarray(action).reshape((self.n_envs, self.action_dim))
        self.actions[self.pos] = action
        self.gaussian_actions[self.pos] = action if gaussian_action is None else gaussian_action
        self.rewards[self.pos] = reward
        self.valid[self.pos] = valid
        self.trainable[self.pos] = valid if trainable is None else np.logical_and(valid, trainable)
        self.log_probs[self.pos] = log_prob.detach().cpu().numpy()
        if self.store_dist_params:
            if dist_params is None:
                raise ValueError("dist_params=None, but the buffer was built with store_dist_params=True")
            params = dist_params.detach().cpu().numpy().reshape(self.n_envs, -1)
            if self.dist_params is None:
                self.dist_params = np.zeros((self.buffer_size, self.n_envs, params.shape[1]), dtype=np.float32)
            self.dist_params[self.pos] = params
        self.pos += 1
        self.full = self.pos == self.buffer_size

    @property
    def n_valid(self) -> int:
        """Number of valid (state, action) samples in the round."""
        return int(self.valid.sum())

    @property
    def n_trainable(self) -> int:
        """Number of valid samples that enter the loss (the valid ones that were not forced)."""
        return int(self.trainable.sum())

    def compute_group_advantages(self) -> None:
        """Fill ``advantages`` (eqs. 22-25, broadcast over each trajectory; or process supervision) from the round."""
        rewards = self.rewards[: self.pos].astype(np.float64)
        valid = self.valid[: self.pos]
        self.returns = discounted_returns(rewards, valid, self.gamma)
        if self.process == "reward_to_go":
            advantages, self.group_std = reward_to_go_advantages(
                rewards, valid, self.group_size, self.gamma, self.std_delta
            )
        elif self.process:
            advantages, self.group_std = process_advantages(rewards, valid, self.group_size, self.gamma, self.std_delta)
        else:
            per_trajectory, self.group_std = group_relative_advantages(self.returns, self.group_size, self.std_delta)
            advantages = np.broadcast_to(per_trajectory, valid.shape)  # outcome supervision: every step gets A^(j)
        self.advantages[: self.pos] = np.where(valid, advantages, 0.0)

    def get(
        self, batch_size: int | None = None, balanced: bool = False
    ) -> Generator[GroupRolloutBufferSamples, None, None]:
        """Minibatches of the trainable (valid, not forced) steps in a random order.

        :param batch_size: Samples per minibatch; ``None`` yields all trainable steps at once.
        :param balanced: split the round into the same number of minibatches, ``ceil(n / batch_size)``, but give
            each an equal share of every group's steps (a stratified split, so at most ``batch_size`` each). Where
            the groups hold equal numbers of steps, every minibatch then holds equal blocks of rows per instance,
            which a per-instance decoder runs as one batched product (:class:`~armait_policies.grouped.InstanceGroups`).
        """
        if self.n_trainable == 0:
            raise ValueError("GroupRolloutBuffer.get: the round has no trainable step")
        if self._flat is None:
            # Gather the trainable steps once per round; the epochs then only permute them.
            mask = self.trainable[: self.pos]
            flat = {"actions": self.actions, "gaussian_actions": self.gaussian_actions, "log_probs": self.log_probs}
            flat["advantages"] = self.advantages
            if self.dist_params is not None:
                flat["dist_params"] = self.dist_params
            if isinstance(self.observations, dict):
                flat.update({f"obs/{key}": value for key, value in self.observations.items()})
            else:
                flat["obs"] = self.observations
            self._flat = {key: value[: self.pos][mask] for key, value in flat.items()}
            self._flat_envs = np.nonzero(mask)[1]
        n_samples = self.n_trainable
        batch_size = n_samples if batch_size is None else batch_size
        if balanced:
            n_batches = -(-n_samples // batch_size)
            group_of_step = self._flat_envs // self.group_size
            shares = [
                np.array_split(np.random.permutation(np.flatnonzero(group_of_step == group)), n_batches)
                for group in range(self.n_groups)
            ]
            batches = [np.concatenate([share[i] for share in shares]) for i in range(n_batches)]
        else:
            indices = np.random.permutation(n_samples)
            batches = [indices[start : start + batch_size] for start in range(0, n_samples, batch_size)]
        for batch in batches:
            # A minibatch's loss is a mean, so its order is free: by env, a group's rows (one instance) lie together,
            # and a per-instance decoder need not gather them (armait_policies.grouped.InstanceGroups).
            yield self._get_samples(batch[np.argsort(self._flat_envs[batch], kind="stable")])

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> GroupRolloutBufferSamples:
        # Observations are stored as the agent saw them (already normalised by a VecNormalize), so ``env`` is unused,
        # as in SB3's RolloutBuffer.
        assert self._flat is not None
        flat = self._flat
        if isinstance(self.observations, dict):
            observations: th.Tensor | TensorDict = {
                key: self.to_torch(self._restored(key, flat[f"obs/{key}"][batch_inds])) for key in self.observations
            }
        else:
            observations = self.to_torch(flat["obs"][batch_inds])
        return GroupRolloutBufferSamples(
            observations=observations,
            actions=self.to_torch(flat["actions"][batch_inds]),
            gaussian_actions=self.to_torch(flat["gaussian_actions"][batch_inds]),
            old_log_prob=self.to_torch(flat["log_probs"][batch_inds]),
            old_dist_params=self.to_torch(flat["dist_params"][batch_inds]) if "dist_params" in flat else None,
            advantages=self.to_torch(flat["advantages"][batch_inds]),
        )

    def _restored(self, key: str, values: np.ndarray) -> np.ndarray:
        """A compact key's stored booleans as the observation space's dtype (0 and 1 exactly), else ``values``."""
        dtype: Any = self.observation_space[key].dtype
        return values.astype(dtype) if values.dtype != dtype else values
