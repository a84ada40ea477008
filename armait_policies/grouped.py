"""Rows of a batch that share an instance, for decoders whose keys depend on the instance only.

In a T-GRPO round the G members of a group, and every step of their episodes, share one instance: an Attention-Model
decoder computes the keys and values of the instance's stop tokens once and lets every row attend to them.
:class:`InstanceGroups` sorts the rows by instance, runs one batched product per instance, and puts the rows back.
"""

from __future__ import annotations

from collections.abc import Callable

import torch as th


def head_matmul(rows: th.Tensor, per_instance: th.Tensor) -> th.Tensor:
    """``rows @ per_instance`` for rows (R, H, M, a) and one instance's (H, a, b): (R, H, M, b), as one GEMM per head
    (broadcasting the instance over the rows would run R small products)."""
    n_rows, n_heads, n_agents, width = rows.shape
    flat = rows.permute(1, 0, 2, 3).reshape(n_heads, n_rows * n_agents, width)
    return (flat @ per_instance).reshape(n_heads, n_rows, n_agents, -1).permute(1, 0, 2, 3)


class InstanceGroups:
    """The map from batch rows to distinct instances.

    :param index: (B,) int64, the instance of each row, in ``[0, n_instances)``; every instance has a row
    :param n_instances: U, the number of distinct instances
    """

    def __init__(self, index: th.Tensor, n_instances: int) -> None:
        self.index = index
        self.n_instances = n_instances
        self.order = th.argsort(index, stable=True)
        self.inverse = th.argsort(self.order)
        self.counts = th.bincount(index, minlength=n_instances).tolist()

    def per_row(self, per_instance: th.Tensor) -> th.Tensor:
        """Broadcast a per-instance tensor (U, ...) to the rows (B, ...); for small tensors only."""
        return per_instance[self.index]

    def apply(
        self, fn: Callable[[th.Tensor, th.Tensor], th.Tensor], rows: th.Tensor, per_instance: th.Tensor
    ) -> th.Tensor:
        """``fn(rows of instance u, per_instance[u])`` for every instance, reassembled in row order.

        :param fn: maps (R_u, ...) rows and one instance's (...) tensor to (R_u, ...) outputs
        :param rows: (B, ...) row tensor
        :param per_instance: (U, ...) instance tensor
        :return: (B, ...) outputs
        """
        chunks = rows[self.order].split(self.counts)
        outputs = [fn(chunk, per_instance[u]) for u, chunk in enumerate(chunks)]
        return th.cat(outputs)[self.inverse]
