"""Graph and recurrent baselines of the paper's Table V: a k-nearest-neighbour GNN and an LSTM pointer-network
encoder. Both run on the tokens in scan order (``TokenEncoder`` sorts them), with padding last.

- ``"gnn"``: each layer is ``ResidualBlock(GraphMixer)``; the mixer is an edge-conditioned message passing step
  on the k-nearest-neighbour graph of the token positions (among real tokens, self excluded):
  ``m_i = mean_{j in N(i)} W_m SiLU(W_a x_i + W_b x_j + W_p (p_j - p_i))``.
- ``"pointer"``: the encoder of a pointer network (Vinyals et al. 2015), a stacked LSTM reading the tokens in scan
  order (optionally bidirectional); padding is excluded by packing the sequences.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from armait_policies.attention import ResidualBlock, TokenContext

KNN_QUERY_BLOCK = 1024  # queries per distance block: bounds the (B, block, L) distance matrix


@torch.no_grad()
def knn_graph(positions: Tensor, mask: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """k nearest real neighbours of every token (self excluded), ties broken by the lower sequence index.

    :param positions: (B, L, 2)
    :param mask: (B, L) bool, True for a real token
    :param k: neighbours per token; fewer exist when a set has at most k real tokens
    :return: neighbour indices (B, L, min(k, L - 1)) and their validity mask, same shape
    """
    batch, length = mask.shape
    k = min(k, length - 1)
    if k <= 0:
        empty = torch.zeros(batch, length, 0, dtype=torch.long, device=mask.device)
        return empty, empty.bool()
    indices, valid = [], []
    for start in range(0, length, KNN_QUERY_BLOCK):
        stop = min(start + KNN_QUERY_BLOCK, length)
        dist = torch.cdist(positions[:, start:stop], positions)  # (B, q, L)
        is_self = torch.arange(start, stop, device=mask.device)[:, None] == torch.arange(length, device=mask.device)
        dist = dist.masked_fill(is_self | ~mask[:, None, :], float("inf"))
        # A stable sort (not topk) so equal distances always resolve the same way, whatever the padded length.
        dist, idx = torch.sort(dist, dim=-1, stable=True)
        indices.append(idx[..., :k])
        valid.append(torch.isfinite(dist[..., :k]))
    return torch.cat(indices, dim=1), torch.cat(valid, dim=1) & mask[..., None]


class GraphMixer(nn.Module):
    """Edge-conditioned mean-aggregation message passing over ``ctx.neighbours``.

    :param d_model: token width
    """

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.self_proj = nn.Linear(d_model, d_model)
        self.neighbour_proj = nn.Linear(d_model, d_model, bias=False)
        self.offset_proj = nn.Linear(2, d_model, bias=False)
        self.message = nn.Linear(d_model, d_model)

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        if ctx.neighbours is None or ctx.neighbour_mask is None:
            raise ValueError("GraphMixer needs ctx.neighbours; build the encoder with knn set")
        batch_index = torch.arange(x.shape[0], device=x.device)[:, None, None]
        neighbours = self.neighbour_proj(x)[batch_index, ctx.neighbours]  # (B, L, k, d)
        offsets = ctx.positions[batch_index, ctx.neighbours] - ctx.positions.unsqueeze(2)  # p_j - p_i
        pre = self.self_proj(x).unsqueeze(2) + neighbours + self.offset_proj(offsets)
        weight = ctx.neighbour_mask.unsqueeze(-1).to(x.dtype)
        messages = self.message(F.silu(pre)) * weight
        return messages.sum(dim=2) / weight.sum(dim=2).clamp(min=1.0)


def gnn_layer(d_model: int, mlp_ratio: int = 4) -> ResidualBlock:
    """One GNN layer: pre-RMSNorm message passing + residual, RMSNorm + MLP + residual."""
    return ResidualBlock(GraphMixer(d_model), d_model, mlp_ratio)


class PointerLSTMEncoder(nn.Module):
    """Pointer-network encoder: a stacked LSTM over the real tokens in scan order.

    :param d_model: token width (input and output)
    :param n_layers: stacked LSTM layers
    :param bidirectional: run a second LSTM over the reversed sequence (each direction has ``d_model / 2`` units)
    """

    def __init__(self, d_model: int, n_layers: int, bidirectional: bool = False) -> None:
        super().__init__()
        hidden = d_model // 2 if bidirectional else d_model
        self.lstm = nn.LSTM(d_model, hidden, num_layers=n_layers, batch_first=True, bidirectional=bidirectional)

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        # Real tokens come first in scan order, so the sequence lengths are the real-token counts.
        lengths = ctx.mask.sum(dim=1).clamp(min=1).cpu()
        packed = pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
        out, _ = self.lstm(packed)
        out, _ = pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
        return out
