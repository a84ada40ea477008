"""Efficient-attention baselines of the paper's Table II: Linformer and Performer (FAVOR+).

Both replace the softmax mixer of the attention layer and keep the rest of the layer (pre-RMSNorm, residual,
RMSNorm + MLP), so the comparison isolates the token mixer.

Linformer (Wang et al. 2020): ``softmax(Q (E K)^T / sqrt(d_k)) (E V)`` with a learned projection ``E`` (k x n)
along the sequence axis, shared by keys and values and by the heads of a layer (Linformer's "key-value sharing").
Variable N: ``E`` has ``max_tokens`` columns and a sequence of length L uses the first L of them (as fairseq does);
the encoder feeds the tokens in scan order with padding last, and padded keys/values are zeroed, so a set of n real
tokens always meets the same columns 0..n-1 whatever the padded length. Sequences longer than ``max_tokens`` raise
ValueError.

Performer (Choromanski et al. 2021): softmax attention approximated with positive orthogonal random features
``phi(x) = exp(w^T x - |x|^2 / 2) / sqrt(m)`` (on ``x / d_k**(1/4)``), so ``softmax(QK^T) V ~ phi(Q) (phi(K)^T V)``
normalised by ``phi(Q) phi(K)^T 1``: linear in N. The features are drawn once, from a seeded generator, and kept
as a buffer (saved with the weights).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from armait_policies.attention import ResidualBlock, TokenContext, key_padding_mask, masked_fill_padding

FAVOR_EPS = 1e-4  # keeps every random feature strictly positive, as in the reference FAVOR+ implementation


def _split_heads(t: Tensor, n_heads: int) -> Tensor:
    batch, length, d_model = t.shape
    return t.view(batch, length, n_heads, d_model // n_heads).transpose(1, 2)  # (B, H, L, d_head)


def _merge_heads(t: Tensor) -> Tensor:
    batch, n_heads, length, d_head = t.shape
    return t.transpose(1, 2).reshape(batch, length, n_heads * d_head)


class LinformerSelfAttention(nn.Module):
    """Linformer self-attention with a sequence projection shared by keys and values.

    :param d_model: token width
    :param n_heads: heads; ``d_model`` must be divisible by it
    :param k: projected sequence length
    :param max_tokens: longest supported sequence (columns of the projection)
    """

    def __init__(self, d_model: int, n_heads: int, k: int = 64, max_tokens: int = 2048) -> None:
        super().__init__()
        self.n_heads, self.max_tokens = n_heads, max_tokens
        self.qkv = nn.Linear(d_model, 3 * d_model, bias=False)
        self.out = nn.Linear(d_model, d_model, bias=False)
        self.projection = nn.Parameter(nn.init.xavier_uniform_(torch.empty(k, max_tokens)))

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        length = x.shape[1]
        if length > self.max_tokens:
            raise ValueError(f"sequence length {length} exceeds the Linformer's max_tokens={self.max_tokens}")
        q, k, v = self.qkv(x).chunk(3, dim=-1)
        k, v = masked_fill_padding(k, ctx.mask), masked_fill_padding(v, ctx.mask)  # padding adds nothing to E K
        projection = self.projection[:, :length]
        k_proj = _split_heads(projection @ k, self.n_heads)  # (B, H, k, d_head)
        v_proj = _split_heads(projection @ v, self.n_heads)
        z = F.scaled_dot_product_attention(_split_heads(q, self.n_heads), k_proj, v_proj)
        return self.out(_merge_heads(z))


def orthogonal_gaussian_features(n_features: int, dim: int, generator: torch.Generator) -> Tensor:
    """Rows of stacked random orthogonal blocks, each row rescaled to the norm of a Gaussian vector (FAVOR+).

    :param n_features: number of rows m
    :param dim: row length d
    :param generator: CPU generator for the draw
    :return: (m, dim) float32
    """
    blocks = []
    for _ in range(math.ceil(n_features / dim)):
        q, r = torch.linalg.qr(torch.randn(dim, dim, generator=generator, dtype=torch.float64))
        blocks.append((q * torch.sign(torch.diagonal(r))).T)  # sign fix: Haar-distributed (isotropic) rows
    directions = torch.cat(blocks)[:n_features]
    norms = torch.randn(n_features, dim, generator=generator, dtype=torch.float64).norm(dim=1, keepdim=True)
    return (directions * norms).float()


class PerformerSelfAttention(nn.Module):
    """Non-causal FAVOR+ self-attention.

    :param d_model: token width
    :param n_heads: heads; ``d_model`` must be divisible by it
    :param n_features: random features m per head (None: ``int(d_head * ln d_head)``, the Performer default)
    :param generator: seeded CPU generator for the feature draw
    """

    def __init__(self, d_model: int, n_heads: int, n_features: int | None, generator: torch.Generator) -> None:
        super().__init__()
        d_head = d_model // n_heads
        n_features = n_features or max(1, int(d_head * math.log(d_head)))
        self.n_heads = n_heads
        self.qkv = nn.Linear(d_model, 3 * d_model, bias=False)
        self.out = nn.Linear(d_model, d_model, bias=False)
        features = torch.stack([orthogonal_gaussian_features(n_features, d_head, generator) for _ in range(n_heads)])
        self.register_buffer("features", features)  # (H, m, d_head)

    def _log_features(self, x: Tensor) -> Tensor:
        """log of the unnormalised positive features: w_r^T x - |x|^2 / 2, shape (B, H, L, m)."""
        return x @ self.features.transpose(-1, -2) - 0.5 * (x * x).sum(dim=-1, keepdim=True)

    def _features(self, log_features: Tensor, stabiliser: Tensor) -> Tensor:
        return (torch.exp(log_features - stabiliser) + FAVOR_EPS) / math.sqrt(self.features.shape[1])

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        q, k, v = (_split_heads(t, self.n_heads) for t in self.qkv(x).chunk(3, dim=-1))
        scale = q.shape[-1] ** -0.25  # splits the 1/sqrt(d_k) of eq. (3) between queries and keys
        log_q, log_k = self._log_features(q * scale), self._log_features(k * scale)
        real = key_padding_mask(ctx.mask).transpose(-1, -2)  # (B, 1, L, 1)
        # A constant subtracted per query row, or per batch-and-head for the keys (over real keys only), cancels
        # in the normalised output and keeps exp() from overflowing.
        phi_q = self._features(log_q, log_q.amax(dim=-1, keepdim=True).detach())
        k_stab = log_k.masked_fill(~real, float("-inf")).amax(dim=(-1, -2), keepdim=True).detach()
        phi_k = self._features(log_k, k_stab).masked_fill(~real, 0.0)  # padded keys carry no weight
        context = phi_k.transpose(-1, -2) @ v  # (B, H, m, d_head)
        normaliser = phi_q @ phi_k.sum(dim=-2, keepdim=True).transpose(-1, -2)  # (B, H, L, 1)
        return self.out(_merge_heads((phi_q @ context) / normaliser))


def linformer_layer(d_model: int, n_heads: int, k: int, max_tokens: int, mlp_ratio: int = 4) -> ResidualBlock:
    """A Linformer layer: the attention layer with the softmax mixer swapped for Linformer's."""
    return ResidualBlock(LinformerSelfAttention(d_model, n_heads, k, max_tokens), d_model, mlp_ratio)


def performer_layer(
    d_model: int, n_heads: int, n_features: int | None, generator: torch.Generator, mlp_ratio: int = 4
) -> ResidualBlock:
    """A Performer layer: the attention layer with the softmax mixer swapped for FAVOR+."""
    return ResidualBlock(PerformerSelfAttention(d_model, n_heads, n_features, generator), d_model, mlp_ratio)
