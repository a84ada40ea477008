"""Token encoders: layout, layers against naive references, padding invariance, permutation equivariance."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from armait_policies import encoders, mamba2
from armait_policies.attention import RMS_EPS, TokenContext, attention_layer
from armait_policies.efficient_attention import LinformerSelfAttention, PerformerSelfAttention
from armait_policies.encoders import (
    ENCODERS,
    EncoderOptions,
    EncoderShape,
    LayerOptions,
    TokenEncoder,
    applicable_options,
    build_encoder,
    describe_layout,
    encoder_names,
    layer_layout,
    register_encoder,
)
from armait_policies.graph_encoders import knn_graph
from armait_policies.mamba2 import Mamba2Mixer
from armait_policies.ordering import hilbert_index, scan_order

D_MODEL = 32
# Small options, each given to the encoders that take it.
SMALL = {"mamba_headdim": 16, "chunk_size": 8, "d_state": 8, "mlp_ratio": 2, "knn": 4, "max_tokens": 64}
# (name, build_encoder arguments): every encoder, plus the bidirectional variants that scan the reversed sequence.
ENCODER_CASES = [(name, {"encoder": name}) for name in ENCODERS] + [
    ("mait-bidirectional", {"encoder": "mait", "bidirectional": True, "attention_ratio": 0.0}),
    ("mait-pure-mamba", {"encoder": "mait", "attention_ratio": 0.0}),
    ("pointer-bidirectional", {"encoder": "pointer", "bidirectional": True}),
]


def make_encoder(args: dict, **extra) -> torch.nn.Module:
    torch.manual_seed(0)
    kwargs = {"d_model": D_MODEL, "n_heads": 4, "n_layers": 3, **args, **extra}
    name = kwargs.pop("encoder")
    return build_encoder(name, **{**applicable_options(name, SMALL), **kwargs}).eval()


def token_batch(batch: int = 3, length: int = 19, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    h = torch.randn(batch, length, D_MODEL, generator=g)
    positions = torch.rand(batch, length, 2, generator=g)
    mask = torch.ones(batch, length, dtype=torch.bool)
    mask[1, 12:] = False  # one shorter set
    positions[2, :4] = positions[2, min(4, length - 1)]  # tokens sharing a position (UAVs at the depot): a Hilbert tie
    return h, mask, positions


# --- layout and arguments ---------------------------------------------------------------------------------------


def test_layout_counts_and_interleaving():
    layout = layer_layout(10, 0.7)
    assert layout.count("attention") == 7 and layout.count("mamba") == 3
    assert layout == ["mamba", "attention", "attention"] * 3 + ["attention"]
    assert layer_layout(10, 0.3) == ["mamba", "mamba", "mamba", "attention"] + ["mamba", "mamba", "attention"] * 2
    assert layer_layout(15, 0.3).count("attention") == 5  # 4.5 rounds up
    assert layer_layout(6, 0.0) == ["mamba"] * 6
    assert layer_layout(6, 1.0) == ["attention"] * 6
    assert layer_layout(1, 0.5) == ["attention"]


@pytest.mark.parametrize(("n_layers", "ratio"), [(0, 0.5), (-2, 0.5), (2.5, 0.5), (4, -0.1), (4, 1.5), (4, "a")])
def test_layout_bad_arguments(n_layers, ratio):
    with pytest.raises(ValueError, match="n_layers" if ratio == 0.5 else "attention_ratio"):
        layer_layout(n_layers, ratio)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"encoder": "lstm"}, "encoder"),
        ({"n_layers": 0}, "n_layers"),
        ({"attention_ratio": 1.2}, "attention_ratio"),
        ({"encoder": "transformer", "attention_ratio": -1.0}, "attention_ratio"),
        ({"d_model": 30, "n_heads": 4}, "n_heads"),
        ({"d_model": 0}, "d_model"),
        ({"order": "zorder"}, "order"),
        ({"bidirectional": 1}, "bidirectional"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"d_state": 2.0}, "d_state"),
        ({"mamba_headdim": 24}, "mamba_headdim"),
        ({"not_an_option": 3}, "not_an_option"),
        ({"use_cuda_kernel": "yes"}, "use_cuda_kernel"),
        ({"encoder": "pointer", "d_model": 33, "n_heads": 1, "bidirectional": True}, "d_model"),
    ],
)
def test_build_encoder_bad_arguments(kwargs, field):
    kwargs = {"d_model": D_MODEL, "n_heads": 4, **kwargs}
    with pytest.raises(ValueError, match=field):
        build_encoder(kwargs.pop("encoder", "mait"), **kwargs)


@pytest.mark.parametrize(
    ("encoder", "options", "refused"),
    [
        ("mait", {"knn": 4}, r"\['knn'\] do not apply to encoder 'mait'"),
        (
            "transformer",
            {"mamba_headdim": 16, "mlp_ratio": 2},
            r"\['mamba_headdim'\] do not apply to encoder 'transformer'",
        ),
        ("pointer", {"mlp_ratio": 2}, r"\['mlp_ratio'\] do not apply to encoder 'pointer'"),
        ("gnn", {"linformer_k": 8, "d_state": 8}, r"\['d_state', 'linformer_k'\] do not apply to encoder 'gnn'"),
    ],
)
def test_an_option_another_encoder_takes_is_refused_by_name(encoder, options, refused):
    with pytest.raises(ValueError, match=refused):
        build_encoder(encoder, d_model=D_MODEL, n_heads=4, **options)


def test_every_encoder_takes_its_own_options_and_the_filter_keeps_only_those():
    assert encoder_names()[: len(ENCODERS)] == ENCODERS
    assert applicable_options("pointer", SMALL) == {}
    assert applicable_options("gnn", SMALL) == {"mlp_ratio": 2, "knn": 4}
    assert set(applicable_options("mait", SMALL)) == {"mamba_headdim", "chunk_size", "d_state", "mlp_ratio"}
    with pytest.raises(ValueError, match="performer_features must be an integer >= 1"):
        build_encoder("performer", d_model=D_MODEL, n_heads=4, performer_features=0)


def test_a_registered_encoder_is_built_by_name_and_a_second_registration_is_refused(monkeypatch):
    from dataclasses import dataclass

    monkeypatch.setattr(encoders, "_REGISTRY", dict(encoders._REGISTRY))

    @dataclass(frozen=True)
    class IdentityOptions(EncoderOptions):
        scale: int = 1

    @register_encoder("identity", IdentityOptions)
    def identity(shape: EncoderShape, options: IdentityOptions) -> TokenEncoder:
        return TokenEncoder([], [], shape.d_model, shape.order, options.seed)

    assert "identity" in encoder_names()
    encoder = build_encoder("identity", d_model=D_MODEL, n_heads=4, scale=2)
    assert isinstance(encoder, TokenEncoder) and encoder.layout == []
    with pytest.raises(ValueError, match=r"\['knn'\] do not apply to encoder 'identity'"):
        build_encoder("identity", d_model=D_MODEL, n_heads=4, knn=3)
    with pytest.raises(ValueError, match="'identity' is already registered"):
        register_encoder("identity", LayerOptions)
    with pytest.raises(ValueError, match="must be an EncoderOptions dataclass"):
        register_encoder("other", dict)  # type: ignore[arg-type]


def test_an_encoder_describes_its_layer_mix():
    assert make_encoder({"encoder": "mait"}, n_layers=6, attention_ratio=0.67).describe() == describe_layout(6, 0.67)
    assert make_encoder({"encoder": "transformer"}).describe() == describe_layout(3, 1.0)
    assert make_encoder({"encoder": "gnn"}, n_layers=2).describe() == "gnn configuration (2 gnn layers)"


def test_cuda_kernel_request_without_mamba_ssm():
    try:
        import mamba_ssm.ops.triton.ssd_combined  # noqa: F401
    except Exception:
        with pytest.raises(ValueError, match="use_cuda_kernel"):
            build_encoder("mait", d_model=D_MODEL, n_heads=4, use_cuda_kernel=True)
    else:
        pytest.skip(reason="mamba_ssm is installed here, so the missing-package error cannot occur")


def test_forward_checks_shapes():
    encoder = make_encoder({"encoder": "mait"})
    h, mask, positions = token_batch()
    with pytest.raises(ValueError, match="positions"):
        encoder(h, mask, positions[..., :1])
    with pytest.raises(ValueError, match="pad_mask"):
        encoder(h, mask[:, :-1], positions)
    with pytest.raises(ValueError, match="h must"):
        encoder(h[..., :-1], mask, positions)


# --- ordering -----------------------------------------------------------------------------------------------------


def test_hilbert_first_order_and_adjacency():
    cells = torch.tensor([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=torch.float64)
    assert hilbert_index((cells + 0.5) / 2, bits=1).tolist() == [0, 1, 2, 3]
    side = 8
    grid = torch.stack(torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij"), -1).reshape(-1, 2)
    index = hilbert_index((grid + 0.5) / side, bits=3)
    assert sorted(index.tolist()) == list(range(side * side))  # a bijection onto the curve
    path = grid[torch.argsort(index)]
    assert ((path[1:] - path[:-1]).abs().sum(-1) == 1).all()  # consecutive curve points are grid neighbours


def test_scan_order_puts_padding_last():
    h, mask, positions = token_batch()
    for order in ("hilbert", "none", "random"):
        perm = scan_order(positions, mask, order, features=h, tie_projection=torch.randn(D_MODEL))
        sorted_mask = mask.gather(1, perm)
        assert (sorted_mask.long().diff(dim=1) <= 0).all(), order
        assert (perm.sort(dim=1).values == torch.arange(h.shape[1])).all()
    assert (scan_order(positions, mask, "none")[0] == torch.arange(h.shape[1])).all()


def test_random_order_is_seeded():
    h, mask, positions = token_batch()
    first, second = (make_encoder({"encoder": "mait"}, order="random", seed=3) for _ in range(2))
    with torch.no_grad():
        a1, a2 = first(h, mask, positions), first(h, mask, positions)
        b1, b2 = second(h, mask, positions), second(h, mask, positions)
    torch.testing.assert_close(a1, b1, rtol=0, atol=0)
    torch.testing.assert_close(a2, b2, rtol=0, atol=0)
    assert not torch.allclose(a1, a2)  # a fresh order per call


# --- layers against naive references ------------------------------------------------------------------------------


def rms_norm(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return x / torch.sqrt(x.pow(2).mean(-1, keepdim=True) + RMS_EPS) * weight


def naive_mamba_mixer(m: Mamba2Mixer, u: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The Mamba-2 block token by token: explicit causal conv taps and the state recurrence."""
    batch, length, _ = u.shape
    heads, head_dim, n = m.n_heads, m.head_dim, m.d_state
    proj = u @ m.in_proj.weight.T
    z, xbc, dt = proj[..., : m.d_inner], proj[..., m.d_inner : 2 * m.d_inner + 2 * n], proj[..., -heads:]
    xbc = xbc * mask[..., None]
    taps = m.conv1d.weight[:, 0, :]
    kernel = taps.shape[1]
    conv = []
    for t in range(length):
        acc = m.conv1d.bias.expand(batch, -1).clone()
        for k in range(kernel):
            if t - (kernel - 1) + k >= 0:
                acc = acc + taps[:, k] * xbc[:, t - (kernel - 1) + k]
        conv.append(acc)
    xbc = F.silu(torch.stack(conv, 1))
    x = xbc[..., : m.d_inner].reshape(batch, length, heads, head_dim)
    B, C = xbc[..., m.d_inner : m.d_inner + n], xbc[..., m.d_inner + n :]
    dt = F.softplus(dt + m.dt_bias) * mask[..., None]
    A = -torch.exp(m.A_log)
    state = u.new_zeros(batch, heads, head_dim, n)
    ys = []
    for t in range(length):
        decay = torch.exp(dt[:, t] * A)[..., None, None]
        state = decay * state + (dt[:, t, :, None] * x[:, t])[..., None] * B[:, t, None, None, :]
        ys.append(state @ C[:, t, None, :, None].squeeze(-1).unsqueeze(-1))
    y = torch.stack(ys, 1).squeeze(-1) + m.D[:, None] * x
    gated = y.reshape(batch, length, m.d_inner) * F.silu(z)
    return rms_norm(gated, m.norm.weight) @ m.out_proj.weight.T


