"""The chunked SSD scan against the sequential recurrence h_t = exp(a_t) h_{t-1} + x_t B_t^T, y_t = h_t C_t."""

from __future__ import annotations

import math

import pytest
import torch

import armait_policies.ssd as ssd_module
from armait_policies.ssd import segsum, ssd, ssd_with_state


def naive_scan_with_state(x, a, B, C, state=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Token-by-token recurrence, written independently of the chunked algorithm; returns (y, final state)."""
    batch, length, heads, head_dim = x.shape
    B = B.expand(batch, length, heads, B.shape[-1])
    C = C.expand(batch, length, heads, C.shape[-1])
    if state is None:
        state = x.new_zeros(batch, heads, head_dim, B.shape[-1])
    ys = []
    for t in range(length):
        state = torch.exp(a[:, t])[..., None, None] * state + x[:, t, :, :, None] * B[:, t, :, None, :]
        ys.append(torch.einsum("bhpn,bhn->bhp", state, C[:, t]))
    return torch.stack(ys, dim=1), state


def naive_scan(x, a, B, C) -> torch.Tensor:
    return naive_scan_with_state(x, a, B, C)[0]


def random_inputs(length: int, dtype: torch.dtype, bc_heads: int = 3, seed: int = 0, batch: int = 2, heads: int = 3):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, length, heads, 4, generator=g, dtype=dtype)
    a = -torch.rand(batch, length, heads, generator=g, dtype=dtype) * 2.0
    B = torch.randn(batch, length, bc_heads, 5, generator=g, dtype=dtype)
    C = torch.randn(batch, length, bc_heads, 5, generator=g, dtype=dtype)
    return x, a, B, C


@pytest.fixture(params=["one segment", "one chunk per segment"])
def segment_budget(request, monkeypatch):
    """Run each test with the whole sequence in one segment and with the state carried across every chunk."""
    if request.param == "one chunk per segment":
        monkeypatch.setattr(ssd_module, "SEGMENT_ELEMENTS", 1)
    return request.param


def test_hand_worked_two_steps():
    # One head, scalar state: y_1 = C_1 B_1 x_1; y_2 = C_2 (exp(a_2) B_1 x_1 + B_2 x_2).
    x = torch.tensor([2.0, 3.0], dtype=torch.float64).view(1, 2, 1, 1)
    a = torch.tensor([-0.7, -0.5], dtype=torch.float64).view(1, 2, 1)
    B = torch.tensor([0.5, -1.0], dtype=torch.float64).view(1, 2, 1, 1)
    C = torch.tensor([4.0, 2.0], dtype=torch.float64).view(1, 2, 1, 1)
    expected = [4.0 * 0.5 * 2.0, 2.0 * (math.exp(-0.5) * 0.5 * 2.0 - 1.0 * 3.0)]
    for chunk_size in (1, 2, 3):
        y = ssd(x, a, B, C, chunk_size).flatten()
        assert y.tolist() == pytest.approx(expected, abs=1e-12)


def test_segsum_matches_definition():
    a = torch.randn(2, 6, dtype=torch.float64)
    out = segsum(a)
    for i in range(6):
        for j in range(6):
            if i >= j:
                assert out[:, i, j].tolist() == pytest.approx(a[:, j + 1 : i + 1].sum(-1).tolist(), abs=1e-12)
            else:
                assert torch.isneginf(out[:, i, j]).all()


@pytest.mark.parametrize(("length", "chunk_size"), [(37, 8), (64, 16), (5, 64), (100, 7), (1, 4)])
@pytest.mark.parametrize("bc_heads", [1, 3])
def test_float64_matches_recurrence(length, chunk_size, bc_heads, segment_budget):
    x, a, B, C = random_inputs(length, torch.float64, bc_heads)
    torch.testing.assert_close(ssd(x, a, B, C, chunk_size), naive_scan(x, a, B, C), rtol=0, atol=1e-9)


@pytest.mark.parametrize(("length", "chunk_size"), [(45, 16), (130, 32)])
def test_float32_matches_recurrence(length, chunk_size, segment_budget):
    x, a, B, C = random_inputs(length, torch.float64, 1)
    expected = naive_scan(x, a, B, C)
    y32 = ssd(*(t.float() for t in (x, a, B, C)), chunk_size)
    assert y32.dtype == torch.float32
    torch.testing.assert_close(y32.double(), expected, rtol=0, atol=1e-4)


def test_strong_decay_is_stable():
    # Large log-decays: a cumsum-difference segment sum would cancel; exp(segsum) must stay finite and exact.
    x, a, B, C = random_inputs(64, torch.float64, 1)
    a = a * 200.0
    y = ssd(x.float(), a.float(), B.float(), C.float(), 32)
    assert torch.isfinite(y).all()
    torch.testing.assert_close(y.double(), naive_scan(x, a, B, C), rtol=0, atol=1e-4)


def test_padding_tokens_do_not_leak(segment_budget):
    # Padded tokens (x = 0, a = 0) anywhere in the sequence leave the outputs on real tokens unchanged.
    x, a, B, C = random_inputs(30, torch.float64, 1)
    pad_at = torch.tensor([3, 4, 11, 29])
    real = torch.ones(30, dtype=torch.bool)
    real[pad_at] = False
    x[:, pad_at], a[:, pad_at] = 0.0, 0.0
    B[:, pad_at], C[:, pad_at] = 7.0, -3.0  # junk that must not matter
    y = ssd(x, a, B, C, 8)
    y_real = ssd(x[:, real], a[:, real], B[:, real], C[:, real], 8)
    torch.testing.assert_close(y[:, real], y_real, rtol=0, atol=1e-9)


@pytest.mark.parametrize("bc_heads", [1, 3])
def test_gradients_match_recurrence(bc_heads, segment_budget):
    inputs = [t.requires_grad_() for t in random_inputs(21, torch.float64, bc_heads)]
    weight = torch.randn(2, 21, 3, 4, dtype=torch.float64)
    grads = torch.autograd.grad((ssd(*inputs, 8) * weight).sum(), inputs)
    expected = torch.autograd.grad((naive_scan(*inputs) * weight).sum(), inputs)
    for got, want in zip(grads, expected, strict=True):
        assert torch.isfinite(got).all()
        torch.testing.assert_close(got, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("bc_heads", [1, 3])
def test_initial_and_final_state(bc_heads, segment_budget):
    x, a, B, C = random_inputs(29, torch.float64, bc_heads)
    h0 = torch.randn(2, 3, 4, 5, dtype=torch.float64)
    y, h_end = ssd_with_state(x, a, B, C, 8, h0)
    y_ref, h_ref = naive_scan_with_state(x, a, B, C, h0)
    torch.testing.assert_close(y, y_ref, rtol=0, atol=1e-9)
    torch.testing.assert_close(h_end, h_ref, rtol=0, atol=1e-9)
    # Continuing from the final state of a prefix is the same as scanning the whole sequence.
    y1, h1 = ssd_with_state(x[:, :13], a[:, :13], B[:, :13], C[:, :13], 8)
    y2, h2 = ssd_with_state(x[:, 13:], a[:, 13:], B[:, 13:], C[:, 13:], 8, h1)
    y_all, h_all = ssd_with_state(x, a, B, C, 8)
    torch.testing.assert_close(torch.cat([y1, y2], dim=1), y_all, rtol=0, atol=1e-9)
    torch.testing.assert_close(h2, h_all, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="initial_state"):
        ssd_with_state(x, a, B, C, 8, h0[:, :2])


def test_half_precision_inputs_computed_in_float32():
    x, a, B, C = random_inputs(40, torch.float64, 1)
    y = ssd(*(t.bfloat16() for t in (x, a, B, C)), 16)
    assert y.dtype == torch.bfloat16
    torch.testing.assert_close(y.double(), naive_scan(x, a, B, C), rtol=0.05, atol=0.1)


@pytest.mark.parametrize(
    ("shape_x", "shape_a", "shape_b", "chunk_size"),
    [
        ((2, 9, 3, 4), (2, 9, 3), (2, 9, 3, 5), 0),
        ((2, 9, 3, 4), (2, 8, 3), (2, 9, 3, 5), 4),
        ((2, 9, 3, 4), (2, 9, 3), (2, 9, 2, 5), 4),
        ((2, 9, 3), (2, 9, 3), (2, 9, 3, 5), 4),
    ],
)
def test_bad_inputs_raise(shape_x, shape_a, shape_b, chunk_size):
    with pytest.raises(ValueError):
        ssd(torch.zeros(shape_x), torch.zeros(shape_a), torch.zeros(shape_b), torch.zeros(shape_b), chunk_size)
