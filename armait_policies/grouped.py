"""Rows of a batch that share an instance, for decoders whose keys depend on the instance only.

In a T-GRPO round the G members of a group, and every step of their episodes, share one instance: an Attention-Model
decoder computes the keys and values of the instance's stop tokens once and lets every row attend to them.
:class:`InstanceGroups` sorts the rows by instance, runs one batched product per instance, and puts the rows back.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import torch as th
from torch import nn


def head_matmul(rows: th.Tensor, per_instance: th.Tensor) -> th.Tensor:
    """``rows @ per_instance`` for rows (R, H, M, a) and one instance's (H, a, b): (R, H, M, b), as one GEMM per head
    (broadcasting the instance over the rows would run R small products). With a leading instance dimension, rows
    (U, R, H, M, a) and (U, H, a, b), one batched GEMM serves every instance.
    """
    *instances, n_rows, n_heads, n_agents, width = rows.shape
    flat = rows.transpose(-4, -3).reshape(*instances, n_heads, n_rows * n_agents, width)
    return (flat @ per_instance).unflatten(-2, (n_rows, n_agents)).transpose(-4, -3)


def keys_product(rows: th.Tensor, keys: th.Tensor) -> th.Tensor:
    """``rows @ keys^T`` for rows (R, M, d) and one instance's keys (K, d): (R, M, K); with a leading instance
    dimension, rows (U, R, M, d) and keys (U, K, d)."""
    return (rows.flatten(-3, -2) @ keys.mT).unflatten(-2, rows.shape[-3:-1])


def transposed_product(rows: th.Tensor, keys: th.Tensor) -> th.Tensor:
    """``rows @ keys^T`` per batch entry, for rows (B, ..., M, a) and keys (B, ..., K, a): (B, ..., M, K), computed as
    ``(keys @ rows^T)^T`` so that the large keys are read as stored rather than copied into a transposed layout."""
    return (keys @ rows.mT).mT


class InstanceMemo:
    """Tensors derived from an instance's encoding (a decoder layer's stop keys and values, the pointer keys), kept
    across calls at inference: a rollout asks for the same ones at every step of its episode.

    Entries are stored per module and instance key, and a module's entries are dropped as soon as its parameters
    change (storage or in-place version: an optimizer step, a weight load, a move), so a stale tensor is never served.

    :param capacity: instances kept per module (least recently used dropped first)
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._entries: dict[int, tuple[tuple, OrderedDict[bytes, th.Tensor]]] = {}
        # Per module, the last batch's keys and its stacked result: every step of a batched rollout asks for the same
        # instances in the same order, and stacking hundreds of them at every step would cost more than the step.
        self._last: dict[int, tuple[list[bytes], th.Tensor]] = {}

    def clear(self) -> None:
        self._entries.clear()
        self._last.clear()

    def get(
        self, module: nn.Module, keys: list[bytes], compute: Callable[[th.Tensor], th.Tensor], per_instance: th.Tensor
    ) -> th.Tensor:
        """``compute(per_instance)`` (U, ...), computed only for the instances whose result is not stored."""
        fingerprint = tuple((p.data_ptr(), p._version) for p in module.parameters())
        stored = self._entries.get(id(module))
        if stored is None or stored[0] != fingerprint:
            stored = (fingerprint, OrderedDict())
            self._entries[id(module)] = stored
            self._last.pop(id(module), None)
        last = self._last.get(id(module))
        if last is not None and last[0] == keys:
            return last[1]
        table = stored[1]
        missing = [u for u, key in enumerate(keys) if key not in table]
        if missing:
            fresh = compute(per_instance[missing])
            for u, tensor in zip(missing, fresh, strict=True):
                table[keys[u]] = tensor
        for key in keys:
            table.move_to_end(key)
        while len(table) > max(self.capacity, len(keys)):
            table.popitem(last=False)
        # a single rollout's instance: a view, no copy (callers never write to it)
        result = table[keys[0]].unsqueeze(0) if len(keys) == 1 else th.stack([table[key] for key in keys])
        self._last[id(module)] = (list(keys), result)
        return result


class InstanceGroups:
    """The map from batch rows to distinct instances.

    :param index: (B,) int64, the instance of each row, in ``[0, n_instances)``; every instance has a row
    :param n_instances: U, the number of distinct instances
    :param keys: one byte string per instance identifying it (with ``memo``)
    :param memo: where per-instance derived tensors are kept across calls (inference only); ``None`` computes them
    """

    def __init__(
        self, index: th.Tensor, n_instances: int, keys: list[bytes] | None = None, memo: InstanceMemo | None = None
    ) -> None:
        if memo is not None and (keys is None or len(keys) != n_instances):
            raise ValueError(f"a memo needs one key per instance ({n_instances})")
        self.index = index
        self.n_instances = n_instances
        # Rows already in instance order (a batched rollout's groups, a T-GRPO minibatch) need no gather to undo.
        in_order = bool((index[1:] >= index[:-1]).all())
        self.order = None if in_order else th.argsort(index, stable=True)
        self.inverse = None if self.order is None else th.argsort(self.order)
        self.counts = th.bincount(index, minlength=n_instances).tolist()
        #: rows in instance order, the same number per instance (a batched rollout's groups): one batched product
        self.equal_blocks = in_order and n_instances > 0 and len(set(self.counts)) == 1
        self.keys = keys
        self.memo = memo
        #: every row its own instance, in row order (a decomposed instance's sectors): no grouping to do
        self.one_per_row = n_instances == len(index) and bool(
            th.equal(index, th.arange(n_instances, device=index.device))
        )

    def derived(self, module: nn.Module, compute: Callable[[th.Tensor], th.Tensor], per_instance: th.Tensor):
        """``compute(per_instance)`` for the (U, ...) instance tensor, served from the memo where one is set.

        :param module: the module whose parameters ``compute`` uses (its changes invalidate the memo's entries)
        """
        if self.memo is None:
            return compute(per_instance)
        assert self.keys is not None
        return self.memo.get(module, self.keys, compute, per_instance)

    def per_row(self, per_instance: th.Tensor) -> th.Tensor:
        """Broadcast a per-instance tensor (U, ...) to the rows (B, ...); for small tensors only."""
        return per_instance[self.index]

    def apply(
        self,
        fn: Callable[[th.Tensor, th.Tensor], th.Tensor],
        rows: th.Tensor,
        per_instance: th.Tensor,
        batched: Callable[[th.Tensor, th.Tensor], th.Tensor] | None = None,
    ) -> th.Tensor:
        """``fn(rows of instance u, per_instance[u])`` for every instance, reassembled in row order.

        :param fn: maps (R_u, ...) rows and one instance's (...) tensor to (R_u, ...) outputs, and (U, R, ...) rows
            with the (U, ...) instance tensor to (U, R, ...) outputs
        :param rows: (B, ...) row tensor
        :param per_instance: (U, ...) instance tensor
        :param batched: the same map over a leading batch dimension, (B, ...) rows and (B, ...) instance tensors:
            used in one call when every row is its own instance (a Python loop over hundreds of one-row instances
            would cost more than the products)
        :return: (B, ...) outputs
        """
        if batched is not None and self.one_per_row:
            return batched(rows, per_instance)
        if self.equal_blocks:
            return fn(rows.unflatten(0, (self.n_instances, -1)), per_instance).flatten(0, 1)
        chunks = (rows if self.order is None else rows[self.order]).split(self.counts)
        outputs = th.cat([fn(chunk, per_instance[u]) for u, chunk in enumerate(chunks)])
        return outputs if self.inverse is None else outputs[self.inverse]