@pytest.mark.parametrize("segment_rows", [None, 16])
def test_mamba_mixer_matches_naive_block(segment_rows, monkeypatch):
    if segment_rows is not None:  # stream in 8-token segments (batch 2): conv inputs and state carried across
        monkeypatch.setattr(mamba2, "SEGMENT_ROWS", segment_rows)
    torch.manual_seed(1)
    mixer = Mamba2Mixer(D_MODEL, d_state=8, d_conv=4, expand=2, headdim=16, chunk_size=8).double()
    u = torch.randn(2, 21, D_MODEL, dtype=torch.float64)
    mask = torch.ones(2, 21, dtype=torch.bool)
    mask[0, 15:] = False
    ctx = TokenContext(mask=mask, positions=torch.zeros(2, 21, 2, dtype=torch.float64))
    got = mixer(u, ctx)
    want = naive_mamba_mixer(mixer, u, mask)
    torch.testing.assert_close(got[mask], want[mask], rtol=0, atol=1e-9)


def test_attention_layer_matches_explicit_softmax():
    torch.manual_seed(2)
    layer = attention_layer(D_MODEL, 4, mlp_ratio=2).double()
    h = torch.randn(2, 9, D_MODEL, dtype=torch.float64)
    mask = torch.tensor([[True] * 9, [True] * 5 + [False] * 4])
    got = layer(h, TokenContext(mask=mask, positions=torch.zeros(2, 9, 2, dtype=torch.float64)))

    attn = layer.mixer
    x = rms_norm(h, layer.mixer_norm.weight)
    q, k, v = (x @ attn.qkv.weight.T).chunk(3, dim=-1)  # eq. (2)
    heads = []
    for head in range(4):
        cols = slice(8 * head, 8 * head + 8)
        delta = q[..., cols] @ k[..., cols].transpose(1, 2) / math.sqrt(8)  # eq. (3)
        delta = delta.masked_fill(~mask[:, None, :], float("-inf"))
        heads.append(torch.softmax(delta, dim=-1) @ v[..., cols])  # eq. (4)
    h1 = h + torch.cat(heads, -1) @ attn.out.weight.T  # eq. (5) + residual
    want = h1 + layer.mlp(rms_norm(h1, layer.mlp_norm.weight))
    torch.testing.assert_close(got[mask], want[mask], rtol=0, atol=1e-10)


