"""MAIT trajectory output layer (paper Sec. III-B, eqs. 14-16).

Discrete head (eqs. 14-15): :class:`PointerHead` scores every candidate stop for every UAV and
:class:`ConflictMaskedPointerDistribution` turns the scores into the joint distribution of one decision step, in
which UAVs choose in index order and a node stop taken by an earlier UAV is masked for the later ones (the depot,
stop 0, can be shared). The continuous head (eq. 16) is SB3's
:class:`~stable_baselines3.common.distributions.SquashedDiagGaussianDistribution` over a linear map of the UAV
tokens; the policy builds it (see :class:`armait_policies.policies.MaitPolicy`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TypeVar

import torch as th
from stable_baselines3.common.distributions import Distribution
from torch import nn
from torch.nn import functional as F

from armait_policies.attention import masked_mean
from armait_policies.extractor import PairFeatures
from armait_policies.grouped import InstanceGroups, keys_product, transposed_product

#: Logit given to masked stops: finite, so entropies stay free of ``0 * inf``; its probability underflows to 0.
MASKED_LOGIT = -1e8
#: Index of the depot stop: the one stop several UAVs may take in the same step.
DEPOT_STOP = 0
#: Floor of the distances in the distance prior, so a stop under the agent gets a large finite bonus, not log(0).
MIN_DISTANCE = 1e-6
#: A clipped logit at or beyond this share of the clipping C counts as saturated (tanh' = 1 - 0.99^2 ~ 0.02 there).
SATURATED_SHARE = 0.99

SelfConflictMaskedPointerDistribution = TypeVar(
    "SelfConflictMaskedPointerDistribution", bound="ConflictMaskedPointerDistribution"
)


class PointerHead(nn.Module):
    """Pointer logits of the discrete head (eq. 14 before the softmax), Attention-Model style.

    ``u_{m,k} = C tanh(q_m . k_k / sqrt(d))`` with the query ``q_m = W_q [h_m ; g]`` from UAV token ``h_m`` and the
    graph context ``g`` (the mean of the real stop tokens), and the key ``k_k = W_k s_k`` from stop token ``s_k``.
    ``C`` is the tanh clipping of Kool et al. (2019) (10 there); ``C = 0`` turns clipping off.

    With ``distance_bias`` alpha > 0 the logits are reshaped by the agent's distance ``d_{m,k}`` to each stop,
    ``u_{m,k} - alpha log d_{m,k}``, so eq. 15's softmax becomes ``pi_m(k) ~ exp(u_{m,k}) d_{m,k}^-alpha``: the
    distance-aware attention reshaping (DAR) of Wang et al. (2024), a prior with no weights. Where the policy is unsure
    between stops, the nearer one wins; that matters most on instances larger than the training ones, whose scores
    spread over more candidates (docs/benchmarks.md measures both). ``log d`` does not depend on the distances' unit.

    :param d_model: token width d
    :param tanh_clipping: C
    :param distance_bias: alpha (0: no prior)
    """

    def __init__(self, d_model: int, tanh_clipping: float = 10.0, distance_bias: float = 0.0) -> None:
        super().__init__()
        if tanh_clipping < 0:
            raise ValueError(f"tanh_clipping must be >= 0, got {tanh_clipping}")
        if not (math.isfinite(distance_bias) and distance_bias >= 0):
            raise ValueError(f"distance_bias must be >= 0 and finite, got {distance_bias}")
        self.tanh_clipping = tanh_clipping
        self.distance_bias = float(distance_bias)
        self.query = nn.Linear(2 * d_model, d_model, bias=False)
        self.key = nn.Linear(d_model, d_model, bias=False)
        #: While a list (:func:`pointer_saturation`), each forward appends (clipped, total): how many of its clipped
        #: logits sit at the clipping, ``|u| >= SATURATED_SHARE * C``, where ``tanh`` passes almost no gradient.
        self.saturation: list[tuple[int, int]] | None = None

    def forward(
        self,
        agents: th.Tensor,
        stops: th.Tensor,
        stop_mask: th.Tensor,
        groups: InstanceGroups | None = None,
        distances: th.Tensor | None = None,
    ) -> th.Tensor:
        """
        :param agents: UAV tokens (B, M, d)
        :param stops: stop tokens (B, K, d), stop 0 the depot; with ``groups``, per instance (U, K, d)
        :param stop_mask: (B, K) bool, True for real stops; (U, K) with ``groups``
        :param groups: the instance of each row when ``stops`` holds one row per instance (keys computed once each)
        :param distances: (B, M, K) distance from each agent to each stop; needed when ``distance_bias > 0``
        :return: logits (B, M, K), unmasked
        """
        graph = masked_mean(stops, stop_mask)
        if groups is not None:
            graph = groups.per_row(graph)
        context = graph.unsqueeze(1).expand(-1, agents.shape[1], -1)
        query = self.query(th.cat([agents, context], dim=-1))
        if groups is None:
            scores = query @ self.key(stops).transpose(1, 2)
        else:
            key = groups.derived(self.key, self.key, stops)
            scores = groups.apply(keys_product, query, key, transposed_product)
        scores = scores / math.sqrt(query.shape[-1])  # scaled dot product
        if self.tanh_clipping > 0:
            scores = self.tanh_clipping * th.tanh(scores)
            if self.saturation is not None:
                clipped = scores.detach().abs() >= SATURATED_SHARE * self.tanh_clipping
                self.saturation.append((int(clipped.sum()), clipped.numel()))
        if self.distance_bias > 0:
            if distances is None or distances.shape != scores.shape:
                shape = None if distances is None else tuple(distances.shape)
                raise ValueError(f"distance_bias > 0 needs distances of shape {tuple(scores.shape)}, got {shape}")
            scores = scores - self.distance_bias * th.log(distances.clamp_min(MIN_DISTANCE))
        return scores


@contextmanager
def pointer_saturation(module: nn.Module) -> Iterator[list[tuple[int, int]]]:
    """Count, while the block runs, the clipped logits of every :class:`PointerHead` in ``module`` that sit at the
    clipping (:data:`SATURATED_SHARE`). A policy whose logits all sit there has stalled: the tanh passes no gradient,
    and a greedy decoding breaks the ties of equal logits by index (docs/scale.md, seed 1 of attention-only).

    :return: the (clipped, total) counts of each forward, filled as the block runs
    """
    heads = [head for head in module.modules() if isinstance(head, PointerHead)]
    counts: list[tuple[int, int]] = []
    for head in heads:
        head.saturation = counts
    try:
        yield counts
    finally:
        for head in heads:
            head.saturation = None


class OffsetHead(nn.Module):
    """Mean of the continuous head (eq. 16 before the tanh) as a pointer over the stops, for displacement actions.

    ``mu_m = g C sum_k softmax_k(u_mk) r_mk + W h_m``: ``u_mk`` are pointer scores from UAV token ``h_m`` and stop
    token ``s_k`` (as :class:`PointerHead`, plus a learned bias on the pair features ``x_mk`` of
    ``node_state="pairs"``), ``r_mk`` is the offset from UAV m to stop k in the observation's position units, ``C``
    a fixed scale (position units to action units, about X^max / d^max) and ``g`` a learned gain that starts at 0,
    as ``W`` starts near 0 (gain 0.01), so the initial mean is a neutral action (hovering). The policy then learns
    *where to fly* as a choice among the UEs, which a linear map of one token only reaches through the attention
    layers before it.

    :param d_model: token width d
    :param pair_features: width p of the pair features (the last three are the offset and the distance)
    :param offset_scale: C
    """

    def __init__(self, d_model: int, pair_features: int, offset_scale: float) -> None:
        super().__init__()
        if not (math.isfinite(offset_scale) and offset_scale > 0):
            raise ValueError(f"offset_scale must be > 0 and finite, got {offset_scale}")
        self.offset_scale = float(offset_scale)
        self.query = nn.Linear(d_model, d_model, bias=False)
        self.key = nn.Linear(d_model, d_model, bias=False)
        self.pair_bias = nn.Linear(pair_features, 1, bias=False)
        self.gain = nn.Parameter(th.zeros(()))
        self.linear = nn.Linear(d_model, 2)

    def forward(
        self, agents: th.Tensor, stops: th.Tensor, stop_mask: th.Tensor, groups: InstanceGroups, pairs: PairFeatures
    ) -> th.Tensor:
        """
        :param agents: UAV tokens (B, M, d)
        :param stops: stop tokens of the distinct instances (U, K, d)
        :param stop_mask: (U, K) bool, True for real stops
        :param groups: the instance of each row
        :param pairs: the pair features
        :return: the pre-tanh means (B, M, 2)
        """
        query = self.query(agents)
        key = groups.derived(self.key, self.key, stops)
        scores = groups.apply(keys_product, query, key, transposed_product)
        # The per-agent part of the pair bias is the same for every stop of a row, so the softmax drops it.
        scores = pairs.add_projection(scores.unsqueeze(1) / math.sqrt(query.shape[-1]), self.pair_bias.weight)[0]
        scores = scores.squeeze(1)
        if not stop_mask.all():  # every instance has a row, so its rows see padding only where it has some
            scores = scores.masked_fill(~groups.per_row(stop_mask).unsqueeze(1), float("-inf"))
        weights = th.softmax(scores, dim=-1)
        # sum_k w_mk (p_k - a_m) = sum_k w_mk p_k - a_m, as the weights sum to 1
        attended = pairs.attend_positions(weights) - pairs.agent_positions
        return self.gain * self.offset_scale * attended + self.linear(agents)


class ConflictMaskedPointerDistribution(Distribution):
    """Joint distribution of all UAVs' next stops in one step (eqs. 14-15), with in-step conflict masking.

    UAV m chooses from ``softmax(u_m)`` under the mask ``M_m(a_<m) = mask_m AND NOT taken(a_<m)``, where
    ``taken`` holds the node stops (not the depot) chosen by UAVs 0..m-1. If that leaves UAV m nothing (only possible
    when the env's mask allows no depot), it falls back to ``mask_m`` and the env resolves the conflict. The logits do
    not depend on earlier choices, only the masks do, so one encoder pass serves every UAV.

    - ``log_prob(a) = sum_m log pi_m(a_m | a_<m)`` (chain rule).
    - ``entropy()`` is the chain-rule estimator ``sum_m H(pi_m(. | a_<m))`` at the joint action most recently passed
      to :meth:`log_prob` or produced by :meth:`sample` / :meth:`mode` (a fresh sample if there is none). For
      ``a ~ pi`` it is an unbiased estimate of the joint entropy, ``E_a[sum_m H(pi_m(.|a_<m))] = H(A)``; PPO's
      ``evaluate_actions`` evaluates it at the buffer's (behaviour-policy) actions, as usual for such estimators.

    :param n_agents: M, the number of UAVs
    :param n_stops: K, the number of stops per UAV (depot + node slots)
    """

    def __init__(self, n_agents: int, n_stops: int) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.n_stops = n_stops
        self.logits: th.Tensor | None = None
        self.mask: th.Tensor | None = None
        self._actions: th.Tensor | None = None

    def proba_distribution_net(
        self, latent_dim: int, tanh_clipping: float = 10.0, distance_bias: float = 0.0
    ) -> PointerHead:
        """The layer that produces this distribution's logits from UAV and stop tokens.

        :param latent_dim: token width d
        :param tanh_clipping: C of :class:`PointerHead`
        :param distance_bias: alpha of :class:`PointerHead`'s distance prior
        :return: the pointer head
        """
        return PointerHead(latent_dim, tanh_clipping, distance_bias)

    def proba_distribution(
        self: SelfConflictMaskedPointerDistribution, logits: th.Tensor, mask: th.Tensor
    ) -> SelfConflictMaskedPointerDistribution:
        """Set the logits and the env's mask.

        :param logits: (B, M, K) pointer logits
        :param mask: (B, M, K), nonzero where UAV m may choose stop k
        :return: self
        """
        if logits.shape[1:] != (self.n_agents, self.n_stops):
            raise ValueError(f"logits must have shape (B, {self.n_agents}, {self.n_stops}), got {tuple(logits.shape)}")
        if mask.shape != logits.shape:
            raise ValueError(f"mask must have the logits' shape {tuple(logits.shape)}, got {tuple(mask.shape)}")
        self.logits = logits
        self.mask = mask.bool()
        self._actions = None
        self.distribution = []  # the joint has no single torch distribution; see _step_logits
        return self

    def _step_logits(self, agent: int, taken: th.Tensor) -> th.Tensor:
        """Masked logits of UAV ``agent`` given the node stops ``taken`` (B, K) by the UAVs before it."""
        assert self.logits is not None and self.mask is not None, "call proba_distribution() first"
        allowed = self.mask[:, agent]
        free = allowed & ~taken
        allowed = th.where(free.any(dim=-1, keepdim=True), free, allowed)  # fallback: see the class docstring
        return th.where(allowed, self.logits[:, agent], th.full_like(self.logits[:, agent], MASKED_LOGIT))

    def conditional_logits(self, actions: th.Tensor) -> th.Tensor:
        """Masked logits of every UAV given the earlier UAVs' entries of ``actions``.

        :param actions: joint actions (B, M)
        :return: (B, M, K); row m is the logits of ``pi_m(. | a_<m)``
        """
        assert self.logits is not None
        actions = actions.reshape(-1, self.n_agents).long()
        chosen = F.one_hot(actions, self.n_stops).bool()
        chosen[..., DEPOT_STOP] = False  # the depot can be shared
        taken = th.zeros_like(chosen[:, 0])
        rows = []
        for agent in range(self.n_agents):
            rows.append(self._step_logits(agent, taken))
            taken = taken | chosen[:, agent]
        return th.stack(rows, dim=1)

    def _decode(self, deterministic: bool) -> th.Tensor:
        assert self.logits is not None
        taken = th.zeros_like(self.logits[:, 0], dtype=th.bool)
        choices = []
        for agent in range(self.n_agents):
            logits = self._step_logits(agent, taken)
            # Greedy is eq. 15's argmax; sampling draws from the masked softmax.
            choice = logits.argmax(dim=-1) if deterministic else th.distributions.Categorical(logits=logits).sample()
            choices.append(choice)
            taken = taken | F.one_hot(choice, self.n_stops).bool()
            taken[:, DEPOT_STOP] = False
        self._actions = th.stack(choices, dim=1)
        return self._actions

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        """
        :param actions: joint actions (B, M), one stop index per UAV
        :return: (B,) log-probability of the joint action
        """
        actions = actions.reshape(-1, self.n_agents).long()
        self._actions = actions
        log_probs = th.log_softmax(self.conditional_logits(actions), dim=-1)
        return log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1).sum(dim=1)

    def entropy(self) -> th.Tensor:
        """
        :return: (B,) chain-rule entropy estimate at the current joint action (see the class docstring)
        """
        actions = self._actions if self._actions is not None else self._decode(deterministic=False)
        logits = self.conditional_logits(actions)
        log_probs = th.log_softmax(logits, dim=-1)
        terms = log_probs.exp() * log_probs
        terms = th.where(logits > MASKED_LOGIT, terms, th.zeros_like(terms))  # masked stops contribute 0
        return -terms.sum(dim=(1, 2))

    def sample(self) -> th.Tensor:
        """
        :return: (B, M) joint action sampled UAV by UAV under the conflict masks
        """
        return self._decode(deterministic=False)

    def mode(self) -> th.Tensor:
        """
        :return: (B, M) greedy joint action: each UAV in turn takes its most probable free stop (eq. 15)
        """
        return self._decode(deterministic=True)

    def actions_from_params(self, logits: th.Tensor, mask: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """
        :param logits: (B, M, K)
        :param mask: (B, M, K)
        :param deterministic: greedy instead of sampled
        :return: (B, M) joint actions
        """
        self.proba_distribution(logits, mask)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, logits: th.Tensor, mask: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param logits: (B, M, K)
        :param mask: (B, M, K)
        :return: sampled joint actions (B, M) and their log-probabilities (B,)
        """
        actions = self.actions_from_params(logits, mask)
        return actions, self.log_prob(actions)
