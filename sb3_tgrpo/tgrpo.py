"""Trajectory-Group Relative Policy Optimization (T-GRPO), paper Section III-C, eqs. 17-29 and Algorithm 3."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import Distribution, SquashedDiagGaussianDistribution
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule, obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_tgrpo import policies
from sb3_tgrpo.buffers import (
    PROCESS_MODES,
    GroupRolloutBuffer,
    GroupRolloutBufferSamples,
    bytes_per_step,
    check_whole_groups,
)
from sb3_tgrpo.kl import analytic_kl, distribution_params, has_analytic_kl, k3_kl

SelfTGRPO = TypeVar("SelfTGRPO", bound="TGRPO")

LOSS_AGGREGATIONS = ("trajectory", "token")
KL_ESTIMATORS = ("auto", "k3")

# Upper bounds of T-GRPO's sizes (docs/tgrpo.md), checked before the policy and the rollout buffer are built, so an
# absurd configuration fails at once with a ValueError naming the field instead of failing to allocate.
MAX_N_ENVS = 65_536
"""Most parallel envs (also bounds ``group_size``)."""
MAX_N_STEPS = 1_000_000
"""Longest round (the horizon ``n_steps``)."""
MAX_BATCH_SIZE = 2**26
"""Largest minibatch of steps."""
MAX_N_EPOCHS = 10_000
"""Most passes over one round."""
MAX_BUFFER_BYTES = 64 * 2**30
"""Most bytes the rollout buffer may need for a full round (its horizon in steps, of every env)."""
EPISODE_LENGTH_ATTR = "max_episode_length"
"""Env attribute giving the most steps any of its episodes takes (the armait envs have it); it bounds a round."""


def set_reset_seeds(env: VecEnv, seeds: list[int]) -> None:
    """Make the next ``env.reset()`` reset sub-env ``i`` with ``seeds[i]``.

    SB3 2.9.2's public ``VecEnv.seed(s)`` only gives the distinct seeds ``s + i``, so this writes the per-env seed list
    the innermost VecEnv consumes at its next ``reset()`` (DummyVecEnv and SubprocVecEnv alike). The reset still goes
    through the whole wrapper chain (VecNormalize, VecMonitor, ...).
    """
    base = env.unwrapped
    if len(seeds) != base.num_envs:
        raise ValueError(f"len(seeds)={len(seeds)} differs from num_envs={base.num_envs}")
    base._seeds = [int(seed) for seed in seeds]


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _log_prob(distribution: Distribution, actions: th.Tensor, gaussian_actions: th.Tensor | None) -> th.Tensor:
    """Exact log-likelihood: for the squashed Gaussian, from the stored pre-tanh sample instead of atanh(a)."""
    if isinstance(distribution, SquashedDiagGaussianDistribution):
        return distribution.log_prob(actions, gaussian_actions)
    return distribution.log_prob(actions)


class TGRPO(OnPolicyAlgorithm):
    """Trajectory-Group Relative Policy Optimization: a critic-free, grouped, clipped policy-gradient method.

    Each round, the ``group_size`` (G) envs of a group start from the same initial state and run one episode each
    (eq. 21). The discounted return of every trajectory (eq. 22) is normalised within its group (eqs. 23-25) and
    used as the advantage of all its steps; the policy maximises the clipped surrogate (eqs. 26-28) with a KL
    penalty to the behaviour policy (eq. 29). There is no value network.

    Envs ``[k * G, (k + 1) * G)`` form group ``k``. Steps an env takes after its first episode of the round ended
    (SB3 auto-resets it without a seed) are masked out; the round ends when every env finished or after ``n_steps``.

    :param policy: The policy model: ``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``, ``"MaitPolicy"``
        or a policy class exposing ``get_distribution(obs)`` (see :mod:`sb3_tgrpo.policies`).
    :param env: The environment; a VecEnv with ``n_envs = n_groups * group_size``.
    :param learning_rate: The learning rate, a constant or a schedule of the remaining progress (1 to 0).
    :param n_steps: Horizon: the most steps one round takes (an episode not finished by then is cut). The rollout
        buffer holds ``min(n_steps, longest episode)`` steps (a TimeLimit or the env's ``max_episode_length``).
        ``n_envs``, ``group_size``, ``n_steps``, ``batch_size`` and ``n_epochs`` are bounded (``MAX_N_ENVS``, ...,
        docs/tgrpo.md) and the full round's buffer by ``MAX_BUFFER_BYTES``, all checked before allocating.
    :param batch_size: Valid steps per minibatch; ``None`` uses all valid steps of the round at once.
    :param n_epochs: Number of passes over the round's samples.
    :param gamma: Discount factor of eq. 22.
    :param group_size: G, the number of rollouts that share an initial state (eq. 21), at least 2.
    :param clip_range: epsilon of eq. 27, a constant or a schedule.
    :param kl_coef: lambda of eq. 29, the weight of the KL penalty to the behaviour policy.
    :param ent_coef: Weight of an optional entropy bonus (not in the paper).
    :param max_grad_norm: Maximum norm for gradient clipping.
    :param target_kl: Stop the epochs of a round early when the approximate KL exceeds ``1.5 * target_kl``
        (as PPO does); ``None`` for no limit.
    :param process: ``False``: the paper's outcome advantage (eq. 25) on every step; ``True``: process supervision,
        step rewards normalised over the group and the discounted reward-to-go of the normalised rewards;
        ``"reward_to_go"``: process supervision with a per-step group baseline, each step's reward-to-go minus its
        group's mean at that step (for rewards that only some steps carry, where ``True`` adds a step-dependent
        offset; see :func:`sb3_tgrpo.buffers.reward_to_go_advantages`).
    :param distinct_first_actions: POMO's multiple starts: the first action of the G members of a group is not
        sampled but drawn without replacement from the actions the start's ``action_mask`` allows (so the group
        explores G different first moves; with fewer allowed actions than G they repeat). These forced steps count
        in the returns but not in the loss. Needs a ``Discrete`` (or one-entry ``MultiDiscrete``) action space and
        a Dict observation with an ``action_mask`` key.
    :param fixed_start: ``None``: a fresh initial state per group and round; an int: every group of every round
        starts from ``reset(seed=fixed_start)`` (Algorithm 3's given initial state s0).
    :param check_shared_start: check at setup that a reset with one seed gives every sub-env the same observation
        (it catches envs that ignore the seed). Turn it off for envs whose group members start from one state seen
        differently, such as one instance under a different symmetry per member, which the check cannot recognise.
    :param loss_aggregation: ``"trajectory"``: eq. 28, sum over steps and mean over trajectories; ``"token"``:
        mean over all valid steps.
    :param kl_estimator: ``"auto"``: the analytic KL where the distribution has one (see :mod:`sb3_tgrpo.kl`),
        else the k3 estimator; ``"k3"``: always the k3 estimator.
    :param std_delta: delta, the constant inside the square root of eq. 24.
    :param balanced_batches: give every minibatch of an epoch an equal share of each group's steps (the same number of
        minibatches, each of at most ``batch_size``) instead of a uniform random split. The loss and its expectation
        are unchanged; with equal groups a per-instance decoder (MAIT's ``node_state="pairs"`` or ``"mask"``) then
        runs each minibatch as equal instance blocks, one batched product per head.
    :param stats_window_size: Window size for the rollout logging (episodes).
    :param tensorboard_log: The log location for tensorboard (if None, no logging).
    :param policy_kwargs: Additional arguments passed to the policy on creation.
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages.
    :param seed: Seed for the pseudo random generators (and the group starts).
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": policies.MlpPolicy,
        "CnnPolicy": policies.CnnPolicy,
        "MultiInputPolicy": policies.MultiInputPolicy,
    }
    rollout_buffer: GroupRolloutBuffer  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 1000,
        batch_size: int | None = 256,
        n_epochs: int = 10,
        gamma: float = 0.99,
        group_size: int = 4,
        clip_range: float | Schedule = 0.2,
        kl_coef: float = 0.04,
        ent_coef: float = 0.0,
        max_grad_norm: float = 0.5,
        target_kl: float | None = None,
        process: bool | str = False,
        fixed_start: int | None = None,
        distinct_first_actions: bool = False,
        check_shared_start: bool = True,
        loss_aggregation: str = "trajectory",
        kl_estimator: str = "auto",
        std_delta: float = 1e-8,
        balanced_batches: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=1.0,  # unused: no GAE without a critic
            ent_coef=ent_coef,
            vf_coef=0.0,  # unused: no value loss
            max_grad_norm=max_grad_norm,
            use_sde=False,
            sde_sample_freq=-1,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
            supported_action_spaces=(spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary),
        )
        self.batch_size = batch_size
        self.n_epochs = n_epochs
        self.group_size = group_size
        self.clip_range = clip_range
        self.kl_coef = kl_coef
        self.target_kl = target_kl
        self.process = process
        self.fixed_start = fixed_start
        self.distinct_first_actions = distinct_first_actions
        self.check_shared_start = check_shared_start
        self.loss_aggregation = loss_aggregation
        self.kl_estimator = kl_estimator
        self.std_delta = std_delta
        self.balanced_batches = balanced_batches
        if _init_setup_model:
            self._setup_model()

    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        if policy_name == "MaitPolicy":  # imported on demand: MAIT is heavy and optional for MLP users
            return policies.MaitPolicy
        return super()._get_policy_from_name(policy_name)

    def _check_hyperparameters(self) -> None:
        """Raise a ValueError naming the first invalid hyperparameter."""
        if not _is_int(self.group_size) or self.group_size < 2:
            raise ValueError(f"group_size={self.group_size!r} must be an int >= 2 (G rollouts per initial state)")
        sizes = [
            ("n_envs", self.n_envs, MAX_N_ENVS),
            ("group_size", self.group_size, MAX_N_ENVS),
            ("n_steps", self.n_steps, MAX_N_STEPS),
            ("batch_size", self.batch_size, MAX_BATCH_SIZE),
            ("n_epochs", self.n_epochs, MAX_N_EPOCHS),
        ]
        for name, value, high in sizes:
            if name == "batch_size" and value is None:
                continue
            if not _is_int(value) or not 1 <= value <= high:
                raise ValueError(f"{name}={value!r} is invalid for TGRPO: it must be an integer in [1, {high}]")
        check_whole_groups(self.n_envs, self.group_size)
        checks = [
            ("gamma", self.gamma, 0.0 <= self.gamma <= 1.0),
            ("kl_coef", self.kl_coef, self.kl_coef >= 0.0),
            ("std_delta", self.std_delta, self.std_delta > 0.0),
            ("target_kl", self.target_kl, self.target_kl is None or self.target_kl > 0.0),
            ("loss_aggregation", self.loss_aggregation, self.loss_aggregation in LOSS_AGGREGATIONS),
            ("kl_estimator", self.kl_estimator, self.kl_estimator in KL_ESTIMATORS),
            ("process", self.process, self.process in PROCESS_MODES),
            (
                "fixed_start",
                self.fixed_start,
                self.fixed_start is None or isinstance(self.fixed_start, (int, np.integer)),
            ),
            ("check_shared_start", self.check_shared_start, isinstance(self.check_shared_start, bool)),
            ("balanced_batches", self.balanced_batches, isinstance(self.balanced_batches, bool)),
        ]
        if self.distinct_first_actions:
            space = self.action_space
            one_choice = isinstance(space, spaces.Discrete) or (
                isinstance(space, spaces.MultiDiscrete) and space.nvec.size == 1
            )
            obs_space = self.observation_space
            has_mask = isinstance(obs_space, spaces.Dict) and "action_mask" in obs_space.spaces
            if not (one_choice and has_mask):
                raise ValueError(
                    "distinct_first_actions=True needs a Discrete (or one-entry MultiDiscrete) action space and a Dict "
                    f"observation with an 'action_mask' key, got {space} and {type(obs_space).__name__}"
                )
        if not callable(self.clip_range):
            checks.append(("clip_range", self.clip_range, self.clip_range > 0.0))
        for name, value, ok in checks:
            if not ok:
                raise ValueError(f"{name}={value!r} is invalid for TGRPO (see the TGRPO docstring)")

    def _setup_model(self) -> None:
        self._check_hyperparameters()
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        # The policy is built without ``use_sde`` (T-GRPO policies do not take it), as MaskablePPO does.
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self._use_analytic_kl = self.kl_estimator == "auto" and has_analytic_kl(
            getattr(self.policy, "action_dist", None)
        )
        self.rollout_buffer = self._make_buffer()
        self.clip_range = FloatSchedule(self.clip_range)
        if self.env is not None:
            self._check_env(self.env)

    def _round_horizon(self) -> int:
        """The most steps a round can take: ``n_steps``, or the env's longest episode when that is shorter.

        A round ends when every env has finished its first episode, so rows past the longest episode (a TimeLimit's
        ``max_episode_steps`` or the env's :data:`EPISODE_LENGTH_ATTR`) would never be written.
        """
        horizon = int(self.n_steps)
        if self.env is None:
            return horizon
        limits = [getattr(self.env.get_attr("spec", indices=[0])[0], "max_episode_steps", None)]
        if self.env.has_attr(EPISODE_LENGTH_ATTR):
            limits.append(self.env.get_attr(EPISODE_LENGTH_ATTR, indices=[0])[0])
        for limit in limits:
            if _is_int(limit) and limit >= 1:
                horizon = min(horizon, int(limit))
        return horizon

    def _make_buffer(self) -> GroupRolloutBuffer:
        """The rollout buffer, sized by :meth:`_round_horizon` once its memory is checked against the bound."""
        horizon = self._round_horizon()
        per_step = bytes_per_step(self.observation_space, self.action_space, self._use_analytic_kl)
        total = horizon * self.n_envs * per_step
        if total > MAX_BUFFER_BYTES:
            raise ValueError(
                f"n_steps={self.n_steps} x n_envs={self.n_envs} is too large for TGRPO: a round of {horizon} steps "
                f"needs {total / 2**30:.1f} GiB of rollout buffer ({per_step} bytes per env step), above the bound "
                f"of {MAX_BUFFER_BYTES / 2**30:.0f} GiB; lower n_steps or n_envs"
            )
        return GroupRolloutBuffer(
            horizon,
            self.observation_space,
            self.action_space,
            device=self.device,
            n_envs=self.n_envs,
            group_size=self.group_size,
            gamma=self.gamma,
            process=self.process,
            std_delta=self.std_delta,
            store_dist_params=self._use_analytic_kl,
        )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        if self._round_horizon() != self.rollout_buffer.buffer_size:  # the new env's episodes are longer or shorter
            self.rollout_buffer = self._make_buffer()
        self._check_env(self.env)

    def _check_env(self, env: VecEnv) -> None:
        """Check that members of a group really share a start (unless ``check_shared_start`` is off): reset all envs
        with one seed, compare observations."""
        set_reset_seeds(env, [0 if self.fixed_start is None else self.fixed_start] * env.num_envs)
        obs = env.reset()
        observations = obs.items() if isinstance(obs, dict) else [("observation", obs)]
        for key, value in observations if self.check_shared_start else []:
            if not all(np.array_equal(value[0], value[i]) for i in range(1, env.num_envs)):
                raise ValueError(
                    f"env={env} cannot honour a shared start: reset(seed=s) gave different '{key}' in different "
                    "sub-envs, so the G rollouts of a group would not start from the same state (for members that "
                    "see one state in different forms, such as symmetries of one instance, pass check_shared_start="
                    "False)"
                )
        max_episode_steps = getattr(env.get_attr("spec", indices=[0])[0], "max_episode_steps", None)
        if max_episode_steps is not None and max_episode_steps > self.n_steps:
            warnings.warn(
                f"n_steps={self.n_steps} is shorter than the env's max_episode_steps={max_episode_steps}: "
                "trajectories not finished after n_steps steps are cut, with a partial return",
                stacklevel=2,
            )

    def _round_seeds(self) -> list[int]:
        """One reset seed per env: the G envs of a group share their group's seed."""
        if self.fixed_start is not None:
            group_seeds = np.full(self.rollout_buffer.n_groups, self.fixed_start)
        else:  # from the global numpy RNG, which set_random_seed seeds: same seed, same starts
            group_seeds = np.random.randint(0, 2**31 - 1, size=self.rollout_buffer.n_groups)
        return np.repeat(group_seeds, self.group_size).tolist()

    def _distinct_first_actions(self, action_mask: np.ndarray) -> np.ndarray:
        """One first action per env: G distinct allowed actions per group, without replacement (POMO's starts).

        :param action_mask: the start observations' masks, shape ``(n_envs, ...)``; members of a group share one.
        :return: actions, shape ``(n_envs,)``
        """
        group_size = self.group_size
        masks = np.asarray(action_mask).reshape(self.n_envs, -1) > 0.5
        actions = np.zeros(self.n_envs, dtype=np.int64)
        for start in range(0, self.n_envs, group_size):
            allowed = np.flatnonzero(masks[start])
            if allowed.size == 0:
                raise ValueError("distinct_first_actions: a start observation's action_mask allows no action")
            repeats = -(-group_size // allowed.size)
            draws = np.concatenate([np.random.permutation(allowed) for _ in range(repeats)])
            actions[start : start + group_size] = draws[:group_size]
        return actions

    def collect_rollouts(  # type: ignore[override]
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: GroupRolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """Run one round: every env plays one episode from its group's shared start (eq. 21).

        :param env: The training environment.
        :param callback: Callback called at each environment step.
        :param rollout_buffer: Buffer to fill with the round.
        :param n_rollout_steps: The horizon (most steps of the round).
        :return: False if a callback stopped the training early, True otherwise.
        """
        assert self._last_obs is not None, "No previous observation was provided"
        # The buffer holds the longest round the env allows (see _round_horizon), which may be below n_steps.
        n_rollout_steps = min(n_rollout_steps, rollout_buffer.buffer_size)
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        set_reset_seeds(env, self._round_seeds())
        self._last_obs = env.reset()  # type: ignore[assignment]
        self._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
        alive = np.ones(env.num_envs, dtype=bool)
        callback.on_rollout_start()

        n_steps = 0
        while n_steps < n_rollout_steps and alive.any():
            with th.no_grad():
                distribution = self.policy.get_distribution(obs_as_tensor(self._last_obs, self.device))
                forced = self.distinct_first_actions and n_steps == 0
                if forced:
                    first = self._distinct_first_actions(self._last_obs["action_mask"])  # type: ignore[index]
                    actions = th.as_tensor(first, device=self.device).reshape(-1, *self.action_space.shape)
                else:
                    actions = distribution.get_actions()
                gaussian_actions = (
                    distribution.gaussian_actions
                    if isinstance(distribution, SquashedDiagGaussianDistribution)
                    else None
                )
                log_probs = _log_prob(distribution, actions, gaussian_actions)
                dist_params = distribution_params(distribution) if self._use_analytic_kl else None
            actions_np = actions.cpu().numpy().reshape((-1, *self.action_space.shape))
            env_actions = actions_np
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:  # tanh sample in [-1, 1] -> env bounds
                    env_actions = self.policy.unscale_action(actions_np)
                else:
                    env_actions = np.clip(actions_np, self.action_space.low, self.action_space.high)

            new_obs, rewards, dones, infos = env.step(env_actions)
            self.num_timesteps += env.num_envs  # SB3's count: every sub-env step, masked or not

            callback.update_locals(locals())
            if not callback.on_step():
                return False
            # Only episodes that started at the round's shared start are reported, not the auto-reset ones.
            self._update_info_buffer([info for info, live in zip(infos, alive, strict=True) if live], dones[alive])
            n_steps += 1

            rollout_buffer.add(
                self._last_obs,
                actions_np,
                None if gaussian_actions is None else gaussian_actions.cpu().numpy(),
                rewards,
                alive,
                log_probs,
                dist_params,
                trainable=np.zeros_like(alive) if forced else None,
            )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones
            alive = alive & ~dones  # steps after an env's first done belong to an unseeded auto-reset episode

        rollout_buffer.compute_group_advantages()
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def compute_loss(
        self, rollout_data: GroupRolloutBufferSamples, clip_range: float, steps_per_trajectory: float
    ) -> tuple[th.Tensor, dict[str, float]]:
        """The total T-GRPO loss (eq. 29) of a minibatch, and its parts for logging.

        :param rollout_data: A minibatch of valid steps.
        :param clip_range: epsilon of eq. 27.
        :param steps_per_trajectory: valid steps of the round divided by its number of trajectories. With
            ``loss_aggregation="trajectory"``, ``steps_per_trajectory * mean(...)`` over a minibatch is an unbiased
            estimate of ``1/G sum_j sum_t (...)`` of eqs. 28-29 (and equal to it for the whole round).
        :return: the loss and the per-step means of its terms.
        """
        actions = rollout_data.actions
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        distribution = self.policy.get_distribution(rollout_data.observations)
        log_prob = _log_prob(distribution, actions, rollout_data.gaussian_actions)
        advantages = rollout_data.advantages

        ratio = th.exp(log_prob - rollout_data.old_log_prob)  # eq. 26
        surrogate = th.min(ratio * advantages, th.clamp(ratio, 1 - clip_range, 1 + clip_range) * advantages)  # eq. 27
        if rollout_data.old_dist_params is not None:
            kl = analytic_kl(rollout_data.old_dist_params, distribution)  # D_KL(pi_old || pi_theta) of eq. 29
        else:
            kl = k3_kl(log_prob, rollout_data.old_log_prob)
        entropy = distribution.entropy()
        entropy = -log_prob if entropy is None else entropy  # single-sample estimate where there is no closed form

        scale = steps_per_trajectory if self.loss_aggregation == "trajectory" else 1.0
        policy_loss = -scale * surrogate.mean()  # eq. 28
        kl_penalty = scale * kl.mean()  # eq. 29
        entropy_loss = -scale * entropy.mean()
        loss = policy_loss + self.kl_coef * kl_penalty + self.ent_coef * entropy_loss

        with th.no_grad():
            stats = {
                "policy_gradient_loss": -surrogate.mean().item(),
                "kl": kl.mean().item(),
                "entropy_loss": -entropy.mean().item(),
                "approx_kl": k3_kl(log_prob, rollout_data.old_log_prob).mean().item(),
                "clip_fraction": th.mean((th.abs(ratio - 1) > clip_range).float()).item(),
            }
        return loss, stats

    def train(self) -> None:
        """Update the policy on the round in the rollout buffer (Algorithm 3, lines 8-9)."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        steps_per_trajectory = self.rollout_buffer.n_trainable / self.n_envs

        history: dict[str, list[float]] = {}
        continue_training = True
        for epoch in range(self.n_epochs):
            for rollout_data in self.rollout_buffer.get(self.batch_size, balanced=self.balanced_batches):
                loss, stats = self.compute_loss(rollout_data, clip_range, steps_per_trajectory)
                if self.target_kl is not None and stats["approx_kl"] > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {stats['approx_kl']:.2f}")
                    break
                for key, value in stats.items():
                    history.setdefault(key, []).append(value)
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break

        for key in ("entropy_loss", "policy_gradient_loss", "kl", "approx_kl", "clip_fraction"):
            if key in history:
                self.logger.record(f"train/{key}", float(np.mean(history[key])))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/group_return_std", float(self.rollout_buffer.group_std.mean()))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)

    def learn(
        self: SelfTGRPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "TGRPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTGRPO:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
