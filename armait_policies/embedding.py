"""MAIT embedding layer (paper Sec. III-B, eq. 1): ``h_i = x_{i,t} W_s + p_t + b_i``.

- ``x_{i,t} W_s``: a linear projection of each token's raw features, one projection per token type (node, UAV,
  depot). The node projection is split into a static part (the leading ``static_node_features`` columns, with the
  bias) and a dynamic part (the rest, no bias): ``x W = x_static W_static + x_dynamic W_dynamic`` exactly, which lets
  the ``cached`` encoding put the static part before the encoder and the dynamic part after it.
- ``p_t``: a learnable temporal encoding, one row of an embedding table per decision step; steps past the table's
  end share its last row (clamped), so an episode longer than ``max_steps`` still runs.
- ``b_i``: an identity embedding, the sum of an entity-type row (node, UAV, depot) and, for UAV tokens, a row per
  UAV index.
"""

from __future__ import annotations

import torch as th
from torch import nn

#: Entity types of the identity embedding ``b_i``.
NODE, UAV, DEPOT = 0, 1, 2


class MaitEmbedding(nn.Module):
    """Token embedding of eq. 1 for node, UAV and depot tokens.

    :param node_features: raw features per node token (``F_node``)
    :param uav_features: raw features per UAV token (``F_uav``)
    :param d_model: width ``d`` of the token representations
    :param n_uavs: number of UAV tokens (rows of the UAV-index table)
    :param static_node_features: leading node features that never change within an episode
    :param max_steps: rows of the temporal table; step indices are clamped to ``[0, max_steps - 1]``
    :param depot_features: raw features of the depot token (0: no depot token)
    """

    def __init__(
        self,
        node_features: int,
        uav_features: int,
        d_model: int,
        n_uavs: int,
        static_node_features: int,
        max_steps: int,
        depot_features: int = 0,
    ) -> None:
        super().__init__()
        for name, value, low in (
            ("node_features", node_features, 1),
            ("uav_features", uav_features, 1),
            ("d_model", d_model, 1),
            ("n_uavs", n_uavs, 1),
            ("max_steps", max_steps, 1),
            ("depot_features", depot_features, 0),
        ):
            if value < low:
                raise ValueError(f"{name} must be >= {low}, got {value}")
        if not 1 <= static_node_features <= node_features:
            raise ValueError(
                f"static_node_features must be in [1, node_features={node_features}], got {static_node_features}"
            )
        self.static_node_features = static_node_features
        self.max_steps = max_steps
        self.node_static = nn.Linear(static_node_features, d_model)
        dynamic = node_features - static_node_features
        self.node_dynamic = nn.Linear(dynamic, d_model, bias=False) if dynamic > 0 else None
        self.uav = nn.Linear(uav_features, d_model)
        self.depot = nn.Linear(depot_features, d_model) if depot_features > 0 else None
        self.temporal = nn.Embedding(max_steps, d_model)
        self.entity_type = nn.Embedding(3, d_model)
        self.uav_index = nn.Embedding(n_uavs, d_model)

    def static_nodes(self, nodes: th.Tensor) -> th.Tensor:
        """``x_static W_static + b_node`` for node tokens.

        :param nodes: raw node features (B, N, F_node); only the leading static columns are read
        :return: (B, N, d)
        """
        return self.node_static(nodes[..., : self.static_node_features]) + self.entity_type.weight[NODE]

    def dynamic_nodes(self, nodes: th.Tensor) -> th.Tensor | None:
        """``x_dynamic W_dynamic`` for node tokens, or None when every node feature is static.

        :param nodes: raw node features (B, N, F_node)
        :return: (B, N, d) or None
        """
        if self.node_dynamic is None:
            return None
        return self.node_dynamic(nodes[..., self.static_node_features :])

    def depot_token(self, depot: th.Tensor) -> th.Tensor:
        """``x W_depot + b_depot`` for the depot token.

        :param depot: raw depot features (B, F_depot)
        :return: (B, 1, d)
        """
        if self.depot is None:
            raise ValueError("depot_token needs depot_features > 0, got depot_features=0")
        return (self.depot(depot) + self.entity_type.weight[DEPOT]).unsqueeze(1)

    def uavs(self, uavs: th.Tensor) -> th.Tensor:
        """``x W_uav + b_uav + b_index`` for UAV tokens (without ``p_t``).

        :param uavs: raw UAV features (B, M, F_uav)
        :return: (B, M, d)
        """
        n_uavs = uavs.shape[1]
        if n_uavs > self.uav_index.num_embeddings:
            raise ValueError(f"uavs has {n_uavs} rows, more than n_uavs={self.uav_index.num_embeddings}")
        return self.uav(uavs) + self.entity_type.weight[UAV] + self.uav_index.weight[:n_uavs]

    def temporal_encoding(self, step: th.Tensor | None, batch_size: int) -> th.Tensor | None:
        """Learnable ``p_t`` for each batch row, or None when the observation has no step index.

        :param step: decision-step index t per row (B,) or (B, 1), floats holding integers
        :param batch_size: B, to check the shape
        :return: (B, 1, d) or None
        """
        if step is None:
            return None
        index = step.reshape(-1).round().long().clamp(0, self.max_steps - 1)
        if index.shape[0] != batch_size:
            raise ValueError(f"step must have one entry per batch row ({batch_size}), got shape {tuple(step.shape)}")
        return self.temporal(index).unsqueeze(1)