def test_linformer_matches_formula():
    torch.manual_seed(3)
    mixer = LinformerSelfAttention(D_MODEL, 4, k=6, max_tokens=16).double()
    x = torch.randn(2, 11, D_MODEL, dtype=torch.float64)
    mask = torch.tensor([[True] * 11, [True] * 7 + [False] * 4])
    got = mixer(x, TokenContext(mask=mask, positions=torch.zeros(2, 11, 2, dtype=torch.float64)))
    q, k, v = (x @ mixer.qkv.weight.T).chunk(3, dim=-1)
    E = mixer.projection[:, :11]
    out = []
    for b in range(2):
        n = int(mask[b].sum())  # only the real tokens' columns of E take part
        kb, vb = E[:, :n] @ k[b, :n], E[:, :n] @ v[b, :n]
        heads = []
        for head in range(4):
            cols = slice(8 * head, 8 * head + 8)
            scores = q[b, :, cols] @ kb[:, cols].T / math.sqrt(8)
            heads.append(torch.softmax(scores, -1) @ vb[:, cols])
        out.append(torch.cat(heads, -1) @ mixer.out.weight.T)
    torch.testing.assert_close(got, torch.stack(out), rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="max_tokens"):
        mixer(torch.zeros(1, 17, D_MODEL, dtype=torch.float64), TokenContext(torch.ones(1, 17, dtype=torch.bool), None))


