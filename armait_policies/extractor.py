"""``MaitExtractor``: the MAIT embedding (eq. 1), a token encoder and the UAV decoder, as an SB3 features extractor.

Observations (docs/conventions.md): a ``Dict`` with ``nodes``, ``node_mask``, ``uavs`` and optionally ``depot``,
``step`` and ``action_mask``; or a plain ``Box`` of shape (tokens, features) as highway-env's Kinematics observation
(row 0 the ego vehicle = the one agent token, column 0 the presence flag = the padding mask, columns 1-2 x and y).

Encoding modes (one flag, ``encoding``):

- ``"per_step"``: Algorithm 2 as written: every token (depot, nodes with all features, UAVs), each with ``p_t``, goes
  through the encoder at every step; the decoder reads the encoded UAV and stop tokens.
- ``"uncached"``: the encoder sees the instance (depot and the static node features) and runs at every step; the
  step index, the dynamic node features and the UAV tokens enter through the decoder.
- ``"cached"``: the same function as ``"uncached"``, but the encoder runs once per distinct instance: duplicates in
  a batch are encoded once (by the bytes of their static inputs), and outside autograd the encodings are kept in a
  small LRU cache keyed by those bytes and the parameters' identities and in-place versions, so an optimizer step or
  ``load_state_dict`` invalidates it.

With ``locate_agents`` each agent token also gets the token of the stop it stands on (the nearest real stop to its
position: the depot, or the device it just served), the "last node" context of the Attention Model's decoder that a
construction policy needs to know where its tour is. After the encoder (all modes) the UAV tokens pass
``n_decoder_layers`` pre-RMSNorm decoder layers: multi-head attention from each UAV over [stops ; UAVs] (context and
fleet coordination), then an MLP. ``forward`` returns the
pooled vector ``[mean of real stops ; mean of UAVs]`` (``features_dim = 2 d``) for a value head;
:meth:`MaitExtractor.encode` returns the token tensors for the action heads.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn import functional as F

from armait_policies.attention import MLP, RMS_EPS, masked_mean
from armait_policies.embedding import MaitEmbedding
from armait_policies.encoders import build_encoder
from armait_policies.grouped import InstanceGroups, InstanceMemo, head_matmul, transposed_product

ENCODINGS = ("per_step", "uncached", "cached")
NODE_STATES = ("features", "mask", "pairs")
#: The node states whose stop tokens are encoded once per instance (they need ``encoding="cached"``).
PER_INSTANCE_NODE_STATES = ("mask", "pairs")
#: What ``MaitExtractor.forward`` returns (see its ``features`` parameter).
FEATURES = ("pooled", "agents")
#: Floor of the dynamic node features before their log enters the pair features (``node_state="pairs"``).
PAIR_LOG_FLOOR = 1e-3
DICT_KEYS = ("nodes", "node_mask", "uavs")
OPTIONAL_KEYS = ("depot", "step", "action_mask")
DEFAULT_MAX_STEPS = 1024


class PairFeatures(NamedTuple):
    """Per-(agent, stop) features ``x_mk = [f_k, p_k - a_m, |p_k - a_m|]`` (p wide) of ``node_state="pairs"``: stop
    k's own features ``f_k``, its offset from agent m and their distance. The (B, M, K, p) tensor itself is never built:
    at training batch sizes its copies and skinny products would cost most of the decoder's time. Since the offset is
    a difference of positions, every product with ``x_mk`` splits into a per-stop part, a per-agent part and the
    distance, and only the distance term is per pair.

    :param stop: (B, q + 2, K) ``[f_k, p_k]``, the stop's features followed by its position, one row per feature
        (the layout in which the products with the stops' axis run fastest)
    :param agent_positions: (B, M, 2) ``a_m``
    :param distances: (B, M, K) ``|p_k - a_m|``
    """

    stop: th.Tensor
    agent_positions: th.Tensor
    distances: th.Tensor

    @property
    def width(self) -> int:
        """p, the number of features of ``x_mk``."""
        return self.stop.shape[-2] + 1

    def dense(self) -> th.Tensor:
        """``x_mk`` as one (B, M, K, p) tensor."""
        n_agents = self.agent_positions.shape[1]
        stop = self.stop.mT.unsqueeze(1).expand(-1, n_agents, -1, -1)
        agent = F.pad(self.agent_positions, (stop.shape[-1] - 2, 0)).unsqueeze(2)
        return th.cat([stop - agent, self.distances.unsqueeze(-1)], dim=-1)

    def add_projection(self, scores: th.Tensor, weight: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``scores[b, c, m, k] + x_mk @ weight[c]`` for scores (B, c, M, K) and a (c, p) weight, less the per-agent
        part of the product, ``-a_m @ weight[c, q : q + 2]``, which a softmax over the stops alone does not see.

        :return: the biased scores (B, c, M, K) and the per-agent part's negative, ``a_m @ weight[c, q : q + 2]``
            (B, c, M)
        """
        per_stop = th.einsum("cf,bfk->bck", weight[:, :-1], self.stop).unsqueeze(2)  # as a matmul it copies the stops
        biased = th.addcmul(scores + per_stop, self.distances.unsqueeze(1), weight[:, -1].view(1, -1, 1, 1))
        return biased, (self.agent_positions @ weight[:, -3:-1].T).mT

    def attend(self, weights: th.Tensor, total: th.Tensor) -> th.Tensor:
        """``sum_k a_hmk x_mk`` for attention weights (B, H, M, K) whose sum over k is ``total`` (B, H, M):
        (B, H, M, p)."""
        batch, n_heads, n_agents, n_stops = weights.shape
        stop = (self.stop @ weights.reshape(batch, n_heads * n_agents, n_stops).mT).mT
        stop = stop.reshape(batch, n_heads, n_agents, -1)
        agent = total.unsqueeze(-1) * self.agent_positions.unsqueeze(1)
        distance = th.linalg.vecdot(weights, self.distances.unsqueeze(1)).unsqueeze(-1)
        return th.cat([stop[..., :-2], stop[..., -2:] - agent, distance], dim=-1)

    def attend_positions(self, weights: th.Tensor) -> th.Tensor:
        """``sum_k w_mk p_k`` for weights (B, M, K): (B, M, 2)."""
        return (self.stop[:, -2:] @ weights.mT).mT


class MaitTokens(NamedTuple):
    """The extractor's token outputs.

    :param stops: (B, K, d) stop tokens: the depot (if the observation has one) then the nodes; with ``groups``
        (``node_state="mask"``) one row per distinct instance, (U, K, d)
    :param stop_mask: (B, K) bool, True for real stops; (U, K) with ``groups``
    :param agents: (B, M, d) decoded agent (UAV / ego vehicle) tokens
    :param pooled: (B, 2 d) value-head features
    :param groups: the map from batch rows to the instances of ``stops`` (``node_state="mask"`` only)
    :param distances: (B, M, K) Euclidean distance from each agent to each stop, in the observation's position units
        (Dict observations with ``locate_agents`` or ``agent_distances``; otherwise None)
    :param pairs: the pair features of ``node_state="pairs"`` (otherwise None)
    """

    stops: th.Tensor
    stop_mask: th.Tensor
    agents: th.Tensor
    pooled: th.Tensor
    groups: InstanceGroups | None = None
    distances: th.Tensor | None = None
    pairs: PairFeatures | None = None


class ParsedObservation(NamedTuple):
    nodes: th.Tensor  # (B, N, F_node)
    node_mask: th.Tensor  # (B, N) bool
    node_positions: th.Tensor  # (B, N, 2) in [0, 1]
    agents: th.Tensor  # (B, M, F_agent)
    agent_positions: th.Tensor  # (B, M, 2)
    depot: th.Tensor | None  # (B, 2)
    step: th.Tensor | None  # (B, 1)


class DecoderLayer(nn.Module):
    """Pre-RMSNorm layer updating the agent tokens only: attention over [stops ; agents], then an MLP.

    :param d_model: token width
    :param n_heads: attention heads
    :param pair_features: width p of the per-(agent, stop) features ``forward_grouped`` may take (0: none). Each
        head adds ``w_h . x_mk`` to its attention logit of stop k and ``sum_k a_hmk x_mk W_h`` to its output, so
        state that changes every step reaches the agents without re-encoding the stops (``node_state="pairs"``)
    """

    def __init__(self, d_model: int, n_heads: int, pair_features: int = 0) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.pair_features = pair_features
        if pair_features > 0:
            self.pair_bias = nn.Linear(pair_features, n_heads, bias=False)
            self.pair_value = nn.Parameter(th.randn(n_heads, pair_features, d_model // n_heads) * pair_features**-0.5)
        self.query_norm = nn.RMSNorm(d_model, eps=RMS_EPS)
        self.context_norm = nn.RMSNorm(d_model, eps=RMS_EPS)
        self.query = nn.Linear(d_model, d_model, bias=False)
        self.key_value = nn.Linear(d_model, 2 * d_model, bias=False)
        self.out = nn.Linear(d_model, d_model, bias=False)
        self.mlp_norm = nn.RMSNorm(d_model, eps=RMS_EPS)
        self.mlp = MLP(d_model)

    def forward(self, agents: th.Tensor, stops: th.Tensor, stop_mask: th.Tensor) -> th.Tensor:
        batch, n_agents, d_model = agents.shape
        head_dim = d_model // self.n_heads
        context = self.context_norm(th.cat([stops, agents], dim=1))
        # The agents are always real keys, so no row is fully masked.
        key_mask = th.cat([stop_mask, th.ones_like(stop_mask[:, :n_agents])], dim=1)[:, None, None, :]
        q = self.query(self.query_norm(agents)).view(batch, n_agents, self.n_heads, head_dim).transpose(1, 2)
        k, v = self.key_value(context).view(batch, -1, 2, self.n_heads, head_dim).permute(2, 0, 3, 1, 4)
        z = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask)
        agents = agents + self.out(z.transpose(1, 2).reshape(batch, n_agents, d_model))
        return agents + self.mlp(self.mlp_norm(agents))

    def forward_grouped(
        self,
        agents: th.Tensor,
        stops: th.Tensor,
        groups: InstanceGroups,
        key_mask: th.Tensor | None,
        pairs: PairFeatures | None = None,
    ) -> th.Tensor:
        """The same layer with per-instance stop tokens: their keys and values are computed once per instance.

        :param agents: (B, M, d) agent tokens
        :param stops: (U, K, d) stop tokens of the distinct instances
        :param groups: the instance of each row
        :param key_mask: (B, M, K) bool, the stops each agent may attend to; None: every stop
        :param pairs: per-(agent, stop) features, for a layer built with ``pair_features = p``
        :return: (B, M, d) updated agent tokens
        """
        batch, n_agents, d_model = agents.shape
        n_heads, head_dim = self.n_heads, d_model // self.n_heads
        q = self.query(self.query_norm(agents)).view(batch, n_agents, n_heads, head_dim).transpose(1, 2)
        q = q * head_dim**-0.5  # the scaled dot product, applied to the (small) queries rather than the scores
        stop_kv = groups.derived(self, lambda tokens: self.key_value(self.context_norm(tokens)), stops)
        stop_k, stop_v = stop_kv.unflatten(-1, (2, n_heads, head_dim)).permute(2, 0, 3, 1, 4)  # (U, H, K, hd) each
        agent_k, agent_v = (
            self.key_value(self.context_norm(agents)).unflatten(-1, (2, n_heads, head_dim)).permute(2, 0, 3, 1, 4)
        )  # (B, H, M, hd) each
        stop_scores = groups.apply(
            lambda rows, keys: head_matmul(rows, keys.transpose(-1, -2)), q, stop_k, transposed_product
        )
        agent_scores = q @ agent_k.transpose(-1, -2)
        if pairs is not None:
            stop_scores, agent_bias = pairs.add_projection(stop_scores, self.pair_bias.weight)
            # -agent_bias is the same for every stop of a row: adding +agent_bias to the agent keys' scores instead
            # gives the same softmax and costs (B, H, M, M) rather than (B, H, M, K).
            agent_scores = agent_scores + agent_bias.unsqueeze(-1)
        if key_mask is not None:  # a full pass over the scores, only where a stop is hidden (padding, an action mask)
            stop_scores = stop_scores.masked_fill(~key_mask.unsqueeze(1), float("-inf"))
        weights = th.softmax(th.cat([stop_scores, agent_scores], dim=-1), dim=-1)
        # split, not two slices: a slice's backward fills a zero tensor of the whole width
        stop_weights, agent_weights = weights.split([stops.shape[1], n_agents], dim=-1)
        z = groups.apply(head_matmul, stop_weights, stop_v, th.matmul)
        z = z + agent_weights @ agent_v
        if pairs is not None:
            attended = pairs.attend(stop_weights, 1.0 - agent_weights.sum(dim=-1))
            z = z + th.einsum("bhmp,hpd->bhmd", attended, self.pair_value)
        agents = agents + self.out(z.transpose(1, 2).reshape(batch, n_agents, d_model))
        return agents + self.mlp(self.mlp_norm(agents))


class MaitExtractor(BaseFeaturesExtractor):
    """MAIT token extractor (paper Sec. III-B, Algorithm 2) for armait's Dict observations and token ``Box`` ones.

    :param observation_space: a ``Dict`` following docs/conventions.md, or a ``Box`` of shape (tokens, features)
    :param d_model: token width d
    :param n_heads: attention heads (encoder and decoder)
    :param n_layers: encoder layers
    :param attention_ratio: share of attention layers in the encoder (the rest are Mamba-2 layers)
    :param encoder: encoder name for :func:`armait_policies.encoders.build_encoder`
    :param order: scan order of the Mamba layers ("hilbert", "none", "random")
    :param bidirectional: scan forward and backward and sum
    :param encoding: "per_step", "uncached" or "cached" (see the module docstring)
    :param static_node_features: leading static node features; default: 2 (the position) for a Dict space, all
        features for a Box space. The envs expose theirs as ``N_STATIC_NODE_FEATURES``.
    :param n_decoder_layers: decoder layers over the agent tokens
    :param max_steps: rows of the temporal table; default: the ``step`` space's upper bound + 1 if finite, else 1024
    :param box_position_range: (low, high) range of the x and y columns of a ``Box`` observation, mapped to [0, 1]
        for the scan order (highway-env's normalised Kinematics features lie in [-1, 1])
    :param cache_size: instances kept by the ``cached`` mode's LRU cache
    :param locate_agents: add to each agent token the token of the stop it stands on (see the module docstring)
    :param agent_distances: return the agent-to-stop distances (``MaitTokens.distances``, for the pointer head's
        distance prior) even without ``locate_agents``, which computes them anyway; a ``Box`` observation has none
    :param node_state: ``"features"``: the dynamic node features are added to the encoded stop tokens; ``"mask"``
        (the Attention Model's decoder, ``cached`` encoding only): the stop tokens stay the instance's encodings,
        the node state reaches the decoder through the observation's ``action_mask`` (which stops each agent's
        attention and pointer may see), and their keys and values are computed once per distinct instance;
        ``"pairs"`` (``cached`` only): the stops' keys and values are computed once per instance too, and the
        dynamic node features x (with log max(x, 1e-3)) and each agent's offset and distance to each stop enter
        every decoder layer as per-(agent, stop) attention biases and value terms (:class:`DecoderLayer`): the
        step's state at O(M K) a row instead of re-projecting K stop tokens (the MEC env's per-slot tasks)
    :param encoder_kwargs: extra keyword arguments for ``build_encoder``
    :param features: what :meth:`forward` returns: ``"pooled"``, ``[mean of stops ; mean of agents]`` (2 d, a value
        head's input), or ``"agents"``, ``[mean of stops ; agent 1 ; ... ; agent M]`` ((1 + M) d), for an SB3 policy
        that maps features to the whole (M, k) action with an MLP (DDPG's and SAC's actors), which the agents' mean
        would leave unable to tell one agent's move from another's
    :param compile_decoder: run the per-instance decoder layers (``node_state="mask"`` or ``"pairs"``) through
        ``torch.compile`` in the passes that build a graph and hold equal instance blocks (T-GRPO with
        ``balanced_batches``), which fuses their elementwise work; everything else stays eager. The first such pass
        compiles (seconds, cached on disk by torch); where compiling fails (no C++ compiler, say) a warning says so
        and the decoder runs eagerly. The compiled layers compute the same function up to float rounding.
    """

    def __init__(
        self,
        observation_space: gym.Space,
        d_model: int = 128,
        n_heads: int = 8,
        n_layers: int = 6,
        attention_ratio: float = 0.5,
        encoder: str = "mait",
        order: str = "hilbert",
        bidirectional: bool = False,
        encoding: str = "cached",
        static_node_features: int | None = None,
        n_decoder_layers: int = 2,
        max_steps: int | None = None,
        box_position_range: tuple[float, float] = (-1.0, 1.0),
        cache_size: int = 256,
        locate_agents: bool = False,
        agent_distances: bool = False,
        node_state: str = "features",
        encoder_kwargs: dict[str, Any] | None = None,
        features: str = "pooled",
        compile_decoder: bool = False,
    ) -> None:
        super().__init__(observation_space, features_dim=2 * d_model)
        if features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {features!r}")
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
        if node_state not in NODE_STATES:
            raise ValueError(f"node_state must be one of {NODE_STATES}, got {node_state!r}")
        if node_state in PER_INSTANCE_NODE_STATES and encoding != "cached":
            raise ValueError(f"node_state={node_state!r} needs encoding='cached', got encoding={encoding!r}")
        if d_model % n_heads != 0:
            raise ValueError(f"d_model={d_model} must be divisible by n_heads={n_heads}")
        if n_decoder_layers < 0:
            raise ValueError(f"n_decoder_layers must be >= 0, got {n_decoder_layers}")
        if cache_size < 1:
            raise ValueError(f"cache_size must be >= 1, got {cache_size}")
        low, high = box_position_range
        if not high > low:
            raise ValueError(f"box_position_range must be (low, high) with high > low, got {box_position_range}")
        self.box_position_range = (float(low), float(high))
        self.d_model = d_model
        self.encoding = encoding
        self.cache_size = cache_size
        self.locate_agents = bool(locate_agents)
        self.agent_distances = bool(agent_distances)
        self.node_state = node_state
        self.is_box = isinstance(observation_space, spaces.Box)
        node_features, agent_features, n_agents, has_depot, step_space = self._check_space(observation_space)
        self.has_depot = has_depot
        self.n_agents = n_agents
        self.features = features
        self.compile_decoder = bool(compile_decoder)
        self._compiled_decoder: list[Any] | None = None
        if features == "agents":
            self._features_dim = (1 + n_agents) * d_model
        if static_node_features is None:
            static_node_features = node_features if self.is_box else min(2, node_features)
        if max_steps is None:
            max_steps = DEFAULT_MAX_STEPS
            if step_space is not None and np.isfinite(step_space.high).all():
                max_steps = int(step_space.high.max()) + 1
        self.embedding = MaitEmbedding(
            node_features=node_features,
            uav_features=agent_features,
            d_model=d_model,
            n_uavs=n_agents,
            static_node_features=static_node_features,
            max_steps=max_steps,
            depot_features=2 if has_depot else 0,
        )
        self.encoder = build_encoder(
            encoder,
            d_model=d_model,
            n_heads=n_heads,
            n_layers=n_layers,
            attention_ratio=attention_ratio,
            order=order,
            bidirectional=bidirectional,
            **(encoder_kwargs or {}),
        )
        self.n_pair_features = 0
        if node_state == "pairs":
            if self.is_box:
                raise ValueError("node_state='pairs' needs a Dict observation space, got a Box")
            # the dynamic node features and their logs, the agent-to-stop offset (2) and distance (1)
            self.n_pair_features = 2 * (node_features - static_node_features) + 3
        self.decoder = nn.ModuleList(
            DecoderLayer(d_model, n_heads, self.n_pair_features) for _ in range(n_decoder_layers)
        )
        self._cache: OrderedDict[bytes, th.Tensor] = OrderedDict()
        self._cache_fingerprint: tuple | None = None
        self._last_batch: tuple[list[bytes], tuple[th.Tensor, th.Tensor, list[bytes]]] | None = None
        self._memo = InstanceMemo(cache_size)
        # Walking the module tree costs about a millisecond per call, so the parameter list is kept and refreshed
        # whenever parameters may be replaced: _apply (to(), cuda(), half()) and load_state_dict(assign=True).
        self._watched_parameters = list(self.parameters())
        self.register_load_state_dict_post_hook(self._on_load_state_dict)

    @staticmethod
    def _check_space(space: gym.Space) -> tuple[int, int, int, bool, spaces.Box | None]:
        """Validate the observation space; return (F_node, F_agent, n_agents, has_depot, step space)."""
        if isinstance(space, spaces.Box):
            if len(space.shape) != 2 or space.shape[0] < 1 or space.shape[1] < 3:
                raise ValueError(
                    f"observation_space Box must have shape (tokens >= 1, features >= 3) (presence, x, y, ...), "
                    f"got {space.shape}"
                )
            return space.shape[1], space.shape[1], 1, False, None
        if not isinstance(space, spaces.Dict):
            raise ValueError(f"observation_space must be a Dict or a 2-D Box, got {type(space).__name__}")
        missing = [key for key in DICT_KEYS if key not in space.spaces]
        if missing:
            raise ValueError(f"observation_space is missing key(s) {missing} (see docs/conventions.md)")
        unknown = sorted(set(space.spaces) - set(DICT_KEYS) - set(OPTIONAL_KEYS))
        if unknown:
            raise ValueError(f"observation_space has unknown key(s) {unknown}")
        nodes, node_mask, uavs = (space[key].shape for key in DICT_KEYS)
        if len(nodes) != 2 or nodes[1] < 2:
            raise ValueError(f"observation_space['nodes'] must have shape (max_nodes, F_node >= 2), got {nodes}")
        if node_mask != nodes[:1]:
            raise ValueError(f"observation_space['node_mask'] must have shape {nodes[:1]}, got {node_mask}")
        if len(uavs) != 2 or uavs[1] < 2:
            raise ValueError(f"observation_space['uavs'] must have shape (n_uavs, F_uav >= 2), got {uavs}")
        has_depot = "depot" in space.spaces
        if has_depot and space["depot"].shape != (2,):
            raise ValueError(f"observation_space['depot'] must have shape (2,), got {space['depot'].shape}")
        step_space = space.spaces.get("step")
        if step_space is not None and step_space.shape != (1,):
            raise ValueError(f"observation_space['step'] must have shape (1,), got {step_space.shape}")
        if "action_mask" in space.spaces:
            expected = (uavs[0], nodes[0] + int(has_depot))
            if space["action_mask"].shape != expected:
                raise ValueError(
                    f"observation_space['action_mask'] must have shape {expected}, got {space['action_mask'].shape}"
                )
        return nodes[1], uavs[1], uavs[0], has_depot, step_space

    def parse(self, observations: th.Tensor | dict[str, th.Tensor]) -> ParsedObservation:
        """Split a (preprocessed) observation batch into node, agent, depot and step tensors.

        :param observations: a dict of tensors (Dict space) or a (B, tokens, features) tensor (Box space)
        :return: the parsed observation
        """
        if self.is_box:
            assert isinstance(observations, th.Tensor)
            low, high = self.box_position_range
            positions = ((observations[..., 1:3] - low) / (high - low)).clamp(0.0, 1.0)
            return ParsedObservation(
                nodes=observations[:, 1:],
                node_mask=observations[:, 1:, 0] > 0.5,
                node_positions=positions[:, 1:],
                agents=observations[:, :1],
                agent_positions=positions[:, :1],
                depot=None,
                step=None,
            )
        assert isinstance(observations, dict)
        nodes = observations["nodes"]
        return ParsedObservation(
            nodes=nodes,
            node_mask=observations["node_mask"] > 0.5,
            node_positions=nodes[..., 0:2],
            agents=observations["uavs"],
            agent_positions=observations["uavs"][..., 0:2],
            depot=observations.get("depot"),
            step=observations.get("step"),
        )

    def forward(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """
        :param observations: preprocessed observation batch
        :return: (B, 2 d) pooled features, or (B, (1 + M) d) with ``features="agents"``
        """
        tokens = self.encode(observations)
        if self.features == "agents":
            return th.cat([tokens.pooled[:, : self.d_model], tokens.agents.flatten(1)], dim=-1)
        return tokens.pooled

    def encode(self, observations: th.Tensor | dict[str, th.Tensor]) -> MaitTokens:
        """Embed (eq. 1), encode and decode an observation batch.

        :param observations: preprocessed observation batch
        :return: the token outputs
        """
        obs = self.parse(observations)
        batch = obs.nodes.shape[0]
        emb = self.embedding
        temporal = emb.temporal_encoding(obs.step, batch)
        dynamic = emb.dynamic_nodes(obs.nodes) if self.node_state == "features" else None
        stop_mask, stop_positions = obs.node_mask, obs.node_positions
        if obs.depot is not None:
            stop_mask = th.cat([th.ones_like(stop_mask[:, :1]), stop_mask], dim=1)
            stop_positions = th.cat([obs.depot.unsqueeze(1), stop_positions], dim=1)
        wanted = (self.locate_agents or self.agent_distances or self.node_state == "pairs") and not self.is_box
        distances = th.cdist(obs.agent_positions, stop_positions) if wanted else None
        stops = self._static_stop_tokens(obs) if self.encoding != "cached" else None
        agents = emb.uavs(obs.agents)
        if temporal is not None:
            agents = agents + temporal

        if self.encoding == "per_step":
            assert stops is not None
            if dynamic is not None:
                stops = stops + _pad_front(dynamic, stops.shape[1])
            if temporal is not None:
                stops = stops + temporal
            n_stops = stops.shape[1]
            encoded = self.encoder(
                th.cat([stops, agents], dim=1),
                th.cat([stop_mask, th.ones_like(agents[..., 0], dtype=th.bool)], dim=1),
                th.cat([stop_positions, obs.agent_positions], dim=1),
            )
            stops, agents = encoded[:, :n_stops], encoded[:, n_stops:]
        elif self.node_state in PER_INSTANCE_NODE_STATES:
            assert isinstance(observations, dict)
            return self._decode_per_instance(observations, obs, stop_mask, stop_positions, distances, agents)
        else:
            unique, index, _ = self._encode_instances(obs, stops, stop_mask, stop_positions)
            stops = unique[index]
            # The state that changes within an episode enters after the (cacheable) encoder.
            if dynamic is not None:
                stops = stops + _pad_front(dynamic, stops.shape[1])
            if temporal is not None:
                stops = stops + temporal

        if self.locate_agents:
            assert distances is not None
            agents = agents + _tokens_under_agents(stops, stop_mask, distances)
        for layer in self.decoder:
            agents = layer(agents, stops, stop_mask)
        pooled = th.cat([masked_mean(stops, stop_mask), agents.mean(dim=1)], dim=-1)
        return MaitTokens(stops=stops, stop_mask=stop_mask, agents=agents, pooled=pooled, distances=distances)

    def _decode_per_instance(
        self,
        observations: dict[str, th.Tensor],
        obs: ParsedObservation,
        stop_mask: th.Tensor,
        stop_positions: th.Tensor,
        distances: th.Tensor | None,
        agents: th.Tensor,
    ) -> MaitTokens:
        """``node_state="mask"`` or ``"pairs"``: decode the agents against the per-instance stop encodings."""
        unique, index, keys = self._encode_instances(obs, None, stop_mask, stop_positions)
        # At inference the stops' keys and values are kept per instance across the steps of a rollout.
        memo = self._memo if keys is not None and not th.is_grad_enabled() else None
        groups = InstanceGroups(index, unique.shape[0], keys=keys, memo=memo)
        unique_mask = th.zeros(unique.shape[:2], dtype=th.bool, device=unique.device)
        unique_mask[index] = stop_mask
        # None where every stop is visible to every agent; tested on the unexpanded masks, as the (B, M, K) pass
        # costs a few percent of a training step
        key_mask = None if stop_mask.all() else stop_mask.unsqueeze(1).expand(-1, agents.shape[1], -1)
        if "action_mask" in observations:
            allowed = observations["action_mask"] > 0.5
            if not allowed.all():
                allowed = allowed.reshape(*agents.shape[:2], -1)
                key_mask = allowed if key_mask is None else key_mask & allowed
        if self.locate_agents:
            assert distances is not None
            agents = agents + unique[index.unsqueeze(1), _nearest_stops(stop_mask, distances)]
        pairs = self._pair_features(obs, stop_positions, distances) if self.node_state == "pairs" else None
        for index in range(len(self.decoder)):
            agents = self._decoder_layer(index, groups)(agents, unique, groups, key_mask, pairs)
        pooled = th.cat([groups.per_row(masked_mean(unique, unique_mask)), agents.mean(dim=1)], dim=-1)
        return MaitTokens(
            stops=unique,
            stop_mask=unique_mask,
            agents=agents,
            pooled=pooled,
            groups=groups,
            distances=distances,
            pairs=pairs,
        )

    def _decoder_layer(self, index: int, groups: InstanceGroups) -> Any:
        """Decoder layer ``index``'s ``forward_grouped``, compiled where ``compile_decoder`` applies to the pass."""
        layer = self.decoder[index]
        if not (self.compile_decoder and groups.equal_blocks and th.is_grad_enabled()):
            return layer.forward_grouped
        if self._compiled_decoder is None:
            self._compiled_decoder = [th.compile(each.forward_grouped) for each in self.decoder]
        compiled = self._compiled_decoder[index]

        def forward(*args: Any) -> th.Tensor:
            try:
                return compiled(*args)
            except Exception as error:  # a missing compiler or an op inductor cannot lower: train on, eagerly
                warnings.warn(f"compile_decoder: torch.compile failed, the decoder runs eagerly: {error}", stacklevel=2)
                self.compile_decoder = False
                return layer.forward_grouped(*args)

        return forward

    def _pair_features(
        self, obs: ParsedObservation, stop_positions: th.Tensor, distances: th.Tensor | None
    ) -> PairFeatures:
        """Per-(agent, stop) features of ``node_state="pairs"``, zero dynamic part on the depot."""
        assert distances is not None
        dynamic = _pad_front(obs.nodes[..., self.embedding.static_node_features :], stop_positions.shape[1])
        stop = th.cat([dynamic, th.log(dynamic.clamp_min(PAIR_LOG_FLOOR)), stop_positions], dim=-1)
        return PairFeatures(stop.mT.contiguous(), obs.agent_positions, distances)

    def _static_stop_tokens(self, obs: ParsedObservation, rows: th.Tensor | None = None) -> th.Tensor:
        """Embedded static stop tokens (depot first, if any) of all rows or of ``rows``: (B or len(rows), K, d)."""
        nodes, depot = obs.nodes, obs.depot
        if rows is not None:
            nodes = nodes[rows]
            depot = None if depot is None else depot[rows]
        stops = self.embedding.static_nodes(nodes)
        if depot is not None:
            stops = th.cat([self.embedding.depot_token(depot), stops], dim=1)
        return stops

    def _encode_instances(
        self, obs: ParsedObservation, stops: th.Tensor | None, stop_mask: th.Tensor, stop_positions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, list[bytes] | None]:
        """Encoder outputs of the static stop tokens, in ``cached`` mode once per distinct instance (then only
        those rows are embedded, and ``stops`` may be None).

        :return: the encodings (U, K, d), the instance of each row (B,) and the instances' keys (``uncached``:
            U = B, one per row, and no keys)
        """
        if self.encoding == "uncached":
            assert stops is not None
            arange = th.arange(stops.shape[0], device=stops.device)
            return self.encoder(stops, stop_mask, stop_positions), arange, None
        keys = self._instance_keys(obs)
        first_row: dict[bytes, int] = {}
        for row, key in enumerate(keys):
            first_row.setdefault(key, row)
        use_cache = not th.is_grad_enabled()
        if use_cache:
            fingerprint = self._parameter_fingerprint()
            if fingerprint != self._cache_fingerprint:
                self._cache.clear()
                self._memo.clear()  # what the memo holds was derived from the dropped encodings
                self._last_batch = None
                self._cache_fingerprint = fingerprint
            # Every step of a batched rollout holds the same instances in the same rows: reuse the last stack.
            if self._last_batch is not None and self._last_batch[0] == keys:
                return self._last_batch[1]
        encoded: dict[bytes, th.Tensor] = {}
        if use_cache:
            for key in first_row:
                if key in self._cache:
                    self._cache.move_to_end(key)
                    encoded[key] = self._cache[key]
        todo = [key for key in first_row if key not in encoded]
        if todo:
            rows = th.tensor([first_row[key] for key in todo], device=stop_mask.device)
            fresh = self.encoder(self._static_stop_tokens(obs, rows), stop_mask[rows], stop_positions[rows])
            for key, tokens in zip(todo, fresh, strict=True):
                encoded[key] = tokens
                if use_cache:
                    self._cache[key] = tokens
                    if len(self._cache) > self.cache_size:
                        self._cache.popitem(last=False)
        slot = {key: position for position, key in enumerate(first_row)}
        index = th.tensor([slot[key] for key in keys], dtype=th.long, device=stop_mask.device)
        result = th.stack([encoded[key] for key in first_row]), index, list(first_row)
        if use_cache:
            self._last_batch = (keys, result)
        return result

    def _instance_keys(self, obs: ParsedObservation) -> list[bytes]:
        """One byte string per batch row identifying its instance: static node features, node mask, depot."""
        parts = [obs.nodes[..., : self.embedding.static_node_features].flatten(1), obs.node_mask.flatten(1)]
        if obs.depot is not None:
            parts.append(obs.depot)
        flat = th.cat([part.to(th.float32) for part in parts], dim=1).detach().cpu().numpy()
        return [row.tobytes() for row in flat]

    def _parameter_fingerprint(self) -> tuple:
        """Storage and in-place version of every parameter: an optimizer step, a weight load or a move changes it."""
        return tuple((p.data_ptr(), p._version) for p in self._watched_parameters)

    def clear_cache(self) -> None:
        """Drop the ``cached`` mode's stored encodings and re-read the parameter list.

        Call it after assigning a new ``nn.Parameter`` object to a submodule by hand; optimizer steps, ``to()`` and
        ``load_state_dict`` are detected on their own.
        """
        self._cache.clear()
        self._memo.clear()
        self._last_batch = None
        self._cache_fingerprint = None
        self._watched_parameters = list(self.parameters())

    def _on_load_state_dict(self, module: nn.Module, incompatible_keys: Any) -> None:
        self.clear_cache()

    def _apply(self, fn: Any, recurse: bool = True) -> MaitExtractor:
        result = super()._apply(fn, recurse)
        self.clear_cache()
        return result


def _nearest_stops(stop_mask: th.Tensor, distances: th.Tensor) -> th.Tensor:
    """Index of the real stop nearest to each agent: (B, M) from the mask (B, K) and distances (B, M, K)."""
    return distances.masked_fill(~stop_mask.unsqueeze(1), float("inf")).argmin(dim=-1)


def _tokens_under_agents(stops: th.Tensor, stop_mask: th.Tensor, distances: th.Tensor) -> th.Tensor:
    """The token of the real stop nearest to each agent: (B, M, d) from stops (B, K, d)."""
    nearest = _nearest_stops(stop_mask, distances)
    return stops.gather(1, nearest.unsqueeze(-1).expand(-1, -1, stops.shape[-1]))


def _pad_front(dynamic: th.Tensor, n_stops: int) -> th.Tensor:
    """Zero-pad node-aligned features (B, N, d) in front so they line up with the stops (depot first)."""
    return F.pad(dynamic, (0, 0, n_stops - dynamic.shape[1], 0))
