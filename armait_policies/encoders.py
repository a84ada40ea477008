"""Token encoders behind one interface: MAIT (attention + Mamba-2 hybrid) and the Table II / Table V baselines.

``build_encoder(encoder, ...)`` returns a ``TokenEncoder``: it sorts the tokens into scan order (``ordering``),
runs its layers on the sorted sequence with padded tokens last, and returns the outputs in the original token
order with zeros on padded tokens. Attention, MLP and graph layers are permutation-equivariant, so sorting once
for the whole stack is the same as sorting around every Mamba layer.

The encoders are a registry keyed by name (:func:`register_encoder`): each builder declares the dataclass of the
``encoder_kwargs`` it takes (:class:`MaitOptions`, :class:`GraphOptions`, ...), so an option that does not apply to
the chosen encoder is refused by name rather than ignored. ``MaitPolicy``'s ``encoder`` and rag's design spec accept
every registered name (docs/extending.md walks through adding one).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

import torch
from torch import Tensor, nn

from armait_policies.attention import RMS_EPS, TokenContext, attention_layer, masked_fill_padding
from armait_policies.efficient_attention import linformer_layer, performer_layer
from armait_policies.graph_encoders import PointerLSTMEncoder, gnn_layer, knn_graph
from armait_policies.graph_transformer import atom_layer
from armait_policies.mamba2 import mamba_layer
from armait_policies.ordering import ORDERS, scan_order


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
    return _describe(layer_layout(n_layers, attention_ratio))


def _describe(layout: list[str]) -> str:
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

    def describe(self) -> str:
        """The layer mix in plain words (:func:`describe_layout`'s); for a stack of other layers, their kind."""
        if set(self.layout) <= {"attention", "mamba"}:
            return _describe(self.layout)
        return f"{self.layout[0]} configuration ({len(self.layout)} {self.layout[0]} layers)"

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


#: Field metadata keys: an integer option's least value; an option that is None or a bool.
_LEAST, _FLAG = "least", "flag"


def count_option(default: int | None, least: int = 1) -> Any:
    """A dataclass field for an integer option, checked by :class:`EncoderOptions`.

    :param default: its default (``None`` is then also allowed)
    :param least: its least value
    """
    return field(default=default, metadata={_LEAST: least})


def flag_option() -> Any:
    """An option that is ``None`` (the default, decided at build time) or a bool."""
    return field(default=None, metadata={_FLAG: True})


@dataclass(frozen=True)
class EncoderOptions:
    """The ``encoder_kwargs`` every encoder takes; each encoder's builder declares its own subclass. Fields made by
    :func:`count_option` and :func:`flag_option` are checked here; a subclass checks its other fields in its own
    ``__post_init__``.

    :param seed: seeds the Hilbert tie-break projection and the ``"random"`` order draws (and the Performer's
        random features)
    """

    seed: int = count_option(0, least=0)

    def __post_init__(self) -> None:
        for option in fields(self):
            value = getattr(self, option.name)
            if _LEAST in option.metadata:
                if value is None and option.default is None:
                    continue
                _check_int(option.name, value, option.metadata[_LEAST])
            elif _FLAG in option.metadata and value is not None and not isinstance(value, bool):
                raise ValueError(f"{option.name} must be None or a bool, got {value!r}")


@dataclass(frozen=True)
class LayerOptions(EncoderOptions):
    """Options of the encoders built of token layers with an MLP.

    :param mlp_ratio: MLP hidden width / d_model
    """

    mlp_ratio: int = count_option(4)


@dataclass(frozen=True)
class MaitOptions(LayerOptions):
    """Options of ``"mait"``'s Mamba-2 layers.

    :param d_state: SSM state size per head
    :param d_conv: causal conv kernel width
    :param expand: d_inner / d_model
    :param mamba_headdim: channels per SSM head (expand * d_model must be divisible by it)
    :param chunk_size: SSD chunk length
    :param use_cuda_kernel: mamba_ssm's Triton scan for CUDA tensors (None: when it imports)
    """

    d_state: int = count_option(32)
    d_conv: int = count_option(4)
    expand: int = count_option(2)
    mamba_headdim: int = count_option(64)
    chunk_size: int = count_option(32)
    use_cuda_kernel: bool | None = flag_option()


@dataclass(frozen=True)
class LinformerOptions(LayerOptions):
    """Options of ``"linformer"``.

    :param linformer_k: projected length k
    :param max_tokens: longest sequence the projection covers
    """

    linformer_k: int = count_option(64)
    max_tokens: int = count_option(2048)


@dataclass(frozen=True)
class PerformerOptions(LayerOptions):
    """Options of ``"performer"``.

    :param performer_features: random features m per head (None: int(d_head * ln d_head))
    """

    performer_features: int | None = count_option(None)


@dataclass(frozen=True)
class GraphOptions(LayerOptions):
    """Options of the encoders over a k-nearest-neighbour graph (``"gnn"``, ``"atom"``).

    :param knn: neighbours per token
    """

    knn: int = count_option(8)


@dataclass(frozen=True)
class EncoderShape:
    """The size and scan of a token encoder, shared by every encoder (the arguments of :func:`build_encoder`).

    :param d_model: token width
    :param n_heads: attention heads
    :param n_layers: number of layers
    :param attention_ratio: ``"mait"``'s fraction of attention layers
    :param order: scan order of the tokens
    :param bidirectional: ``"mait"``: Mamba layers also scan the reversed sequence; ``"pointer"``: bidirectional LSTM
    """

    d_model: int
    n_heads: int
    n_layers: int
    attention_ratio: float
    order: str
    bidirectional: bool


Builder = Callable[[EncoderShape, Any], TokenEncoder]


@dataclass(frozen=True)
class EncoderEntry:
    """A registered encoder: its options class and its builder.

    :param options: the dataclass of the ``encoder_kwargs`` it takes
    :param build: makes the encoder from the shape and the options
    """

    options: type[EncoderOptions]
    build: Builder


_REGISTRY: dict[str, EncoderEntry] = {}


def register_encoder(name: str, options: type[EncoderOptions]) -> Callable[[Builder], Builder]:
    """Register a builder under ``name`` (a decorator): ``build_encoder(name, ...)``, ``MaitPolicy``'s ``encoder``
    and rag's design spec then accept it.

    :param name: the encoder's name
    :param options: the dataclass (a subclass of :class:`EncoderOptions`) of the ``encoder_kwargs`` it takes
    :raises ValueError: for a name already registered or options that are not an :class:`EncoderOptions` subclass
    """
    if name in _REGISTRY:
        raise ValueError(f"encoder {name!r} is already registered")
    if not (isinstance(options, type) and issubclass(options, EncoderOptions) and is_dataclass(options)):
        raise ValueError(f"options of encoder {name!r} must be an EncoderOptions dataclass, got {options!r}")

    def register(build: Builder) -> Builder:
        _REGISTRY[name] = EncoderEntry(options, build)
        return build

    return register


def encoder_names() -> tuple[str, ...]:
    """The registered encoders, in registration order (the built-ins first)."""
    return tuple(_REGISTRY)


def _entry(encoder: str) -> EncoderEntry:
    if encoder not in _REGISTRY:
        raise ValueError(f"encoder must be one of {encoder_names()}, got {encoder!r}")
    return _REGISTRY[encoder]


def encoder_options(encoder: str, encoder_kwargs: Mapping[str, Any]) -> EncoderOptions:
    """The validated options of ``encoder``.

    :param encoder: a registered encoder
    :param encoder_kwargs: its options by name
    :raises ValueError: naming the encoder and every option it does not take, or the option whose value is wrong
    """
    entry = _entry(encoder)
    accepted = {option.name for option in fields(entry.options)}
    wrong = sorted(set(encoder_kwargs) - accepted)
    if wrong:
        raise ValueError(
            f"encoder_kwargs {wrong} do not apply to encoder {encoder!r} (its {entry.options.__name__} takes "
            f"{sorted(accepted)})"
        )
    return entry.options(**encoder_kwargs)


def applicable_options(encoder: str, encoder_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The options of ``encoder_kwargs`` that ``encoder`` takes, for settings shared by encoders of several kinds
    (the smoke budget's small Mamba layers, given to every method of a comparison).

    :param encoder: a registered encoder
    :param encoder_kwargs: options by name
    """
    accepted = {option.name for option in fields(_entry(encoder).options)}
    return {name: value for name, value in encoder_kwargs.items() if name in accepted}


@register_encoder("mait", MaitOptions)
def _mait(shape: EncoderShape, options: MaitOptions) -> TokenEncoder:
    layout = layer_layout(shape.n_layers, shape.attention_ratio)

    def make(kind: str) -> nn.Module:
        if kind == "attention":
            return attention_layer(shape.d_model, shape.n_heads, options.mlp_ratio)
        return mamba_layer(
            shape.d_model,
            bidirectional=shape.bidirectional,
            mlp_ratio=options.mlp_ratio,
            d_state=options.d_state,
            d_conv=options.d_conv,
            expand=options.expand,
            headdim=options.mamba_headdim,
            chunk_size=options.chunk_size,
            use_cuda_kernel=options.use_cuda_kernel,
        )

    return TokenEncoder([make(kind) for kind in layout], layout, shape.d_model, shape.order, options.seed)


@register_encoder("transformer", LayerOptions)
def _transformer(shape: EncoderShape, options: LayerOptions) -> TokenEncoder:
    layers = [attention_layer(shape.d_model, shape.n_heads, options.mlp_ratio) for _ in range(shape.n_layers)]
    return TokenEncoder(layers, ["attention"] * shape.n_layers, shape.d_model, shape.order, options.seed)


@register_encoder("linformer", LinformerOptions)
def _linformer(shape: EncoderShape, options: LinformerOptions) -> TokenEncoder:
    layers = [
        linformer_layer(shape.d_model, shape.n_heads, options.linformer_k, options.max_tokens, options.mlp_ratio)
        for _ in range(shape.n_layers)
    ]
    return TokenEncoder(layers, ["linformer"] * shape.n_layers, shape.d_model, shape.order, options.seed)


@register_encoder("performer", PerformerOptions)
def _performer(shape: EncoderShape, options: PerformerOptions) -> TokenEncoder:
    generator = torch.Generator().manual_seed(options.seed)  # one seeded draw of random features per layer
    layers = [
        performer_layer(shape.d_model, shape.n_heads, options.performer_features, generator, options.mlp_ratio)
        for _ in range(shape.n_layers)
    ]
    return TokenEncoder(layers, ["performer"] * shape.n_layers, shape.d_model, shape.order, options.seed)


@register_encoder("gnn", GraphOptions)
def _gnn(shape: EncoderShape, options: GraphOptions) -> TokenEncoder:
    layers = [gnn_layer(shape.d_model, options.mlp_ratio) for _ in range(shape.n_layers)]
    return TokenEncoder(layers, ["gnn"] * shape.n_layers, shape.d_model, shape.order, options.seed, knn=options.knn)


@register_encoder("pointer", EncoderOptions)
def _pointer(shape: EncoderShape, options: EncoderOptions) -> TokenEncoder:
    if shape.bidirectional and shape.d_model % 2:
        raise ValueError(f"a bidirectional pointer encoder needs an even d_model, got {shape.d_model}")
    layers: list[nn.Module] = [PointerLSTMEncoder(shape.d_model, shape.n_layers, shape.bidirectional)]
    return TokenEncoder(layers, ["lstm"] * shape.n_layers, shape.d_model, shape.order, options.seed)


@register_encoder("atom", GraphOptions)
def _atom(shape: EncoderShape, options: GraphOptions) -> TokenEncoder:
    layers = [atom_layer(shape.d_model, shape.n_heads, options.mlp_ratio) for _ in range(shape.n_layers)]
    return TokenEncoder(layers, ["atom"] * shape.n_layers, shape.d_model, shape.order, options.seed, knn=options.knn)


#: The built-in encoders (:func:`encoder_names` also lists those registered later).
ENCODERS = encoder_names()


def build_encoder(
    encoder: str = "mait",
    *,
    d_model: int = 128,
    n_heads: int = 8,
    n_layers: int = 6,
    attention_ratio: float = 0.5,
    order: str = "hilbert",
    bidirectional: bool = False,
    **encoder_kwargs: Any,
) -> TokenEncoder:
    """Build a registered token encoder.

    :param encoder: one of :func:`encoder_names`
    :param d_model: token width (divisible by ``n_heads``)
    :param n_heads: attention heads (the Mamba layers have ``expand * d_model / mamba_headdim`` SSM heads)
    :param n_layers: number of layers (for ``"pointer"``: stacked LSTM layers)
    :param attention_ratio: ``"mait"`` only: fraction of attention layers (``layer_layout``); 0 is pure Mamba,
        1 is a pure Transformer; validated for every encoder
    :param order: scan order of the tokens, one of ``"hilbert"``, ``"none"``, ``"random"``
    :param bidirectional: ``"mait"``: each Mamba layer also scans the reversed sequence (outputs summed);
        ``"pointer"``: bidirectional LSTM; the other encoders have no scan direction
    :param encoder_kwargs: the encoder's options, the fields of its options class (:class:`MaitOptions`,
        :class:`LinformerOptions`, ...); one it does not take is refused
    :return: the encoder
    :raises ValueError: naming the argument or option that is wrong, or the options the encoder does not take
    """
    entry = _entry(encoder)
    _check_int("d_model", d_model)
    _check_int("n_heads", n_heads)
    if d_model % n_heads:
        raise ValueError(f"d_model ({d_model}) must be divisible by n_heads ({n_heads})")
    layer_layout(n_layers, attention_ratio)
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    if not isinstance(bidirectional, bool):
        raise ValueError(f"bidirectional must be a bool, got {bidirectional!r}")
    options = encoder_options(encoder, encoder_kwargs)
    return entry.build(EncoderShape(d_model, n_heads, n_layers, attention_ratio, order, bidirectional), options)