def performer_and_softmax_outputs(n_features: int):
    torch.manual_seed(4)
    performer = PerformerSelfAttention(D_MODEL, 4, n_features, generator=torch.Generator().manual_seed(0)).double()
    x = torch.randn(2, 12, D_MODEL, dtype=torch.float64)
    mask = torch.tensor([[True] * 12, [True] * 8 + [False] * 4])
    ctx = TokenContext(mask=mask, positions=torch.zeros(2, 12, 2, dtype=torch.float64))
    softmax = attention_layer(D_MODEL, 4).mixer.double()
    softmax.qkv.weight.data.copy_(performer.qkv.weight)
    softmax.out.weight.data.copy_(performer.out.weight)
    # Uniform attention over the real tokens: the trivial approximation a useful Performer must beat.
    values = (x @ performer.qkv.weight.T).chunk(3, dim=-1)[2]
    uniform = torch.stack([values[b][mask[b]].mean(0).expand(12, -1) for b in range(2)]) @ performer.out.weight.T
    return performer(x, ctx)[mask], softmax(x, ctx)[mask], uniform[mask]


def test_performer_approximates_softmax_attention():
    many, exact, uniform = performer_and_softmax_outputs(4096)
    few, _, _ = performer_and_softmax_outputs(16)
    error = (many - exact).abs().mean()
    assert error < 0.25 * (uniform - exact).abs().mean()
    assert error < 0.5 * (few - exact).abs().mean()  # the random-feature estimate converges with m


