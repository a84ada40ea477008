"""The SSD scan's backends (armait_policies/ssd.py ``ssd_scan``): the pure-PyTorch scan on the CPU and wherever
mamba_ssm is absent, mamba_ssm's fused Triton kernels on CUDA, and the two agreeing."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch

import armait_policies.ssd as ssd_module
from armait_policies.mamba2 import Mamba2Mixer
from armait_policies.ssd import scan_backend, ssd_scan, ssd_with_state

FUSED = torch.cuda.is_available() and ssd_module.fused_chunk_scan() is not None
needs_fused = pytest.mark.skipif(not FUSED, reason="needs a CUDA device and an importable mamba_ssm")


def random_inputs(
    length: int,
    device: str = "cpu",
    batch: int = 2,
    heads: int = 4,
    head_dim: int = 16,
    d_state: int = 8,
    seed: int = 0,
) -> tuple[torch.Tensor, ...]:
    """(x, dt, A, B, C, h0) in the ranges a Mamba-2 layer feeds the scan: dt = softplus(.) in about [1e-3, 0.7] with
    some padded (dt = 0) tokens, A = -exp(A_log) in [-16, -1], one B/C group."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, length, heads, head_dim, generator=g)
    dt = torch.nn.functional.softplus(torch.randn(batch, length, heads, generator=g) - 2.0)
    dt[:, -3:] = 0.0  # padded tokens neither decay nor feed the state
    A = -torch.empty(heads).uniform_(1.0, 16.0, generator=g)
    B = torch.randn(batch, length, 1, d_state, generator=g)
    C = torch.randn(batch, length, 1, d_state, generator=g)
    h0 = torch.randn(batch, heads, head_dim, d_state, generator=g)
    return tuple(t.to(device) for t in (x, dt, A, B, C, h0))


def reference_kernel(
    x: torch.Tensor,
    dt: torch.Tensor,
    A: torch.Tensor,
    B: torch.Tensor,
    C: torch.Tensor,
    chunk_size: int,
    *,
    initial_states: torch.Tensor | None = None,
    return_final_states: bool = False,
) -> Any:
    """``mamba_chunk_scan_combined``'s documented semantics (no D, z, dt_bias or softplus), token by token:
    h_t = exp(dt_t A) h_{t-1} + (dt_t x_t) B_t^T, y_t = h_t C_t; h of shape (batch, heads, headdim, d_state)."""
    state = x.new_zeros(*x.shape[:1], x.shape[2], x.shape[3], B.shape[-1]) if initial_states is None else initial_states
    ys = []
    for t in range(x.shape[1]):
        decay = torch.exp(dt[:, t] * A)[..., None, None]
        state = decay * state + (dt[:, t, :, None] * x[:, t])[..., None] * B[:, t, :, None, :]
        ys.append(torch.einsum("bhpn,bhn->bhp", state, C[:, t].expand(-1, x.shape[2], -1)))
    y = torch.stack(ys, dim=1)
    return (y, state) if return_final_states else y


def relative_error(actual: torch.Tensor, expected: torch.Tensor) -> float:
    return float((actual - expected).abs().max() / expected.abs().max().clamp_min(1e-12))


@pytest.fixture
def fake_kernel(monkeypatch: pytest.MonkeyPatch) -> Callable[..., Any]:
    """An importable "mamba_ssm" computing the kernel's semantics on any device, so the dispatch and the argument
    mapping are checked without a GPU."""
    monkeypatch.setattr(ssd_module, "fused_chunk_scan", lambda: reference_kernel)
    return reference_kernel


# ---------------------------------------------------------------------------------------------- dispatch (CPU)


def test_the_cpu_always_gets_the_pure_scan(fake_kernel: Callable[..., Any]) -> None:
    for fused in (None, True, False):
        assert scan_backend("cpu", fused) == "pytorch"
        assert scan_backend(torch.device("cpu"), fused) == "pytorch"


def test_cuda_without_mamba_ssm_gets_the_pure_scan(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ssd_module, "fused_chunk_scan", lambda: None)
    assert scan_backend("cuda") == "pytorch"
    assert scan_backend("cuda:0", False) == "pytorch"
    with pytest.raises(ValueError, match="mamba_ssm"):
        scan_backend("cuda", True)


