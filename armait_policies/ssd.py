"""Chunked state-space-duality (SSD) scan of Mamba-2 in pure PyTorch.

The scan computes, per batch element and head, the discrete recurrence of the paper's eqs. (9)-(10) with a scalar
decay per head (the Mamba-2 restriction of eq. (7)):

    h_t = exp(a_t) h_{t-1} + x_t B_t^T,        y_t = h_t C_t,

with h_t of shape (headdim, d_state) and h_0 = 0. Unrolled, y = (L o C B^T) x with the 1-semiseparable mask
L[t, s] = exp(a_{s+1} + ... + a_t) for t >= s: the global convolution of eqs. (12)-(13). The chunked algorithm
(Dao & Gu 2024, the functional form of Mamba's ``ssd_minimal``) splits the sequence into chunks of ``chunk_size``
tokens, evaluates the quadratic form inside each chunk, and passes states between chunks, so the cost is linear
in the length for a fixed chunk size and no matrix larger than (chunk_size x chunk_size) per chunk is built.

:func:`ssd_scan` is the entry point of the Mamba-2 layers: it runs the fused Triton kernels of the optional
``mamba_ssm`` package on CUDA tensors when that package imports (:func:`scan_backend` says which backend a device
gets), and the pure-PyTorch scan of this module everywhere else; the pure scan is the reference.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor


def segsum(a: Tensor) -> Tensor:
    """Stable segment sum: ``out[..., i, j] = a[..., j+1] + ... + a[..., i]`` for ``i >= j``, ``-inf`` above.

    Summing the masked increments directly avoids the catastrophic cancellation of ``cumsum[i] - cumsum[j]``.

    :param a: tensor of shape (..., T)
    :return: tensor of shape (..., T, T)
    """
    length = a.shape[-1]
    lower_strict = torch.ones(length, length, dtype=torch.bool, device=a.device).tril(-1)
    increments = a.unsqueeze(-1).expand(*a.shape, length).masked_fill(~lower_strict, 0.0)
    sums = increments.cumsum(dim=-2)
    lower = torch.ones(length, length, dtype=torch.bool, device=a.device).tril(0)
    return sums.masked_fill(~lower, float("-inf"))


def _to_chunks(t: Tensor, n_chunks: int, chunk_size: int) -> Tensor:
    """(b, T, h, ...) -> (b, h, c, Q, ...): heads first so the per-chunk products are batched matmuls."""
    t = t.reshape(t.shape[0], n_chunks, chunk_size, *t.shape[2:])
    return t.movedim(3, 1)


SEGMENT_ELEMENTS = 1 << 18  # per-segment budget for the (chunk x chunk) decay tensors: 1 MiB in float32 (cache-sized)


def _ssd_segment(x: Tensor, a: Tensor, B: Tensor, C: Tensor, state: Tensor) -> tuple[Tensor, Tensor]:
    """Chunked SSD over consecutive chunks, starting from ``state``.

    :param x: (b, h, c, Q, p);  ``a``: (b, h, c, Q);  ``B``, ``C``: (b, h or 1, c, Q, n);  ``state``: (b, h, n, p)
    :return: outputs (b, h, c, Q, p) and the state after the last chunk (b, h, n, p)
    """
    a_cumsum = a.cumsum(dim=-1)

    # 1. Intra-chunk outputs: the quadratic (attention-like) form with the decay mask inside each chunk.
    decay_mask = torch.exp(segsum(a))  # (b, h, c, Q, Q)
    scores = C @ B.transpose(-1, -2)  # (b, h|1, c, Q, Q): shared by all heads when B, C have one head
    y = (scores * decay_mask) @ x  # (b, h, c, Q, p)

    # 2. State at the end of each chunk from its own inputs: sum_s exp(a_{s+1} + ... + a_Q) B_s x_s^T.
    decay_to_end = torch.exp(a_cumsum[..., -1:] - a_cumsum)  # (b, h, c, Q), each term <= 1
    chunk_states = (B * decay_to_end.unsqueeze(-1)).transpose(-1, -2) @ x  # (b, h, c, n, p)

    # 3. Inter-chunk recurrence S_r = exp(A_r) S_{r-1} + chunk_states_r (A_r: chunk r's total log-decay), as a
    # (c x c) masked matmul plus the decayed incoming state.
    chunk_totals = a_cumsum[..., -1]  # (b, h, c)
    chunk_decay = torch.exp(segsum(chunk_totals))  # [r, j] = exp(A_{j+1} + ... + A_r)
    state_decay = torch.exp(chunk_totals.cumsum(dim=-1)).unsqueeze(-1)  # exp(A_0 + ... + A_r)
    end_states = chunk_decay @ chunk_states.flatten(-2) + state_decay * state.flatten(-2).unsqueeze(2)
    end_states = end_states.unflatten(-1, state.shape[-2:])  # row r: state at the end of chunk r
    states_in = torch.cat([state.unsqueeze(2), end_states[:, :, :-1]], dim=2)  # chunk r starts from row r - 1

    # 4. Contribution of the entering state to each position: exp(a_1 + ... + a_t) C_t^T S.
    y = y + (C @ states_in) * torch.exp(a_cumsum).unsqueeze(-1)
    return y, end_states[:, :, -1]


def ssd_with_state(
    x: Tensor, a: Tensor, B: Tensor, C: Tensor, chunk_size: int = 32, initial_state: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Chunked SSD scan from a given state, also returning the final state (to continue the scan later).

    Long sequences are processed in segments of whole chunks, the state carried from one segment to the next, so
    the (chunk x chunk) intermediates stay cache-sized (``SEGMENT_ELEMENTS``) and the cost stays linear in the
    length: the dense inter-chunk step is quadratic only in the chunks of one segment.

    :param x: inputs (batch, length, heads, headdim), already discretised (Mamba-2 passes ``x * dt``)
    :param a: log-decays (batch, length, heads), ``dt * A`` (<= 0 for a stable system)
    :param B: input matrices (batch, length, heads or 1, d_state); a size-1 head axis is shared by all heads
    :param C: output matrices, same shape as ``B``
    :param chunk_size: tokens per chunk; any length works (the last chunk is padded with ``x = 0, a = 0``,
        which changes neither the outputs on real positions nor the final state)
    :param initial_state: h_0 (batch, heads, headdim, d_state); zeros when None
    :return: y (batch, length, heads, headdim) in the dtype of ``x``, and h_T (batch, heads, headdim, d_state)
    """
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if x.dim() != 4 or a.shape != x.shape[:3]:
        raise ValueError(
            f"x must be (batch, length, heads, headdim) and a (batch, length, heads); got {x.shape}, {a.shape}"
        )
    if B.shape != C.shape or B.shape[:2] != x.shape[:2] or B.shape[2] not in (1, x.shape[2]):
        raise ValueError(f"B and C must be (batch, length, heads or 1, d_state); got {B.shape}, {C.shape}")
    batch, length, n_heads, head_dim = x.shape
    state_shape = (batch, n_heads, head_dim, B.shape[-1])
    if initial_state is not None and tuple(initial_state.shape) != state_shape:
        raise ValueError(f"initial_state must have shape {state_shape}, got {tuple(initial_state.shape)}")
    out_dtype = x.dtype
    # Half precision would overflow exp() and lose the cumulative decays: compute in at least float32.
    work_dtype = torch.promote_types(x.dtype, torch.float32)
    x, a, B, C = (t.to(work_dtype) for t in (x, a, B, C))

    pad = (-length) % chunk_size
    if pad:
        x = F.pad(x, (0, 0, 0, 0, 0, pad))
        a = F.pad(a, (0, 0, 0, pad))
        B = F.pad(B, (0, 0, 0, 0, 0, pad))
        C = F.pad(C, (0, 0, 0, 0, 0, pad))
    n_chunks = (length + pad) // chunk_size
    x, B, C = (_to_chunks(t, n_chunks, chunk_size) for t in (x, B, C))  # (b, h, c, Q, p|n)
    a = _to_chunks(a, n_chunks, chunk_size)  # (b, h, c, Q)

    per_chunk = batch * n_heads * chunk_size * chunk_size
    segment = max(1, SEGMENT_ELEMENTS // per_chunk)
    # Internally the state is kept as h^T (b, h, n, p), the layout of the chunk products.
    if initial_state is None:
        state = x.new_zeros(batch, n_heads, B.shape[-1], head_dim)
    else:
        state = initial_state.to(work_dtype).transpose(-1, -2)
    outputs = []
    for start in range(0, n_chunks, segment):
        part = slice(start, start + segment)
        y, state = _ssd_segment(x[:, :, part], a[:, :, part], B[:, :, part], C[:, :, part], state)
        outputs.append(y)
    y = torch.cat(outputs, dim=2) if len(outputs) > 1 else outputs[0]
    y = y.movedim(1, 3).reshape(batch, n_chunks * chunk_size, n_heads, head_dim)
    return y[:, :length].to(out_dtype), state.transpose(-1, -2).to(out_dtype)


def ssd(x: Tensor, a: Tensor, B: Tensor, C: Tensor, chunk_size: int = 32) -> Tensor:
    """Chunked SSD scan from a zero state: ``ssd_with_state`` without the state (Mamba's ``ssd_minimal`` form).

    :param x: inputs (batch, length, heads, headdim), already discretised (Mamba-2 passes ``x * dt``)
    :param a: log-decays (batch, length, heads), ``dt * A``
    :param B: input matrices (batch, length, heads or 1, d_state)
    :param C: output matrices, same shape as ``B``
    :param chunk_size: tokens per chunk (any length works)
    :return: y (batch, length, heads, headdim)
    """
    return ssd_with_state(x, a, B, C, chunk_size)[0]


#: The backends of :func:`ssd_scan`: mamba_ssm's fused Triton kernels, or this module's pure-PyTorch scan.
SCAN_BACKENDS = ("mamba_ssm", "pytorch")


@functools.cache
def fused_chunk_scan() -> Callable[..., Any] | None:
    """``mamba_ssm.ops.triton.ssd_combined.mamba_chunk_scan_combined``, or None when it cannot be imported.

    Imported once, on the first CUDA scan: importing it loads Triton, which costs seconds a CPU run never pays.
    """
    try:
        from mamba_ssm.ops.triton.ssd_combined import mamba_chunk_scan_combined
    except Exception:  # an absent or half-built mamba_ssm (or Triton) raises ImportError, RuntimeError, ...
        return None
    return mamba_chunk_scan_combined


def scan_backend(device: torch.device | str, fused: bool | None = None) -> str:
    """The backend :func:`ssd_scan` runs for tensors on ``device``, one of :data:`SCAN_BACKENDS`.

    :param device: where the scan's tensors are
    :param fused: ``None``: mamba_ssm's kernels on CUDA when they import, else the pure scan; ``True``: mamba_ssm's
        kernels on CUDA, required; ``False``: always the pure scan. A CPU device always gets the pure scan.
    :return: ``"mamba_ssm"`` or ``"pytorch"``
    :raises ValueError: for ``fused=True`` on CUDA when mamba_ssm's kernels cannot be imported
    """
    if fused is False or torch.device(device).type != "cuda":
        return "pytorch"
    if fused_chunk_scan() is not None:
        return "mamba_ssm"
    if fused:
        raise ValueError("fused=True but mamba_ssm.ops.triton.ssd_combined cannot be imported")
    return "pytorch"


def ssd_scan(
    x: Tensor,
    dt: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    chunk_size: int = 32,
    initial_state: Tensor | None = None,
    fused: bool | None = None,
) -> tuple[Tensor, Tensor]:
    """The Mamba-2 SSM ``h_t = exp(dt_t A) h_{t-1} + dt_t x_t B_t^T``, ``y_t = h_t C_t``, on the backend
    :func:`scan_backend` picks for ``x``'s device.

    :param x: inputs (batch, length, heads, headdim), not discretised
    :param dt: step sizes (batch, length, heads), >= 0 (after the softplus; 0 on padded tokens)
    :param A: decay rates (heads,), < 0
    :param B: input matrices (batch, length, 1, d_state): one group shared by all heads (or one per head)
    :param C: output matrices, same shape as ``B``
    :param chunk_size: tokens per chunk (any length works)
    :param initial_state: h_0 (batch, heads, headdim, d_state); zeros when None
    :param fused: see :func:`scan_backend`
    :return: y (batch, length, heads, headdim) in the dtype of ``x``, and h_T (batch, heads, headdim, d_state)
    """
    if scan_backend(x.device, fused) == "mamba_ssm":
        scan = fused_chunk_scan()
        assert scan is not None  # scan_backend checked it
        # The kernel discretises itself, with dt as given (no dt_bias, no softplus, and the default dt_limit
        # (0, inf) clamps nothing): its decay is exp(dt_t A) and its input dt_t x_t, the two products the pure
        # scan below is handed, and its states have the same (batch, heads, headdim, d_state) layout.
        y, state = scan(x, dt, A, B, C, chunk_size, initial_states=initial_state, return_final_states=True)
        return y.to(x.dtype), state.to(x.dtype)
    return ssd_with_state(x * dt.unsqueeze(-1), dt * A, B, C, chunk_size, initial_state)
