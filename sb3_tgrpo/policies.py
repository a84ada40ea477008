"""Critic-free policies for T-GRPO: actor-only ``ActorCriticPolicy`` subclasses (no value-network parameters).

- Box actions use SB3's :class:`~stable_baselines3.common.distributions.SquashedDiagGaussianDistribution`:
  ``forward`` and ``predict`` return ``tanh`` samples in [-1, 1] and ``unscale_action`` maps them to the env bounds.
- Discrete, MultiDiscrete and MultiBinary actions with a Dict observation holding an ``action_mask`` key use
  sb3-contrib's maskable distributions, with the mask read from the observation, so ``predict``,
  ``evaluate_policy`` and ``EvalCallback`` respect it without any extra argument.
- ``values`` are zeros wherever the SB3 API returns them (there is no critic).

``MaitPolicy`` is the MAIT policy of :mod:`armait_policies.policies` built with ``with_critic=False``; it is
imported on first access, so using T-GRPO with an MLP does not import MAIT.
"""

from __future__ import annotations

import functools
from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.distributions import make_masked_proba_distribution
from stable_baselines3.common.distributions import (
    DiagGaussianDistribution,
    Distribution,
    SquashedDiagGaussianDistribution,
    make_proba_distribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

ACTION_MASK_KEY = "action_mask"
_MASKABLE_SPACES = (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)


def _mask_size(action_space: spaces.Space) -> int:
    """Number of mask entries sb3-contrib's maskable distributions expect for ``action_space``."""
    if isinstance(action_space, spaces.Discrete):
        return int(action_space.n)
    if isinstance(action_space, spaces.MultiDiscrete):
        return int(action_space.nvec.sum())
    return 2 * int(action_space.n)  # MultiBinary: one mask entry per (bit, value) pair


def _actor_arch(net_arch: list[int] | dict[str, list[int]] | None, features_extractor_class: type) -> list[int]:
    """The actor's hidden layers; a critic branch cannot be requested."""
    if net_arch is None:
        return [] if features_extractor_class is NatureCNN else [64, 64]
    if isinstance(net_arch, dict):
        if net_arch.get("vf"):
            raise ValueError(f"net_arch['vf']={net_arch['vf']!r}: T-GRPO policies have no value network")
        return list(net_arch.get("pi", []))
    return list(net_arch)


class CriticFreePolicy(ActorCriticPolicy):
    """Actor-only policy: an :class:`ActorCriticPolicy` whose value branch holds no parameters.

    :param observation_space: Observation space.
    :param action_space: Action space (Box, Discrete, MultiDiscrete or MultiBinary).
    :param lr_schedule: Learning rate schedule (``lr_schedule(1)`` is the initial learning rate).
    :param net_arch: Hidden layers of the actor: a list, or ``dict(pi=[...])``; default ``[64, 64]``.
    :param activation_fn: Activation function.
    :param ortho_init: Whether to use orthogonal initialisation.
    :param log_std_init: Initial log standard deviation of the (pre-squash) Gaussian for Box actions.
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments for the features extractor.
    :param normalize_images: Whether to divide image observations by 255.
    :param optimizer_class: The optimizer, ``th.optim.Adam`` by default.
    :param optimizer_kwargs: Keyword arguments for the optimizer, excluding the learning rate.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        log_std_init: float = 0.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            # An empty value branch: MlpExtractor then passes the features through with no parameters.
            net_arch=dict(pi=_actor_arch(net_arch, features_extractor_class), vf=[]),
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            log_std_init=log_std_init,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            share_features_extractor=True,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    @property
    def uses_action_mask(self) -> bool:
        """Whether the distribution is masked by the observation's ``action_mask``."""
        return (
            isinstance(self.observation_space, spaces.Dict)
            and ACTION_MASK_KEY in self.observation_space.spaces
            and isinstance(self.action_space, _MASKABLE_SPACES)
        )

    def _make_action_dist(self) -> Distribution:
        if isinstance(self.action_space, spaces.Box):
            return SquashedDiagGaussianDistribution(get_action_dim(self.action_space))
        if self.uses_action_mask:
            mask_shape = self.observation_space[ACTION_MASK_KEY].shape
            expected = _mask_size(self.action_space)
            if int(th.Size(mask_shape).numel()) != expected:
                raise ValueError(
                    f"observation_space['{ACTION_MASK_KEY}'].shape={mask_shape} has {th.Size(mask_shape).numel()} "
                    f"entries, but {self.action_space} needs {expected}"
                )
            return make_masked_proba_distribution(self.action_space)
        return make_proba_distribution(self.action_space)

    def _build(self, lr_schedule: Schedule) -> None:
        # ActorCriticPolicy only allows squash_output with gSDE; here every Box policy is a squashed Gaussian.
        self._squash_output = isinstance(self.action_space, spaces.Box)
        self.action_dist = self._make_action_dist()
        self._build_mlp_extractor()
        latent_dim_pi = self.mlp_extractor.latent_dim_pi
        if isinstance(self.action_dist, DiagGaussianDistribution):
            self.action_net, self.log_std = self.action_dist.proba_distribution_net(
                latent_dim=latent_dim_pi, log_std_init=self.log_std_init
            )
        else:
            self.action_net = self.action_dist.proba_distribution_net(latent_dim=latent_dim_pi)
        if self.ortho_init:
            # The gains of SB3's ActorCriticPolicy (sqrt(2) for hidden layers, 0.01 for the action head).
            for module, gain in (
                (self.features_extractor, 2**0.5),
                (self.mlp_extractor, 2**0.5),
                (self.action_net, 0.01),
            ):
                module.apply(functools.partial(self.init_weights, gain=gain))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        for key in ("use_sde", "squash_output", "full_std", "use_expln"):
            data.pop(key)
        return data

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        logits_or_mean = self.action_net(latent_pi)
        if isinstance(self.action_dist, DiagGaussianDistribution):
            return self.action_dist.proba_distribution(logits_or_mean, self.log_std)
        return self.action_dist.proba_distribution(action_logits=logits_or_mean)

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        """The action distribution, masked by ``obs['action_mask']`` where the observation has one.

        :param obs: Observation (tensor or dict of tensors).
        :return: the action distribution.
        """
        features = super().extract_features(obs, self.pi_features_extractor)
        distribution = self._get_action_dist_from_latent(self.mlp_extractor.forward_actor(features))
        if self.uses_action_mask:
            distribution.apply_masking(obs[ACTION_MASK_KEY])  # type: ignore[attr-defined, index]
        return distribution

    @staticmethod
    def _zero_values(obs: PyTorchObs) -> th.Tensor:
        first = next(iter(obs.values())) if isinstance(obs, dict) else obs
        return th.zeros((first.shape[0], 1), device=first.device)

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Sample (or take the mode of) the action.

        :param obs: Observation.
        :param deterministic: Whether to return the mode instead of a sample.
        :return: actions (in [-1, 1] for Box), zero values, log-probabilities.
        """
        distribution = self.get_distribution(obs)
        actions = distribution.get_actions(deterministic=deterministic)
        if isinstance(distribution, SquashedDiagGaussianDistribution):
            log_prob = distribution.log_prob(actions, distribution.gaussian_actions)
        else:
            log_prob = distribution.log_prob(actions)
        actions = actions.reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        return actions, self._zero_values(obs), log_prob

    def evaluate_actions(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """Log-likelihood and entropy of ``actions`` (Box actions in [-1, 1], inverted through atanh).

        :param obs: Observation.
        :param actions: Actions.
        :return: zero values, log-likelihood of the actions, entropy (``None`` for the squashed Gaussian).
        """
        distribution = self.get_distribution(obs)
        return self._zero_values(obs), distribution.log_prob(actions), distribution.entropy()

    def predict_values(self, obs: PyTorchObs) -> th.Tensor:
        """Zeros: the policy has no critic.

        :param obs: Observation.
        :return: a ``(batch, 1)`` tensor of zeros.
        """
        return self._zero_values(obs)


class CriticFreeCnnPolicy(CriticFreePolicy):
    """:class:`CriticFreePolicy` with SB3's NatureCNN features extractor (image observations)."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class CriticFreeMultiInputPolicy(CriticFreePolicy):
    """:class:`CriticFreePolicy` with SB3's CombinedExtractor (Dict observations)."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any
    ):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


MlpPolicy = CriticFreePolicy
CnnPolicy = CriticFreeCnnPolicy
MultiInputPolicy = CriticFreeMultiInputPolicy


@functools.cache
def _critic_free_mait_policy() -> type[ActorCriticPolicy]:
    from armait_policies.policies import MaitPolicy as _MaitPolicy

    class MaitPolicy(_MaitPolicy):  # type: ignore[misc, valid-type]
        """MAIT (:class:`armait_policies.policies.MaitPolicy`) without a critic, for T-GRPO."""

        def __init__(self, *args: Any, with_critic: bool = False, **kwargs: Any):
            super().__init__(*args, with_critic=with_critic, **kwargs)

    # Importable as sb3_tgrpo.policies.MaitPolicy, so saved models pickle the class by reference.
    MaitPolicy.__module__ = __name__
    MaitPolicy.__qualname__ = "MaitPolicy"
    return MaitPolicy


def __getattr__(name: str) -> Any:
    if name == "MaitPolicy":
        return _critic_free_mait_policy()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
