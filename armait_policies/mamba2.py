"""Mamba-2 token mixer (paper Section III-B, eqs. 6-13) and the MAIT Mamba layer.

The block follows the Mamba-2 parameterisation: one input projection to (z, x, B, C, dt); a short causal
depthwise convolution + SiLU over (x, B, C); the selective SSM with a scalar ``A = -exp(A_log)`` per head and
``dt = softplus(dt + dt_bias)``; a skip ``D x``; a gated RMSNorm ``RMSNorm(y * SiLU(z))``; an output projection.
The SSM is discretised as in Mamba-2: ``exp(dt A)`` is the state decay of eq. (7) and ``dt B`` stands in for the
zero-order-hold ``B_bar`` of eq. (8) (their first-order agreement for small ``dt A``), and the chunked scan of
``armait_policies.ssd`` evaluates eqs. (9)-(13): mamba_ssm's fused Triton kernels on CUDA when that package imports,
the pure-PyTorch scan otherwise (:func:`armait_policies.ssd.ssd_scan`).

Padded tokens contribute nothing to the state: their (x, B, C) are zeroed before the convolution and their ``dt``
is zero, so they neither decay nor feed the state (exact for padding anywhere in the sequence).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from armait_policies.attention import RMS_EPS, ResidualBlock, TokenContext, masked_fill_padding
from armait_policies.ssd import fused_chunk_scan, ssd_scan

DT_MIN, DT_MAX, DT_FLOOR = 1e-3, 1e-1, 1e-4
A_INIT_RANGE = (1.0, 16.0)
SEGMENT_ROWS = 2048  # batch x tokens per streamed segment of the mixer


class Mamba2Mixer(nn.Module):
    """Mamba-2 mixer over a sequence in scan order.

    :param d_model: token width D
    :param d_state: state size N per head
    :param d_conv: kernel width of the causal depthwise convolution
    :param expand: inner width ``d_inner = expand * d_model``
    :param headdim: channels P per SSM head; there are ``H = d_inner / headdim`` heads
    :param chunk_size: chunk length of the SSD scan
    :param use_cuda_kernel: ``mamba_ssm``'s Triton scan for CUDA tensors: ``None`` when it imports (else the
        pure-PyTorch scan), ``True`` required (ValueError here if it cannot be imported), ``False`` never. The
        pure-PyTorch scan is the reference and always serves CPU tensors
    """

    def __init__(
        self,
        d_model: int,
        d_state: int = 32,
        d_conv: int = 4,
        expand: int = 2,
        headdim: int = 64,
        chunk_size: int = 32,
        use_cuda_kernel: bool | None = None,
    ) -> None:
        super().__init__()
        d_inner = expand * d_model
        if d_inner % headdim:
            raise ValueError(f"expand * d_model ({d_inner}) must be divisible by mamba_headdim ({headdim})")
        n_heads = d_inner // headdim
        self.d_inner, self.n_heads, self.d_state, self.chunk_size = d_inner, n_heads, d_state, chunk_size
        self.head_dim = headdim
        if use_cuda_kernel and fused_chunk_scan() is None:  # at construction, not on the first CUDA batch
            raise ValueError("use_cuda_kernel=True but mamba_ssm.ops.triton.ssd_combined cannot be imported")
        self.use_cuda_kernel = use_cuda_kernel

        conv_dim = d_inner + 2 * d_state  # x, then B and C shared by all heads (one group)
        self.in_proj = nn.Linear(d_model, d_inner + conv_dim + n_heads, bias=False)  # [z, x, B, C, dt]
        # Only its weight and bias are used: forward prepends the previous d_conv - 1 inputs (zeros at the start),
        # which makes the convolution causal and lets the sequence be streamed in segments.
        self.conv1d = nn.Conv1d(conv_dim, conv_dim, d_conv, groups=conv_dim)
        # dt = softplus(dt_bias) at init is log-uniform in [DT_MIN, DT_MAX]: invert the softplus.
        dt = torch.exp(torch.rand(n_heads) * (math.log(DT_MAX) - math.log(DT_MIN)) + math.log(DT_MIN))
        dt = dt.clamp(min=DT_FLOOR)
        self.dt_bias = nn.Parameter(dt + torch.log(-torch.expm1(-dt)))
        self.A_log = nn.Parameter(torch.log(torch.empty(n_heads).uniform_(*A_INIT_RANGE)))
        self.D = nn.Parameter(torch.ones(n_heads))
        self.norm = nn.RMSNorm(d_inner, eps=RMS_EPS)  # gated: RMSNorm(y * SiLU(z)) * w
        self.out_proj = nn.Linear(d_inner, d_model, bias=False)

    def forward(self, u: Tensor, ctx: TokenContext) -> Tensor:
        # Stream the sequence in segments of about SEGMENT_ROWS (batch x tokens) rows, carrying the conv inputs and
        # the SSM state across segments: the result is the same as one pass, but each segment's activations stay
        # in cache, which keeps the time linear in the length once one pass would no longer fit.
        batch, length, _ = u.shape
        segment = max(self.chunk_size, SEGMENT_ROWS // batch // self.chunk_size * self.chunk_size)
        conv_inputs = u.new_zeros(batch, self.conv1d.kernel_size[0] - 1, self.conv1d.in_channels)
        state = None
        outputs = []
        for start in range(0, length, segment):
            part = slice(start, start + segment)
            out, conv_inputs, state = self._mix(u[:, part], ctx.mask[:, part], conv_inputs, state)
            outputs.append(out)
        return torch.cat(outputs, dim=1) if len(outputs) > 1 else outputs[0]

    def _mix(self, u: Tensor, mask: Tensor, conv_inputs: Tensor, state: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """One segment: returns its output, the last ``d_conv - 1`` conv inputs and the SSM state at its end."""
        batch, length, _ = u.shape
        z, xbc, dt = self.in_proj(u).split([self.d_inner, self.d_inner + 2 * self.d_state, self.n_heads], dim=-1)
        xbc = torch.cat([conv_inputs, masked_fill_padding(xbc, mask)], dim=1)  # padding never enters a conv window
        conv_inputs = xbc[:, xbc.shape[1] - conv_inputs.shape[1] :]
        xbc = F.silu(F.conv1d(xbc.transpose(1, 2), self.conv1d.weight, self.conv1d.bias, groups=xbc.shape[-1]))
        x, B, C = xbc.transpose(1, 2).split([self.d_inner, self.d_state, self.d_state], dim=-1)
        x = x.reshape(batch, length, self.n_heads, self.head_dim)
        B, C = B.unsqueeze(2), C.unsqueeze(2)  # (b, L, 1, N): one group

        # dt and A in at least float32 before any cumulative sum: half precision would turn exp(A_log) into inf.
        work_dtype = torch.promote_types(u.dtype, torch.float32)
        dt = F.softplus(dt.to(work_dtype) + self.dt_bias.to(work_dtype))  # (b, L, H)
        dt = masked_fill_padding(dt, mask)  # dt = 0: padded tokens neither decay nor feed the state
        A = -torch.exp(self.A_log.to(work_dtype))  # eq. (7): one scalar decay rate per head
        # eqs. (9)-(13): h_t = exp(dt_t A) h_{t-1} + dt_t x_t B_t^T, y_t = h_t C_t.
        y, state = ssd_scan(x, dt, A, B, C, self.chunk_size, state, self.use_cuda_kernel)
        y = y + self.D[:, None] * x  # skip connection D x
        y = y.reshape(batch, length, self.d_inner)
        return self.out_proj(self.norm(y * F.silu(z))), conv_inputs, state


class BidirectionalMixer(nn.Module):
    """Sum of a forward scan and a scan over the reversed sequence (separate parameters, Vision-Mamba style).

    Reversing puts the padding (sorted last) first; it stays exact because padded tokens are zeroed before the
    convolution and have ``dt = 0``, so the state is still zero when the first real token arrives.

    :param forward_mixer: mixer for the sequence in scan order
    :param backward_mixer: mixer for the reversed sequence
    """

    def __init__(self, forward_mixer: nn.Module, backward_mixer: nn.Module) -> None:
        super().__init__()
        self.forward_mixer = forward_mixer
        self.backward_mixer = backward_mixer

    def forward(self, x: Tensor, ctx: TokenContext) -> Tensor:
        reversed_ctx = TokenContext(mask=ctx.mask.flip(1), positions=ctx.positions.flip(1))
        backward = self.backward_mixer(x.flip(1), reversed_ctx).flip(1)
        return self.forward_mixer(x, ctx) + backward


def mamba_layer(
    d_model: int,
    *,
    bidirectional: bool = False,
    mlp_ratio: int = 4,
    d_state: int = 32,
    d_conv: int = 4,
    expand: int = 2,
    headdim: int = 64,
    chunk_size: int = 32,
    use_cuda_kernel: bool | None = None,
) -> ResidualBlock:
    """One MAIT Mamba layer: pre-RMSNorm Mamba-2 mixer + residual, RMSNorm + MLP + residual."""

    def make() -> Mamba2Mixer:
        return Mamba2Mixer(d_model, d_state, d_conv, expand, headdim, chunk_size, use_cuda_kernel)

    mixer = BidirectionalMixer(make(), make()) if bidirectional else make()
    return ResidualBlock(mixer, d_model, mlp_ratio)
