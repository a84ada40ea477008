"""Token encoders behind one interface: MAIT (attention + Mamba-2 hybrid) and the Table II / Table V baselines.

``build_encoder(encoder, ...)`` returns a ``TokenEncoder``: it sorts the tokens into scan order (``ordering``),
runs its layers on the sorted sequence with padded tokens last, and returns the outputs in the original token
order with zeros on padded tokens. Attention, MLP and graph layers are permutation-equivariant, so sorting once
for the whole stack is the same as sorting around every Mamba layer.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from armait_policies.attention import RMS_EPS, TokenContext, attention_layer, masked_fill_padding
from armait_policies.efficient_attention import linformer_layer, performer_layer
from armait_policies.graph_encoders import PointerLSTMEncoder, gnn_layer, knn_graph
from armait_policies.graph_transformer import atom_layer
from armait_policies.mamba2 import mamba_layer
from armait_policies.ordering import ORDERS, scan_order

ENCODERS = ("mait", "transformer", "linformer", "performer", "gnn", "pointer", "atom")

# Keyword arguments accepted by build_encoder for every encoder (each is used by the encoders named in the comment).
ENCODER_KWARGS: dict[str, int | bool | None] = {
    "mlp_ratio": 4,  # all but "pointer": MLP hidden width / d_model
    "seed": 0,  # Hilbert tie-break projection, "random" order, Performer feature draw
    "d_state": 32,  # "mait": SSM state size per head
    "d_conv": 4,  # "mait": causal conv kernel width
    "expand": 2,  # "mait": d_inner / d_model
    "mamba_headdim": 64,  # "mait": channels per SSM head (expand * d_model must be divisible by it)
    "chunk_size": 32,  # "mait": SSD chunk length
    "use_cuda_kernel": None,  # "mait": mamba_ssm's Triton scan for CUDA tensors (None: when it imports)
    "linformer_k": 64,  # "linformer": projected length k
    "max_tokens": 2048,  # "linformer": longest sequence the projection covers
    "performer_features": None,  # "performer": random features m per head (None: int(d_head * ln d_head))
    "knn": 8,  # "gnn", "atom": neighbours per token
}


def layer_layout(n_layers: int, attention_ratio: float) -> list[str]:
    """Which MAIT layers are attention and which Mamba.

    ``round(attention_ratio * n_layers)`` layers (halves round up) are attention, spread evenly Bresenham-style:
    layer ``i`` (0-based) is attention iff ``floor((i + 1) * n_attn / n_layers) > floor(i * n_attn / n_layers)``.
    With at least one attention layer the stack ends with attention, so the final token states carry global
    context; a causal Mamba layer alone only sees earlier tokens in the scan. Examples: 10 at 0.7 ->
    M A A M A A M A A A; 10 at 0.3 -> M M M A M M A M M A.

    :param n_layers: total number of layers (>= 1)
    :param attention_ratio: fraction of attention layers in [0, 1]
    :return: list of ``"attention"`` / ``"mamba"``
    """
    if isinstance(n_layers, bool) or not isinstance(n_layers, int) or n_layers < 1:
        raise ValueError(f"n_layers must be an integer >= 1, got {n_layers!r}")
    if not isinstance(attention_ratio, (int, float)) or not 0.0 <= attention_ratio <= 1.0:
        raise ValueError(f"attention_ratio must be in [0, 1], got {attention_ratio!r}")
    # The epsilon keeps products such as 15 * 0.3 = 4.4999999999999991 on the intended side of the half.
    n_attn = math.floor(attention_ratio * n_layers + 0.5 + 1e-9)
    return ["attention" if (i + 1) * n_attn // n_layers > i * n_attn // n_layers else "mamba" for i in range(n_layers)]


def describe_layout(n_layers: int, attention_ratio: float) -> str:
    """The layer mix in plain words, saying so when a MAIT stack has no Mamba layer (or no attention layer).

    >>> describe_layout(6, 1.0)
    'attention-only configuration (6 attention layers, no Mamba layer)'
    >>> describe_layout(6, 0.33)
    'hybrid configuration (2 attention and 4 Mamba layers)'
    """
    layout = layer_layout(n_layers, attention_ratio)
    n_attention = layout.count("attention")
    if n_attention == len(layout):
        return f"attention-only configuration ({n_attention} attention layers, no Mamba layer)"
    if n_attention == 0:
        return f"Mamba-only configuration ({len(layout)} Mamba layers, no attention layer)"
    return f"hybrid configuration ({n_attention} attention and {len(layout) - n_attention} Mamba layers)"


class TokenEncoder(nn.Module):
    """A stack of token layers run in scan order.

    :param layers: modules called as ``layer(x, ctx)`` on the sorted sequence
    :param layout: the layer kinds, for inspection
    :param d_model: token width
    :param order: scan order, one of ``ordering.ORDERS``
    :param seed: seeds the Hilbert tie-break projection and the ``"random"`` order draws
    :param knn: neighbours per token of the graph built from the positions (None: no graph)
    """

    def __init__(
        self,
        layers: list[nn.Module],
        layout: list[str],
        d_model: int,
        order: str = "hilbert",
        seed: int = 0,
        knn: int | None = None,
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(layers)
        self.layout = list(layout)
        self.d_model, self.order, self.seed, self.knn = d_model, order, seed, knn
        self.final_norm = nn.RMSNorm(d_model, eps=RMS_EPS)
        tie = torch.randn(d_model, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        self.register_buffer("tie_projection", tie.float(), persistent=False)
        self._random_calls = 0  # "random" order: call k draws from a generator seeded by (seed, k)

    def _random_generator(self) -> torch.Generator:
        self._random_calls += 1
        return torch.Generator().manual_seed(self.seed * 1_000_003 + self._random_calls)

    def forward(self, h: Tensor, pad_mask: Tensor, positions: Tensor) -> Tensor:
        """Encode a batch of token sets.

        :param h: (B, L, d_model) embedded tokens
        :param pad_mask: (B, L) bool, True for a real token
        :param positions: (B, L, 2) positions in [0, 1] (they define the scan order and the graph)
        :return: (B, L, d_model) in the original token order, zero on padded tokens
        """
        if h.dim() != 3 or h.shape[-1] != self.d_model:
            raise ValueError(f"h must have shape (B, L, {self.d_model}), got {tuple(h.shape)}")
        if tuple(pad_mask.shape) != tuple(h.shape[:2]):
            raise ValueError(f"pad_mask must have shape {tuple(h.shape[:2])}, got {tuple(pad_mask.shape)}")
        if tuple(positions.shape) != (*h.shape[:2], 2):
            raise ValueError(f"positions must have shape {(*h.shape[:2], 2)}, got {tuple(positions.shape)}")
        mask = pad_mask if pad_mask.dtype == torch.bool else pad_mask != 0
        generator = self._random_generator() if self.order == "random" else None
        perm = scan_order(
            positions, mask, self.order, features=h, tie_projection=self.tie_projection, generator=generator
        )
        x = masked_fill_padding(h.gather(1, perm.unsqueeze(-1).expand_as(h)), mask.gather(1, perm))
        ctx = TokenContext(
            mask=mask.gather(1, perm), positions=positions.gather(1, perm.unsqueeze(-1).expand(-1, -1, 2))
        )
        if self.knn is not None:
            ctx.neighbours, ctx.neighbour_mask = knn_graph(ctx.positions, ctx.mask, self.knn)
        for layer in self.layers:
            x = layer(x, ctx)
        x = masked_fill_padding(self.final_norm(x), ctx.mask)
        return torch.zeros_like(x).scatter(1, perm.unsqueeze(-1).expand_as(x), x)


def _check_int(name: str, value: object, minimum: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _encoder_options(encoder_kwargs: dict) -> dict:
    unknown = sorted(set(encoder_kwargs) - set(ENCODER_KWARGS))
    if unknown:
        raise ValueError(f"unknown encoder_kwargs {unknown}; accepted: {sorted(ENCODER_KWARGS)}")
    options = {**ENCODER_KWARGS, **encoder_kwargs}
    ints = (
        "mlp_ratio",
        "d_state",
        "d_conv",
        "expand",
        "mamba_headdim",
        "chunk_size",
        "linformer_k",
        "max_tokens",
        "knn",
    )
    for name in ints:
        _check_int(name, options[name])
    _check_int("seed", options["seed"], minimum=0)
    if options["performer_features"] is not None:
        _check_int("performer_features", options["performer_features"])
    if options["use_cuda_kernel"] is not None and not isinstance(options["use_cuda_kernel"], bool):
        raise ValueError(f"use_cuda_kernel must be None or a bool, got {options['use_cuda_kernel']!r}")
    return options


def build_encoder(
    encoder: str = "mait",
    *,
    d_model: int = 128,
    n_heads: int = 8,
    n_layers: int = 6,
    attention_ratio: float = 0.5,
    order: str = "hilbert",
    bidirectional: bool = False,
    **encoder_kwargs: int | bool | None,
) -> TokenEncoder:
    """Build a token encoder.

    :param encoder: one of ``ENCODERS``
    :param d_model: token width (divisible by ``n_heads``)
    :param n_heads: attention heads (the Mamba layers have ``expand * d_model / mamba_headdim`` SSM heads)
    :param n_layers: number of layers (for ``"pointer"``: stacked LSTM layers)
    :param attention_ratio: ``"mait"`` only: fraction of attention layers (``layer_layout``); 0 is pure Mamba,
        1 is a pure Transformer
    :param order: scan order of the tokens, one of ``"hilbert"``, ``"none"``, ``"random"``
    :param bidirectional: ``"mait"``: each Mamba layer also scans the reversed sequence (outputs summed);
        ``"pointer"``: bidirectional LSTM; ignored by the other encoders
    :param encoder_kwargs: options from ``ENCODER_KWARGS`` (any encoder accepts them all; each uses its own)
    :return: the encoder
    """
    if encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {ENCODERS}, got {encoder!r}")
    _check_int("d_model", d_model)
    _check_int("n_heads", n_heads)
    if d_model % n_heads:
        raise ValueError(f"d_model ({d_model}) must be divisible by n_heads ({n_heads})")
    layout = layer_layout(n_layers, attention_ratio if encoder == "mait" else 1.0)
    if encoder != "mait":
        layer_layout(n_layers, attention_ratio)  # ignored by the other encoders, but still validated
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    if not isinstance(bidirectional, bool):
        raise ValueError(f"bidirectional must be a bool, got {bidirectional!r}")
    opts = _encoder_options(encoder_kwargs)
    mlp_ratio = opts["mlp_ratio"]

    if encoder == "pointer":
        if bidirectional and d_model % 2:
            raise ValueError(f"a bidirectional pointer encoder needs an even d_model, got {d_model}")
        layers: list[nn.Module] = [PointerLSTMEncoder(d_model, n_layers, bidirectional)]
        return TokenEncoder(layers, ["lstm"] * n_layers, d_model, order, opts["seed"])
    if encoder == "gnn":
        layers = [gnn_layer(d_model, mlp_ratio) for _ in range(n_layers)]
        return TokenEncoder(layers, ["gnn"] * n_layers, d_model, order, opts["seed"], knn=opts["knn"])
    if encoder == "atom":
        layers = [atom_layer(d_model, n_heads, mlp_ratio) for _ in range(n_layers)]
        return TokenEncoder(layers, ["atom"] * n_layers, d_model, order, opts["seed"], knn=opts["knn"])
    if encoder == "linformer":
        layers = [
            linformer_layer(d_model, n_heads, opts["linformer_k"], opts["max_tokens"], mlp_ratio)
            for _ in range(n_layers)
        ]
        return TokenEncoder(layers, ["linformer"] * n_layers, d_model, order, opts["seed"])
    if encoder == "performer":
        generator = torch.Generator().manual_seed(opts["seed"])  # one seeded draw of random features per layer
        layers = [
            performer_layer(d_model, n_heads, opts["performer_features"], generator, mlp_ratio) for _ in range(n_layers)
        ]
        return TokenEncoder(layers, ["performer"] * n_layers, d_model, order, opts["seed"])

    def make(kind: str) -> nn.Module:
        if kind == "attention":
            return attention_layer(d_model, n_heads, mlp_ratio)
        return mamba_layer(
            d_model,
            bidirectional=bidirectional,
            mlp_ratio=mlp_ratio,
            d_state=opts["d_state"],
            d_conv=opts["d_conv"],
            expand=opts["expand"],
            headdim=opts["mamba_headdim"],
            chunk_size=opts["chunk_size"],
            use_cuda_kernel=opts["use_cuda_kernel"],
        )

    return TokenEncoder([make(kind) for kind in layout], layout, d_model, order, opts["seed"])