def test_performer_features_are_seeded():
    def draw(seed: int) -> torch.Tensor:
        return PerformerSelfAttention(D_MODEL, 4, None, generator=torch.Generator().manual_seed(seed)).features

    assert draw(0).shape == (4, int(8 * math.log(8)), 8)
    assert torch.equal(draw(0), draw(0)) and not torch.equal(draw(0), draw(1))


def test_knn_graph_matches_brute_force():
    g = torch.Generator().manual_seed(5)
    positions = torch.rand(2, 15, 2, generator=g)
    mask = torch.ones(2, 15, dtype=torch.bool)
    mask[1, 10:] = False
    neighbours, valid = knn_graph(positions, mask, 3)
    for b in range(2):
        real = mask[b].nonzero().flatten().tolist()
        for i in real:
            dists = {j: (positions[b, i] - positions[b, j]).norm().item() for j in real if j != i}
            expected = sorted(dists, key=dists.get)[:3]
            assert neighbours[b, i][valid[b, i]].tolist() == expected
        assert not valid[b, ~mask[b]].any()
    few, few_valid = knn_graph(positions[:, :3], torch.ones(2, 3, dtype=torch.bool), 8)
    assert few.shape == (2, 3, 2) and few_valid.all()


# --- encoder-level invariances ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "args"), ENCODER_CASES, ids=[c[0] for c in ENCODER_CASES])
def test_padding_invariance(name, args):
    encoder = make_encoder(args)
    h, mask, positions = token_batch()
    g = torch.Generator().manual_seed(9)
    extra = 13  # appended padded junk tokens
    h_pad = torch.cat([h, 5.0 * torch.randn(3, extra, D_MODEL, generator=g)], 1)
    pos_pad = torch.cat([positions, torch.rand(3, extra, 2, generator=g)], 1)
    mask_pad = torch.cat([mask, torch.zeros(3, extra, dtype=torch.bool)], 1)
    with torch.no_grad():
        out = encoder(h, mask, positions)
        out_pad = encoder(h_pad, mask_pad, pos_pad)
    assert out.shape == h.shape and torch.isfinite(out_pad).all()
    torch.testing.assert_close(out_pad[:, : h.shape[1]][mask], out[mask], rtol=0, atol=1e-5)
    assert (out_pad[~mask_pad] == 0).all()


@pytest.mark.parametrize(("name", "args"), ENCODER_CASES, ids=[c[0] for c in ENCODER_CASES])
def test_permutation_equivariance(name, args):
    encoder = make_encoder(args, order="hilbert")
    h, mask, positions = token_batch()
    perm = torch.randperm(h.shape[1], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        out = encoder(h, mask, positions)
        out_perm = encoder(h[:, perm], mask[:, perm], positions[:, perm])
    torch.testing.assert_close(out_perm, out[:, perm], rtol=0, atol=1e-5)


@pytest.mark.parametrize(("name", "args"), ENCODER_CASES, ids=[c[0] for c in ENCODER_CASES])
def test_gradients_and_empty_sets(name, args):
    encoder = make_encoder(args).train()
    h, mask, positions = token_batch(length=11)
    mask[0] = False  # a set with no real token must not produce NaN anywhere
    h.requires_grad_()
    out = encoder(h, mask, positions)
    assert torch.isfinite(out).all() and (out[0] == 0).all()
    out.pow(2).sum().backward()
    assert torch.isfinite(h.grad).all() and h.grad[1:].abs().sum() > 0
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in encoder.parameters())


def test_hybrid_layout_and_variable_length():
    encoder = make_encoder({"encoder": "mait"}, n_layers=10, attention_ratio=0.7)
    assert encoder.layout == layer_layout(10, 0.7)
    with torch.no_grad():
        for length in (1, 7, 40):
            h, mask, positions = token_batch(batch=3, length=length)
            assert encoder(h, mask, positions).shape == (3, length, D_MODEL)


def test_same_seed_same_encoder():
    h, mask, positions = token_batch()
    with torch.no_grad():
        outs = [make_encoder({"encoder": "performer"})(h, mask, positions) for _ in range(2)]
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)