def test_cuda_with_mamba_ssm_gets_the_fused_scan_unless_refused(fake_kernel: Callable[..., Any]) -> None:
    assert scan_backend("cuda") == "mamba_ssm"
    assert scan_backend("cuda:0", True) == "mamba_ssm"
    assert scan_backend("cuda", False) == "pytorch"


def test_mamba_ssm_is_absent_here_or_importable() -> None:
    # The real import: None on this CPU-only machine without the package, the kernel where it is installed.
    kernel = ssd_module.fused_chunk_scan()
    assert kernel is None or kernel.__name__ == "mamba_chunk_scan_combined"


def test_the_pure_scan_is_handed_the_discretised_inputs() -> None:
    x, dt, A, B, C, h0 = random_inputs(13)
    y, state = ssd_scan(x, dt, A, B, C, 4, h0)
    y_ref, state_ref = ssd_with_state(x * dt.unsqueeze(-1), dt * A, B, C, 4, h0)
    assert torch.equal(y, y_ref) and torch.equal(state, state_ref)  # bit for bit: the CPU numbers stay as they were


def test_the_kernel_mapping_gives_the_pure_scan(
    fake_kernel: Callable[..., Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fused branch hands the kernel (x, dt, A, B, C) undiscretised and the state in its layout: with a kernel of
    the documented semantics it gives the pure scan's outputs and final state."""
    x, dt, A, B, C, h0 = (t.double() for t in random_inputs(21))
    monkeypatch.setattr(ssd_module, "scan_backend", lambda device, fused=None: "mamba_ssm")
    for initial in (None, h0):
        y, state = ssd_scan(x, dt, A, B, C, 8, initial)
        y_ref, state_ref = ssd_with_state(x * dt.unsqueeze(-1), dt * A, B, C, 8, initial)
        torch.testing.assert_close(y, y_ref)
        torch.testing.assert_close(state, state_ref)


# ---------------------------------------------------------------------------------------------- CUDA


@needs_fused
@pytest.mark.parametrize("length", [1, 31, 200])
def test_fused_and_pure_scans_agree_on_cuda(length: int) -> None:
    x, dt, A, B, C, h0 = random_inputs(length, "cuda")
    for initial in (None, h0):
        y, state = ssd_scan(x, dt, A, B, C, 32, initial, fused=True)
        y_ref, state_ref = ssd_scan(x, dt, A, B, C, 32, initial, fused=False)
        # Triton's float32 products may run in TF32: agreement to about 1e-3 of the outputs' scale.
        assert relative_error(y, y_ref) < 1e-2
        assert relative_error(state, state_ref) < 1e-2


@needs_fused
def test_fused_and_pure_gradients_agree_on_cuda() -> None:
    inputs = [t.requires_grad_() for t in random_inputs(70, "cuda")]
    grads = {}
    for fused in (True, False):
        y, state = ssd_scan(*inputs[:5], 32, inputs[5], fused=fused)
        weight = torch.linspace(-1.0, 1.0, y.numel(), device="cuda").reshape(y.shape)
        grads[fused] = torch.autograd.grad((y * weight).sum() + state.sum(), inputs)
    for fused_grad, pure_grad in zip(grads[True], grads[False], strict=True):
        assert relative_error(fused_grad, pure_grad) < 1e-2


@needs_fused
def test_a_mamba_layer_gives_the_same_outputs_with_either_scan_on_cuda() -> None:
    torch.manual_seed(0)
    fused = Mamba2Mixer(32, d_state=16, headdim=16, chunk_size=16, use_cuda_kernel=None).cuda()
    pure = Mamba2Mixer(32, d_state=16, headdim=16, chunk_size=16, use_cuda_kernel=False).cuda()
    pure.load_state_dict(fused.state_dict())
    from armait_policies.attention import TokenContext

    u = torch.randn(3, 150, 32, device="cuda")
    mask = torch.ones(3, 150, dtype=torch.bool, device="cuda")
    mask[1, 100:] = False
    ctx = TokenContext(mask=mask, positions=torch.rand(3, 150, 2, device="cuda"))
    with torch.no_grad():
        assert relative_error(fused(u, ctx), pure(u, ctx)) < 1e-2
