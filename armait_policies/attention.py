"""MAIT attention layer (paper Section III-B, eqs. 2-5) and the pre-norm residual block shared by all layers.

Every encoder layer is ``ResidualBlock(mixer)``: ``h = h + mixer(RMSNorm(h)); h = h + MLP(RMSNorm(h))``. The paper
puts an RMSNorm and an MLP sublayer inside both the attention and the Mamba layers; only the token mixer differs
(softmax attention here, Mamba-2 in ``mamba2``, the baselines in ``efficient_attention`` and ``graph_encoders``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

RMS_EPS = 1e-6


@dataclass
class TokenContext:
    """What a token mixer may need besides the hidden states, all in scan order.

    :param mask: (B, L) bool, True for a real token
    :param positions: (B, L, 2) token positions in [0, 1]
    :param neighbours: (B, L, k) int64 indices of each token's graph neighbours (``"gnn"`` only)
    :param neighbour_mask: (B, L, k) bool, True where the neighbour exists (``"gnn"`` only)
    """

    mask: Tensor
    positions: Tensor
    neighbours: Tensor | None = None
    neighbour_mask: Tensor | None = None


class MLP(nn.Module):
    """Position-wise feed-forward sublayer: Linear -> GELU -> Linear.

    :param d_model: token width
    :param mlp_ratio: hidden width as a multiple of ``d_model``
    """

    def __init__(self, d_model: int, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(d_model, mlp_ratio * d_model), nn.GELU(), nn.Linear(mlp_ratio * d_model, d_model)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class ResidualBlock(nn.Module):
    """Pre-RMSNorm residual layer: a token mixer followed by an MLP sublayer.

    :param mixer: module called as ``mixer(x, ctx)`` returning a tensor shaped like ``x``
    :param d_model: token width
    :param mlp_ratio: MLP hidden width as a multiple of ``d_model``
    """

    def __init__(self, mixer: nn.Module, d_model: int, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.mixer_norm = nn.RMSNorm(d_model, eps=RMS_EPS)
        self.mixer = mixer
        self.mlp_norm = nn.RMSNorm(d_model, eps=RMS_EPS)
        self.mlp = MLP(d_model, mlp_ratio)

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        x = x + self.mixer(self.mixer_norm(x), ctx)
        return x + self.mlp(self.mlp_norm(x))

    def start_as_identity(self) -> None:
        """Zero the last projection of both residual branches, so the block passes its input through unchanged.

        A model grown deeper with such blocks computes what the shallower one did (Net2Net's function-preserving
        deepening, Chen et al. 2016); the zeroed projections still get gradients, since their inputs are not zero.

        :raises ValueError: for a mixer without an ``out`` projection (a Mamba layer)
        """
        if not isinstance(getattr(self.mixer, "out", None), nn.Linear):
            raise ValueError(f"only attention blocks can start as identity, got a {type(self.mixer).__name__} mixer")
        with torch.no_grad():
            for projection in (self.mixer.out, self.mlp.net[-1]):
                projection.weight.zero_()
                if projection.bias is not None:
                    projection.bias.zero_()


def key_padding_mask(mask: Tensor) -> Tensor:
    """Boolean SDPA mask (B, 1, 1, L), True where a key may be attended.

    A batch element with no real token would give a row of ``-inf`` scores (NaN after softmax); it attends to all
    its (padded) keys instead, which only affects outputs on padding.
    """
    mask = mask | ~mask.any(dim=-1, keepdim=True)
    return mask[:, None, None, :]


class SelfAttention(nn.Module):
    """Multi-head softmax self-attention over the real tokens (eqs. 2-5).

    Uses ``torch.nn.functional.scaled_dot_product_attention`` without dropout, so PyTorch picks its fused flash
    kernel on CPU as well; padded keys are masked out.

    :param d_model: token width
    :param n_heads: number of heads H; ``d_model`` must be divisible by it
    """

    def __init__(self, d_model: int, n_heads: int) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.qkv = nn.Linear(d_model, 3 * d_model, bias=False)  # W^q, W^k, W^v of eq. (2), all heads at once
        self.out = nn.Linear(d_model, d_model, bias=False)  # W^z of eq. (5)

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        batch, length, d_model = x.shape
        q, k, v = self.qkv(x).view(batch, length, 3, self.n_heads, d_model // self.n_heads).permute(2, 0, 3, 1, 4)
        # eqs. (3)-(4): softmax(Q K^T / sqrt(d_k)) V per head.
        z = F.scaled_dot_product_attention(q, k, v, attn_mask=key_padding_mask(ctx.mask))
        return self.out(z.transpose(1, 2).reshape(batch, length, d_model))  # eq. (5): concat heads, W^z


def attention_layer(d_model: int, n_heads: int, mlp_ratio: int = 4) -> ResidualBlock:
    """One MAIT attention layer: pre-RMSNorm MHSA + residual, RMSNorm + MLP + residual."""
    return ResidualBlock(SelfAttention(d_model, n_heads), d_model, mlp_ratio)


def masked_fill_padding(x: Tensor, mask: Tensor) -> Tensor:
    """Zero the rows of ``x`` (B, L, ...) at padded tokens."""
    return x.masked_fill(~mask.view(*mask.shape, *([1] * (x.dim() - 2))), 0.0)


def masked_mean(tokens: Tensor, mask: Tensor) -> Tensor:
    """Mean over the real tokens of each row.

    :param tokens: (B, L, d)
    :param mask: (B, L) bool, True for real tokens
    :return: (B, d); zeros for a row without real tokens
    """
    weights = mask.to(tokens.dtype).unsqueeze(-1)
    return (tokens * weights).sum(1) / weights.sum(1).clamp_min(1.0)
