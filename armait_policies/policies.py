"""``MaitPolicy``: the MAIT actor-critic policy for SB3 on-policy algorithms (PPO, A2C) and T-GRPO.

The action head is chosen from the action space:

- ``MultiDiscrete([K] * M)`` (the discrete env): the pointer head with in-step conflict masking (eqs. 14-15),
  :class:`~armait_policies.heads.ConflictMaskedPointerDistribution`; the mask is the observation's ``action_mask``
  (all real stops when absent), so ``predict()`` respects it with no extra argument.
- ``Box`` (the continuous env, shape (M, K); or (K,) for one agent): eq. 16, ``Tanh(W h) S``. The mean ``W h`` of a
  pre-tanh Gaussian with a learned, state-independent log-std (one per action component, shared by the agents) feeds
  SB3's ``SquashedDiagGaussianDistribution``; the policy is ``squash_output=True``, so its actions lie in [-1, 1]
  and SB3's ``unscale_action`` maps them affinely onto ``[low, high]`` (this is ``S``). After ``sample()`` /
  ``mode()`` the distribution's ``gaussian_actions`` hold the pre-tanh values.
- ``Discrete(K)`` with a Dict observation (one agent token, e.g. the data-collection env's sequential mode): the
  pointer head of the one agent over the K stops, masked by ``action_mask`` (shape (1, K)).
- ``Discrete(n)`` with a token Box (one agent, e.g. highway-env): a categorical head ``softmax(W h_agent)`` on the
  agent token.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    Distribution,
    SquashedDiagGaussianDistribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from armait_policies.extractor import ENCODINGS, MaitExtractor, MaitTokens
from armait_policies.heads import ConflictMaskedPointerDistribution, OffsetHead

#: ``continuous_head`` values: ``"linear"`` (eq. 16's ``W h``) or ``"offset"`` (:class:`OffsetHead`).
CONTINUOUS_HEADS = ("linear", "offset")


#: The key of the flat form that holds further ``MaitExtractor`` arguments (architectures.yml's ``locate_agents`` and
#: ``node_state``, say).
EXTRA_EXTRACTOR_KEY = "extractor_kwargs"


def extractor_parameters() -> dict[str, inspect.Parameter]:
    """``MaitExtractor``'s keyword arguments (all but the observation space): the keys ``features_extractor_kwargs``
    and the flat form may hold, with their defaults and annotations (``--set policy.NAME`` reads them)."""
    parameters = inspect.signature(MaitExtractor.__init__).parameters
    return {name: parameter for name, parameter in parameters.items() if name not in ("self", "observation_space")}


def nest_extractor_arguments(
    features_extractor_kwargs: Mapping[str, Any] | None, flat: Mapping[str, Any]
) -> dict[str, Any]:
    """``MaitExtractor``'s arguments from the two forms ``MaitPolicy`` takes: SB3's ``features_extractor_kwargs``,
    and the flat form, in which they sit beside the policy's own arguments with more of them under
    ``extractor_kwargs``. The flat form is what architectures.yml, the recipes, the rl-zoo configs and every
    checkpoint and model file saved before ``features_extractor_kwargs`` write; this is the one place it is read.

    :param features_extractor_kwargs: the nested form, or None
    :param flat: the flat form (the policy's keyword arguments that are not its own)
    :return: the extractor's arguments; where both forms give one, the flat one (an override of one argument of a
        policy rebuilt from ``_get_constructor_parameters()``)
    :raises ValueError: naming every key that is not a ``MaitExtractor`` argument, and a key the flat form gives
        twice
    """
    flat = dict(flat)
    extra = dict(flat.pop(EXTRA_EXTRACTOR_KEY, None) or {})
    known = extractor_parameters()
    forms = (("features_extractor_kwargs", features_extractor_kwargs or {}), ("MaitPolicy", flat))
    for where, arguments in (*forms, (EXTRA_EXTRACTOR_KEY, extra)):
        unknown = sorted(set(arguments) - set(known))
        if unknown:
            raise ValueError(f"{where}: {unknown} are not MaitExtractor arguments (it takes {sorted(known)})")
    twice = sorted(set(flat) & set(extra))
    if twice:
        raise ValueError(f"MaitPolicy: {twice} given both flat and in {EXTRA_EXTRACTOR_KEY}")
    return {**(features_extractor_kwargs or {}), **flat, **extra}


class MaitPolicy(ActorCriticPolicy):
    """MAIT policy (paper Sec. III-B): MAIT extractor, a pointer / squashed-Gaussian / categorical head and an
    optional value MLP on the pooled features.

    :param observation_space: a ``Dict`` following docs/conventions.md, or a ``Box`` (tokens, features)
    :param action_space: ``MultiDiscrete``, ``Box`` or ``Discrete`` (see the module docstring)
    :param lr_schedule: learning-rate schedule
    :param features_extractor_kwargs: :class:`~armait_policies.extractor.MaitExtractor`'s arguments (``d_model``,
        ``n_layers``, ``encoder``, ``encoder_kwargs``, ...), as SB3 takes them. Two defaults differ from the
        extractor's: ``encoding`` is ``"auto"`` (``"cached"`` for Dict observations, ``"per_step"`` for Box ones) and
        ``agent_distances`` is on when ``distance_bias > 0``
    :param tanh_clipping: C of the pointer logits (eq. 14)
    :param distance_bias: alpha of the pointer head's distance prior, ``u - alpha log d`` (0: none; see
        :class:`~armait_policies.heads.PointerHead`); it has no weights, so it can be set on a trained policy
    :param continuous_head: the Box head's mean: ``"linear"``, eq. 16's ``W h`` per agent token; ``"offset"``, a
        pointer over the stops whose attended offset is the displacement (:class:`armait_policies.heads.OffsetHead`;
        displacement actions with ``node_state="pairs"``)
    :param offset_scale: ``C`` of the offset head (position units to action units)
    :param with_critic: build a value network; False (T-GRPO) builds none and every value output is zero
    :param net_arch: hidden sizes of the value MLP (a list, or a dict whose ``vf`` entry is used)
    :param activation_fn: activation of the value MLP
    :param ortho_init: orthogonal init of the value MLP (gain sqrt 2, output 1) and the action output layer (0.01)
    :param use_sde: accepted because SB3 always passes it; True raises ``ValueError``
    :param log_std_init: initial log-std of the continuous head
    :param normalize_images: unused (no image keys); kept for SB3
    :param optimizer_class: optimizer
    :param optimizer_kwargs: optimizer keyword arguments (default for Adam: ``eps=1e-5``)
    :param flat_extractor_arguments: the flat form of the extractor's arguments (:func:`nest_extractor_arguments`):
        ``MaitExtractor``'s keywords beside the policy's, and ``extractor_kwargs``, a mapping of more
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        features_extractor_kwargs: dict[str, Any] | None = None,
        tanh_clipping: float = 10.0,
        distance_bias: float = 0.0,
        continuous_head: str = "linear",
        offset_scale: float = 10.0,
        with_critic: bool = True,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        use_sde: bool = False,
        log_std_init: float = 0.0,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **flat_extractor_arguments: Any,
    ) -> None:
        if use_sde:
            raise ValueError("use_sde must be False for MaitPolicy (no gSDE head), got use_sde=True")
        if continuous_head not in CONTINUOUS_HEADS:
            raise ValueError(f"continuous_head must be one of {CONTINUOUS_HEADS}, got {continuous_head!r}")
        arguments = nest_extractor_arguments(features_extractor_kwargs, flat_extractor_arguments)
        encoding = arguments.get("encoding", "auto")
        if encoding != "auto" and encoding not in ENCODINGS:
            raise ValueError(f"encoding must be 'auto' or one of {ENCODINGS}, got {encoding!r}")
        if encoding == "auto":
            encoding = "per_step" if isinstance(observation_space, spaces.Box) else "cached"
        if optimizer_kwargs is None:
            optimizer_kwargs = {"eps": 1e-5} if optimizer_class == th.optim.Adam else {}
        # ActorCriticPolicy.__init__ would build an MLP extractor and SB3's own heads (and forbids squash_output
        # without gSDE), so the base policy is initialised directly and the MAIT parts are built here.
        BasePolicy.__init__(
            self,
            observation_space,
            action_space,
            features_extractor_class=MaitExtractor,
            features_extractor_kwargs={"agent_distances": distance_bias > 0, **arguments, "encoding": encoding},
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=isinstance(action_space, spaces.Box),
            normalize_images=normalize_images,
        )
        # as given (``encoding`` possibly "auto"), so a rebuilt policy resolves its defaults again
        self._extractor_arguments = arguments
        self.tanh_clipping = tanh_clipping
        self.distance_bias = distance_bias
        self.continuous_head = continuous_head
        self.offset_scale = offset_scale
        self.with_critic = with_critic
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.ortho_init = ortho_init
        self.use_sde = False
        self.dist_kwargs = None
        self.log_std_init = log_std_init
        self.share_features_extractor = True

        self.features_extractor: MaitExtractor = self.make_features_extractor()  # type: ignore[assignment]
        self.features_dim = self.features_extractor.features_dim
        self.pi_features_extractor = self.features_extractor
        self.vf_features_extractor = self.features_extractor
        self.action_dist = self._make_action_dist()
        if distance_bias and not isinstance(self.action_dist, ConflictMaskedPointerDistribution):
            raise ValueError(
                f"distance_bias={distance_bias} needs the pointer head (a Dict observation with a MultiDiscrete or "
                f"Discrete action space), got a {type(self.action_dist).__name__} head"
            )
        self._build(lr_schedule)

    @classmethod
    def flat_parameters(cls) -> dict[str, inspect.Parameter]:
        """Every keyword of the flat form: the policy's own arguments, ``MaitExtractor``'s and ``extractor_kwargs``
        (what a recipe's ``policy_kwargs`` and ``--set policy.NAME`` may name)."""
        skip = {"self", "observation_space", "action_space", "lr_schedule", "features_extractor_kwargs"}
        own = {
            name: parameter
            for name, parameter in inspect.signature(cls.__init__).parameters.items()
            if name not in skip and parameter.kind is not inspect.Parameter.VAR_KEYWORD
        }
        extra = inspect.Parameter(
            EXTRA_EXTRACTOR_KEY, inspect.Parameter.KEYWORD_ONLY, default=None, annotation="dict[str, Any] | None"
        )
        return {**own, **extractor_parameters(), EXTRA_EXTRACTOR_KEY: extra}

    # ------------------------------------------------------------------ construction
    def _make_action_dist(self) -> Distribution:
        space = self.action_space
        extractor = self.features_extractor
        n_agents = extractor.n_agents
        if isinstance(space, spaces.MultiDiscrete) or (isinstance(space, spaces.Discrete) and not extractor.is_box):
            if extractor.is_box:
                raise ValueError("a MultiDiscrete action_space needs a Dict observation_space with nodes and uavs")
            nodes_space = self.observation_space["nodes"]  # type: ignore[index]
            n_stops = nodes_space.shape[0] + int(extractor.has_depot)
            if isinstance(space, spaces.Discrete):
                if n_agents != 1 or int(space.n) != n_stops:
                    raise ValueError(
                        f"a Discrete action_space with a Dict observation must be Discrete({n_stops}) (depot + nodes) "
                        f"with one UAV token, got Discrete({int(space.n)}) and {n_agents} UAV tokens"
                    )
            elif space.nvec.shape != (n_agents,) or np.any(space.nvec != n_stops):
                raise ValueError(
                    f"action_space must be MultiDiscrete([{n_stops}] * {n_agents}) (depot + nodes per UAV), "
                    f"got nvec={space.nvec.tolist()}"
                )
            return ConflictMaskedPointerDistribution(n_agents, n_stops)
        if isinstance(space, spaces.Box):
            action_dim = int(np.prod(space.shape))
            if action_dim % n_agents:
                raise ValueError(f"Box action_space shape {space.shape} does not split over {n_agents} agent tokens")
            if not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
                raise ValueError("Box action_space must have finite low and high (they define the scale S of eq. 16)")
            return SquashedDiagGaussianDistribution(action_dim)
        if isinstance(space, spaces.Discrete):
            if n_agents != 1:
                raise ValueError(f"a Discrete action_space needs exactly one agent token, got {n_agents}")
            return CategoricalDistribution(int(space.n))
        raise ValueError(
            f"action_space must be MultiDiscrete, Box or Discrete for MaitPolicy, got {type(space).__name__}"
        )

    def _value_arch(self) -> list[int]:
        if self.net_arch is None:
            return [64]
        if isinstance(self.net_arch, dict):
            return list(self.net_arch.get("vf", []))
        return list(self.net_arch)

    def _build(self, lr_schedule: Schedule) -> None:
        """Create the action head, the value network (if any) and the optimizer.

        :param lr_schedule: learning-rate schedule; ``lr_schedule(1)`` is the initial rate
        """
        d_model = self.features_extractor.d_model
        if isinstance(self.action_dist, ConflictMaskedPointerDistribution):
            self.action_net: nn.Module = self.action_dist.proba_distribution_net(
                d_model, self.tanh_clipping, self.distance_bias
            )
            output_layers: list[nn.Module] = [self.action_net.query]
        elif isinstance(self.action_dist, SquashedDiagGaussianDistribution):
            per_agent = self.action_dist.action_dim // self.features_extractor.n_agents
            if self.continuous_head == "offset":
                pair_features = self.features_extractor.n_pair_features
                if pair_features == 0 or per_agent != 2:
                    raise ValueError(
                        "continuous_head='offset' needs extractor_kwargs node_state='pairs' and 2 action components "
                        f"per agent (a displacement), got node_state={self.features_extractor.node_state!r} and "
                        f"{per_agent}"
                    )
                self.action_net = OffsetHead(d_model, pair_features, self.offset_scale)
            else:
                self.action_net = nn.Linear(d_model, per_agent)  # W of eq. 16, shared by the agents
            # Only the Gaussian head has ``log_std``: PPO logs ``train/std`` whenever the attribute exists.
            self.log_std = nn.Parameter(th.full((per_agent,), float(self.log_std_init)))
            output_layers = [self.action_net.linear if self.continuous_head == "offset" else self.action_net]
        else:
            self.action_net = nn.Linear(d_model, self.action_dist.action_dim)
            output_layers = [self.action_net]

        self.value_net: nn.Module | None = None
        if self.with_critic:
            layers: list[nn.Module] = []
            width = self.features_dim
            for hidden in self._value_arch():
                layers += [nn.Linear(width, hidden), self.activation_fn()]
                width = hidden
            layers.append(nn.Linear(width, 1))
            self.value_net = nn.Sequential(*layers)
            if self.ortho_init:
                for layer in self.value_net[:-1]:
                    layer.apply(lambda module: self.init_weights(module, gain=np.sqrt(2)))
                self.init_weights(self.value_net[-1], gain=1.0)
        if self.ortho_init:
            for layer in output_layers:
                self.init_weights(layer, gain=0.01)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = BasePolicy._get_constructor_parameters(self)
        data.update(
            dict(
                lr_schedule=self._dummy_schedule,
                features_extractor_kwargs=dict(self._extractor_arguments),
                tanh_clipping=self.tanh_clipping,
                distance_bias=self.distance_bias,
                continuous_head=self.continuous_head,
                offset_scale=self.offset_scale,
                with_critic=self.with_critic,
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                ortho_init=self.ortho_init,
                use_sde=False,
                log_std_init=self.log_std_init,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
            )
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        """Put the policy in training or evaluation mode; a no-op when it already is in ``mode``.

        SB3 calls this on every ``predict()``; walking the ~2000 submodules of a 15-layer MAIT each time costs about a
        millisecond per decision step, so the walk happens only when the mode changes.

        :param mode: True for training mode
        """
        if self.training != mode:
            super().set_training_mode(mode)

    def reset_noise(self, n_envs: int = 1) -> None:
        raise ValueError("reset_noise() needs gSDE, which MaitPolicy does not use (use_sde=False)")

    # ------------------------------------------------------------------ forward passes
    def encode(self, obs: PyTorchObs) -> MaitTokens:
        """Preprocess an observation batch and run the MAIT extractor.

        :param obs: observation batch (tensors)
        :return: the extractor's token outputs
        """
        preprocessed = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        return self.features_extractor.encode(preprocessed)  # type: ignore[arg-type]

    def _distribution_from_tokens(self, tokens: MaitTokens, obs: PyTorchObs) -> Distribution:
        if isinstance(self.action_dist, ConflictMaskedPointerDistribution):
            logits = self.action_net(tokens.agents, tokens.stops, tokens.stop_mask, tokens.groups, tokens.distances)
            stop_mask = tokens.stop_mask if tokens.groups is None else tokens.groups.per_row(tokens.stop_mask)
            mask = stop_mask.unsqueeze(1).expand_as(logits)
            if isinstance(obs, dict) and "action_mask" in obs:
                mask = mask & (obs["action_mask"] > 0.5)
            return self.action_dist.proba_distribution(logits, mask)
        if isinstance(self.action_dist, SquashedDiagGaussianDistribution):
            if self.continuous_head == "offset":
                assert tokens.groups is not None and tokens.pairs is not None
                mean = self.action_net(tokens.agents, tokens.stops, tokens.stop_mask, tokens.groups, tokens.pairs)
            else:
                mean = self.action_net(tokens.agents)  # W h per agent
            mean = mean.flatten(1)  # (B, M * K), eq. 16 before the tanh
            log_std = self.log_std.repeat(tokens.agents.shape[1])
            return self.action_dist.proba_distribution(mean, log_std)
        assert isinstance(self.action_dist, CategoricalDistribution)
        return self.action_dist.proba_distribution(action_logits=self.action_net(tokens.agents[:, 0]))

    def _values(self, tokens: MaitTokens) -> th.Tensor:
        if self.value_net is None:
            return th.zeros((tokens.pooled.shape[0], 1), device=tokens.pooled.device, dtype=tokens.pooled.dtype)
        return self.value_net(tokens.pooled)

    def _log_prob(self, distribution: Distribution, actions: th.Tensor, from_sample: bool = False) -> th.Tensor:
        if isinstance(distribution, SquashedDiagGaussianDistribution):
            flat = actions.reshape(actions.shape[0], -1)
            # Right after sampling, the stored pre-tanh values avoid atanh's error near +-1.
            return distribution.log_prob(flat, distribution.gaussian_actions if from_sample else None)
        if isinstance(distribution, CategoricalDistribution):
            return distribution.log_prob(actions.reshape(-1).long())
        return distribution.log_prob(actions)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param obs: observation batch
        :param deterministic: greedy / mean actions instead of samples
        :return: actions (in [-1, 1] for a Box space), values (zeros without a critic) and log-probabilities
        """
        tokens = self.encode(obs)
        distribution = self._distribution_from_tokens(tokens, obs)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = self._log_prob(distribution, actions, from_sample=True)
        actions = actions.reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        return actions, self._values(tokens), log_prob

    def evaluate_actions(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """
        :param obs: observation batch
        :param actions: actions as stored by the rollout buffer
        :return: values, log-probabilities and entropies (None for the squashed Gaussian, as in SB3)
        """
        tokens = self.encode(obs)
        distribution = self._distribution_from_tokens(tokens, obs)
        log_prob = self._log_prob(distribution, actions)
        return self._values(tokens), log_prob, distribution.entropy()

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        """
        :param obs: observation batch
        :return: the action distribution
        """
        return self._distribution_from_tokens(self.encode(obs), obs)

    def predict_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: observation batch
        :return: (B, 1) values; zeros without a critic
        """
        if self.value_net is None:
            first = next(iter(obs.values())) if isinstance(obs, dict) else obs
            return th.zeros((first.shape[0], 1), device=self.device)
        return self._values(self.encode(obs))

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.get_distribution(observation).get_actions(deterministic=deterministic)
