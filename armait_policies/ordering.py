"""Scan orders for token sets: a set has no order and a Mamba scan needs one.

``scan_order`` returns, per batch element, the permutation that puts the tokens in scan order, real tokens first
and padded tokens last (so a causal scan reaches every real token before any padding):

- ``"hilbert"``: along a Hilbert curve over the 2-D positions (neighbours on the curve are neighbours in the plane).
  Ties (tokens in the same grid cell) are broken by a fixed random projection of the token features, so the order
  depends only on the token set, never on the order of the input rows: identical tokens are interchangeable.
- ``"none"``: the input row order.
- ``"random"``: a fresh uniform random order per call, drawn from a ``torch.Generator`` the caller seeds
  (Graph-Mamba-style permutation training).
"""

from __future__ import annotations

import torch
from torch import Tensor

ORDERS = ("hilbert", "none", "random")

HILBERT_BITS = 16  # a 65536 x 65536 grid: codes < 2**32 fit int64 with room for the padding sentinel
_PAD_CODE = 1 << 40


def hilbert_index(positions: Tensor, bits: int = HILBERT_BITS) -> Tensor:
    """Index along the Hilbert curve of order ``bits`` of 2-D positions in [0, 1] (values outside are clamped).

    Vectorised form of the classic bit-by-bit ``xy2d`` (Hamilton's quadrant rotation): at each level, read one
    bit of x and y, add the quadrant's offset, then rotate/reflect the remaining coordinates into that quadrant's
    frame.

    :param positions: (..., 2) float tensor
    :param bits: bits per axis; the grid has ``2**bits`` cells per side
    :return: (...) int64 tensor in [0, 4**bits)
    """
    if not 1 <= bits <= 30:
        raise ValueError(f"bits must be in [1, 30], got {bits}")
    if positions.shape[-1] != 2:
        raise ValueError(f"positions must have a last axis of size 2, got shape {tuple(positions.shape)}")
    side = 1 << bits
    grid = (positions.detach().to(torch.float64).clamp(0.0, 1.0) * side).floor().clamp(max=side - 1).long()
    x, y = grid[..., 0], grid[..., 1]
    index = torch.zeros_like(x)
    s = side >> 1
    while s > 0:
        rx = (x & s) > 0
        ry = (y & s) > 0
        index += s * s * ((3 * rx.long()) ^ ry.long())
        # Rotate the quadrant so the sub-curve starts and ends where the parent curve expects.
        flip = rx & ~ry
        x = torch.where(flip, side - 1 - x, x)
        y = torch.where(flip, side - 1 - y, y)
        x, y = torch.where(~ry, y, x), torch.where(~ry, x, y)
        s >>= 1
    return index


def _stable_argsort(key: Tensor) -> Tensor:
    return torch.sort(key, dim=-1, stable=True).indices


def scan_order(
    positions: Tensor,
    pad_mask: Tensor,
    order: str,
    *,
    features: Tensor | None = None,
    tie_projection: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Permutation into scan order, padded tokens last.

    :param positions: (B, L, 2) positions in [0, 1]
    :param pad_mask: (B, L) bool, True for a real token
    :param order: one of ``ORDERS``
    :param features: (B, L, d) token features, used with ``tie_projection`` to break Hilbert ties
    :param tie_projection: (d,) fixed vector; ``features @ tie_projection`` is the tie-break key
    :param generator: CPU generator for ``"random"``
    :return: (B, L) int64 indices: ``x.gather(1, perm)`` is in scan order
    """
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    padding = ~pad_mask
    if order == "none":
        return _stable_argsort(padding.long())
    if order == "random":
        key = torch.rand(pad_mask.shape, generator=generator, dtype=torch.float64).to(pad_mask.device)
        return _stable_argsort(key + 2.0 * padding)
    perm = torch.arange(pad_mask.shape[-1], device=pad_mask.device).expand(pad_mask.shape)
    if features is not None and tie_projection is not None:
        # Lexicographic sort (curve index, tie key): sort by the secondary key first, then stably by the primary.
        tie_key = features.detach() @ tie_projection.to(features.dtype)
        perm = _stable_argsort(tie_key)
    code = hilbert_index(positions).masked_fill(padding, _PAD_CODE)
    return perm.gather(1, _stable_argsort(code.gather(1, perm)))
