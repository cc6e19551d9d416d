"""The FELT tactile generator G_φ: pad-aware query decoder and convolutional readout.

Supplement "FELT Architecture Details" (Tab. "generator architecture"): visual tokens from a frozen
encoder (``feltcli.model.encoder``) are read by two branches, one per finger pad, of 12×32 learnable
queries (:class:`TactileQueries`). Each branch is an independent stack of pre-norm decoder layers
(:class:`DecoderLayer`: self-attention, cross-attention to the visual tokens, MLP); after every
layer a gated bidirectional cross-attention (:class:`PanelExchange`) lets the pads share
information. A convolutional readout shared by both pads (:class:`ConvReadout`: 1×1 projection,
learned side embedding, residual depthwise-separable conv blocks) produces the **latent tactile
features** (12×32×C per pad) and two 1×1 heads (:class:`TactileHeads`) predict a contact logit
and a nonnegative intensity per cell, assembled into the stored 12×64 layout (left | right).

Decisions the paper leaves open (documented in ``docs/train.md``):

* **Predicted tactile image.** The paper's heads predict contact and the "conditional pressure
  intensity" (intensity given contact). ``pressure_readout="expected"`` (the default) gives
  ``pressure = σ(logit) · intensity``, the cell's expected pressure; ``"gated"`` gives
  ``intensity · 1[σ(logit) ≥ contact_threshold]`` (exact zeros off contact). The focal loss (α 0.75,
  γ 2), the Dice term and the logit penalty bias σ(logit) upwards, so ``felt train`` calibrates the
  readout on validation and the checkpoint carries it (docs/train.md). The losses train the raw
  heads either way.
* **Nonnegative intensity** is ``softplus(x, β=10) = log(1 + e^{10x}) / 10`` of the head's output:
  smooth and never exactly zero, so a background cell still gets a gradient. Tactile values lie in
  [0, 1] and are mostly near 0; with the plain β = 1 softplus a near-zero output needs a
  pre-activation around −4, where the slope is σ(−4) ≈ 0.02, and in our tests the intensity head
  then never learned any spatial structure (it fit a constant); β = 10 puts the soft knee at the
  tactile scale.
* **Exchange gates** are per-channel scales on the exchange's residual update initialised at
  ``1e-3`` (LayerScale-like): "near zero" so the branches start independent, but not zero, so
  the attention receives a gradient from the first step (Adam's update is invariant to the
  gradient's scale, so the small gate does not slow the attention down).
* **Cross-attention position bias** (``position_bias``, not in the paper; the ``tiny`` preset
  turns it on, the ``paper`` preset keeps it off). Each cross-attention adds a learned bias
  ``position_bias_scale · B[head, query, token]`` (B starts at 0, so the model starts as the
  paper's) to its logits: a direct, linear path by which a tactile cell learns which image tokens
  to read. Learned-query decoders converge slowly (DETR) because the attention starts uniform
  and must grow a position match through the product of the query and key projections; on the
  example dataset the tiny model with the bias beats the all-zeros MAE on its validation split,
  without it it never did (docs/train.md). The scale is a learning-rate multiplier in disguise:
  Adam moves each entry of B by about the learning rate per step, so with lr 1e-3 a logit
  difference of 3 takes ~100 steps at scale 30 and ~3,000 at scale 1. ``num_tokens`` (the
  encoder's patch count) sizes B; ``build_model`` and the run config keep it equal to the encoder's.
* **Dense query initialisation** (``dense_query_init``, ``dense_query_scale``; not in the paper, on in
  the ``tiny`` preset): each branch's queries start as the paper's learned queries plus
  ``scale · W · tokens`` (:class:`DenseQueryInit`, W of cells × tokens, starting at 0), the
  "queries initialised from the encoder's output" of the DETR family (Efficient DETR, two-stage
  Deformable DETR). It gives every cell a direct linear path to the image, the dense head that
  makes a plain CNN fit in a few hundred steps, which the decoder layers then refine. As for the
  position bias, the scale is a learning-rate multiplier (10 in the tiny preset; 1 learned no
  faster than without, docs/train.md).
* **Weight initialisation** (``weight_init``): ``"trunc_normal"`` (std 0.02, the paper preset: ViT /
  DETR practice at width ~768, a per-layer gain of 0.02·√768 ≈ 0.55) or ``"xavier"`` (Glorot-uniform,
  gain ≈ 1 at any width; the tiny preset, whose width-32 layers would start with a gain of 0.11
  under std 0.02). With ``"xavier"`` the intensity head starts at zero, so every cell starts at
  softplus(0) = log(2)/10 instead of some in the flat tail.
* The tokens are projected to ``d_model`` only when their width differs (for DINOv2-B/14 and the
  paper's 768-wide decoder they enter unchanged). A final LayerNorm closes each pre-norm decoder
  stack before the readout, as in GPT-style pre-norm transformers.

Ablations (supplement "Architectural Ablations") are switches of :class:`GeneratorConfig`:

* ``no-panel-exchange``: the exchange modules are removed; everything else is unchanged.
* ``single-decoder``: one decoder over 24×32 queries (left pad rows 0–11, right rows 12–23, the
  paper's canonical 24×32 grid), no exchange, no conv readout, no side embedding; the readout is
  the same pointwise MLP as ``no-conv-head``. ``latent`` is its hidden layer, regrouped per pad.
* ``no-conv-head``: the conv readout is replaced by pointwise MLP heads (LayerNorm → Linear to C →
  GELU, then the two linear heads), shared by both pads; ``latent`` is that hidden layer, the
  features before the heads' last layer.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from feltcli.base.errors import ConfigError
from feltcli.base.renamed_names import renamed_getattr
from feltcli.base.settings import field_names, reject_unknown
from feltcli.model.encoder import DinoV2Encoder, Encoder, EncoderConfig, build_encoder

Ablation = Literal["none", "no-panel-exchange", "single-decoder", "no-conv-head"]
ABLATIONS: tuple[str, ...] = ("none", "no-panel-exchange", "single-decoder", "no-conv-head")
PRESSURE_READOUTS: tuple[str, ...] = ("expected", "gated")
WEIGHT_INITS: tuple[str, ...] = ("trunc_normal", "xavier")

PAD_ROWS = 12
PAD_COLS = 32
N_PADS = 2
CONTACT_PRIOR = 0.01
"""Initial contact probability of every cell: the contact head's bias starts at logit(0.01), the
focal-loss prior initialisation of Lin et al. (RetinaNet), which the paper's focal loss cites."""


@dataclass(frozen=True)
class GeneratorConfig:
    """Generator hyper-parameters; defaults are the supplement's Tab. "generator architecture"."""

    token_dim: int = 768  # width of the visual tokens (DINOv2-B/14: 768)
    d_model: int = 768  # "hidden dim 768"
    num_heads: int = 8  # "8 heads"
    num_layers: int = 2  # "2 pre-norm decoder layers"
    mlp_ratio: float = 4.0
    panel_rows: int = PAD_ROWS  # 12×32 queries per pad = the sensor grid
    panel_cols: int = PAD_COLS
    readout_channels: int = 256  # "1×1 projection to 256 channels"; the latent's C
    conv_blocks: int = 3  # "3 residual depthwise-separable conv blocks"
    conv_kernel: int = 3
    exchange_gate_init: float = 1e-3  # "gates initialised near zero"
    num_tokens: int = 256  # visual tokens per frame (DINOv2-B/14 at 224²: 16×16); set from the encoder
    position_bias: bool = False  # not in the paper: a learned query×token bias on the cross-attention
    position_bias_scale: float = 30.0  # the bias is scale · B with B starting at 0 (module docstring)
    dense_query_init: bool = False  # not in the paper: queries start with a dense map of the tokens
    dense_query_scale: float = 1.0  # the map is scale · W with W starting at 0 (a learning-rate multiplier)
    weight_init: str = "trunc_normal"  # Linear/Conv weights: "trunc_normal" (std 0.02) or "xavier"
    intensity_softplus_beta: float = 10.0  # sharpness of the nonnegative intensity (module docstring)
    pressure_readout: str = "expected"  # "expected": σ(logit)·intensity; "gated": intensity if σ ≥ threshold
    contact_threshold: float = 0.5  # the "gated" readout's σ(logit) threshold; felt train calibrates it
    dropout: float = 0.0
    ablation: str = "none"

    def __post_init__(self) -> None:
        if self.ablation not in ABLATIONS:
            raise ConfigError(
                f"unknown ablation {self.ablation!r}", hint=f"choose one of {', '.join(ABLATIONS)}"
            )
        if self.pressure_readout not in PRESSURE_READOUTS:
            raise ConfigError(
                f"unknown pressure_readout {self.pressure_readout!r}",
                hint=f"choose one of {', '.join(PRESSURE_READOUTS)}",
            )
        if self.weight_init not in WEIGHT_INITS:
            raise ConfigError(
                f"unknown weight_init {self.weight_init!r}", hint=f"choose one of {', '.join(WEIGHT_INITS)}"
            )
        if not 0 < self.contact_threshold < 1:
            raise ConfigError(f"contact_threshold must be in (0, 1) (got {self.contact_threshold})")
        if self.d_model % self.num_heads:
            raise ConfigError(f"d_model {self.d_model} is not divisible by num_heads {self.num_heads}")
        if self.conv_kernel % 2 == 0:
            raise ConfigError(f"conv_kernel must be odd (got {self.conv_kernel}) so the grid keeps its size")
        for name in (
            "token_dim",
            "d_model",
            "num_heads",
            "num_layers",
            "readout_channels",
            "panel_rows",
            "panel_cols",
            "num_tokens",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"generator {name} must be at least 1 (got {getattr(self, name)})")
        if self.intensity_softplus_beta <= 0:
            raise ConfigError(
                f"intensity_softplus_beta must be positive (got {self.intensity_softplus_beta})"
            )
        if self.dense_query_scale <= 0:
            raise ConfigError(f"dense_query_scale must be positive (got {self.dense_query_scale})")
        if self.position_bias_scale <= 0:
            raise ConfigError(f"position_bias_scale must be positive (got {self.position_bias_scale})")
        if self.conv_blocks < 0:
            raise ConfigError(f"generator conv_blocks must be >= 0 (got {self.conv_blocks})")

    @classmethod
    def paper(cls) -> GeneratorConfig:
        return cls()

    @classmethod
    def tiny(cls, token_dim: int = 128, num_tokens: int = 64) -> GeneratorConfig:
        """The CPU preset: the paper's decoder at d_model 32 (2 heads, one decoder layer and its panel
        exchange, 32 readout channels, 2 conv blocks), plus three settings the paper does not have
        (module docstring): the cross-attention position bias, the dense query initialisation (at
        scale 10) and Glorot (Xavier) weights. docs/train.md measures each choice."""
        return cls(
            token_dim=token_dim,
            d_model=32,
            num_heads=2,
            num_layers=1,
            readout_channels=32,
            conv_blocks=2,
            num_tokens=num_tokens,
            position_bias=True,
            dense_query_init=True,
            dense_query_scale=10.0,
            weight_init="xavier",
        )

    def fitted_to(self, encoder: EncoderConfig) -> GeneratorConfig:
        """This config reading ``encoder``'s tokens: its token width and token count."""
        if (self.token_dim, self.num_tokens) == (encoder.embed_dim, encoder.num_patches):
            return self
        return replace(self, token_dim=encoder.embed_dim, num_tokens=encoder.num_patches)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> GeneratorConfig:
        reject_unknown(values, field_names(cls), what="generator settings")
        return cls(**values)


@dataclass
class GeneratorOutput:
    """What the generator predicts for a batch of B frames (tactile maps in the stored 12×64 layout)."""

    contact_logits: Tensor  # (B, 12, 64)
    intensity: Tensor  # (B, 12, 64), >= 0 (softplus)
    pressure: Tensor  # (B, 12, 64): the predicted tactile image (see predicted_pressure)
    latent: Tensor | None  # (B, 2, 12, 32, C) per-pad features before the heads, channels last


def predicted_pressure(
    contact_logits: Tensor, intensity: Tensor, readout: str = "expected", threshold: float = 0.5
) -> Tensor:
    """The predicted tactile image from the two heads.

    ``"expected"``: ``σ(ℓ) · intensity``, P(contact) times the pressure given contact.
    ``"gated"``: the intensity where contact is predicted (σ(ℓ) ≥ ``threshold``), else 0.
    """
    if readout == "expected":
        return torch.sigmoid(contact_logits) * intensity
    if readout == "gated":
        return torch.where(torch.sigmoid(contact_logits) >= threshold, intensity, torch.zeros_like(intensity))
    raise ValueError(f"unknown pressure readout {readout!r}; choose one of {', '.join(PRESSURE_READOUTS)}")


def pads_to_image(pads: Tensor) -> Tensor:
    """(B, 2, H, W, ...) left/right pads → (B, H, 2W, ...) stored layout (left columns first)."""
    return torch.cat([pads[:, 0], pads[:, 1]], dim=2)


class Attention(nn.Module):
    """Multi-head attention of ``x`` to ``context`` (self-attention when they are the same tensor).

    With ``bias_shape = (n_q, n_kv)`` every head adds a learned ``bias_scale · B[q, kv]`` (B starts
    at 0) to its attention logits: the cross-attention position bias of the tiny preset.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        dropout: float = 0.0,
        bias_shape: tuple[int, int] | None = None,
        bias_scale: float = 1.0,
    ):
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.dropout = dropout
        self.position_bias: nn.Parameter | None = None
        self.bias_scale = float(bias_scale)
        if bias_shape is not None:
            self.position_bias = nn.Parameter(torch.zeros(num_heads, *bias_shape))

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        batch, n_q, dim = x.shape
        n_kv = context.shape[1]
        head_dim = dim // self.num_heads
        q = self.q(x).view(batch, n_q, self.num_heads, head_dim).transpose(1, 2)
        k, v = self.kv(context).view(batch, n_kv, 2, self.num_heads, head_dim).permute(2, 0, 3, 1, 4)
        bias = None
        if self.position_bias is not None:
            if self.position_bias.shape[1:] != (n_q, n_kv):
                raise ValueError(
                    f"the position bias is for {tuple(self.position_bias.shape[1:])} query×token pairs, "
                    f"got {n_q}×{n_kv} (num_tokens must match the encoder's token count)"
                )
            bias = (self.bias_scale * self.position_bias).to(q.dtype)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=bias, dropout_p=self.dropout if self.training else 0.0
        )
        return self.proj(out.transpose(1, 2).reshape(batch, n_q, dim))


class MLP(nn.Module):
    def __init__(self, dim: int, mlp_ratio: float, dropout: float = 0.0):
        super().__init__()
        hidden = int(round(dim * mlp_ratio))
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.dropout(self.fc2(F.gelu(self.fc1(x))))


def sincos_embedding(positions: Tensor, dim: int) -> Tensor:
    """Sine-cosine codes of 1-D positions (Vaswani et al.): (N,) → (N, dim), sines then cosines."""
    half = dim // 2
    freq = 1.0 / (10000.0 ** (torch.arange(half, dtype=torch.float32) / max(1, half)))
    angles = positions.float()[:, None] * freq[None, :]
    out = torch.zeros(len(positions), dim)
    out[:, :half], out[:, half : 2 * half] = torch.sin(angles), torch.cos(angles)
    return out


def sincos_grid_embedding(grid: int, dim: int) -> Tensor:
    """2-D sine-cosine codes of a grid×grid patch grid, row-major (MAE's fixed 2-D embedding): half the
    channels code the row, half the column."""
    rows = sincos_embedding(torch.arange(grid).repeat_interleave(grid), dim // 2)
    cols = sincos_embedding(torch.arange(grid).repeat(grid), dim - dim // 2)
    return torch.cat([rows, cols], dim=1)


class TactileQueries(nn.Module):
    """rows×cols learnable queries plus factorised row and column positional embeddings.

    The row and column embeddings start as 1-D sine-cosine codes, so neighbouring cells start out
    similar and a position mapping learned on some cells carries over to their neighbours; the
    queries themselves start near zero (trunc-normal 0.02). All three are trained.
    """

    def __init__(self, rows: int, cols: int, dim: int):
        super().__init__()
        self.rows, self.cols = rows, cols
        self.queries = nn.Parameter(torch.empty(rows * cols, dim))
        nn.init.trunc_normal_(self.queries, std=0.02)
        self.row_embed = nn.Parameter(sincos_embedding(torch.arange(rows), dim))
        self.col_embed = nn.Parameter(sincos_embedding(torch.arange(cols), dim))

    def forward(self, batch: int) -> Tensor:
        pos = (self.row_embed[:, None, :] + self.col_embed[None, :, :]).reshape(self.rows * self.cols, -1)
        return (self.queries + pos).unsqueeze(0).expand(batch, -1, -1)


class DecoderLayer(nn.Module):
    """Pre-norm decoder layer: self-attention, cross-attention to the visual tokens, MLP."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        mlp_ratio: float,
        dropout: float = 0.0,
        cross_bias_shape: tuple[int, int] | None = None,
        cross_bias_scale: float = 1.0,
    ):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, num_heads, dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.cross_attn = Attention(dim, num_heads, dropout, cross_bias_shape, cross_bias_scale)
        self.norm3 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, mlp_ratio, dropout)

    def forward(self, queries: Tensor, tokens: Tensor) -> Tensor:
        h = self.norm1(queries)
        queries = queries + self.self_attn(h, h)
        queries = queries + self.cross_attn(self.norm2(queries), tokens)
        return queries + self.mlp(self.norm3(queries))


class PanelExchange(nn.Module):
    """Gated bidirectional cross-attention between the left and right branches.

    Both directions read the states before the update; each adds ``gate · attention`` to its
    branch, with per-channel gates initialised near zero (see the module docstring).
    """

    def __init__(self, dim: int, num_heads: int, gate_init: float, dropout: float = 0.0):
        super().__init__()
        self.norm_left = nn.LayerNorm(dim)
        self.norm_right = nn.LayerNorm(dim)
        self.left_from_right = Attention(dim, num_heads, dropout)
        self.right_from_left = Attention(dim, num_heads, dropout)
        self.gate_left = nn.Parameter(torch.full((dim,), float(gate_init)))
        self.gate_right = nn.Parameter(torch.full((dim,), float(gate_init)))

    def forward(self, left: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
        hl, hr = self.norm_left(left), self.norm_right(right)
        return (
            left + self.gate_left * self.left_from_right(hl, hr),
            right + self.gate_right * self.right_from_left(hr, hl),
        )


class DepthwiseSeparableBlock(nn.Module):
    """Residual block: depthwise k×k conv → GroupNorm → GELU → pointwise 1×1 conv."""

    def __init__(self, channels: int, kernel: int):
        super().__init__()
        self.depthwise = nn.Conv2d(channels, channels, kernel, padding=kernel // 2, groups=channels)
        self.norm = nn.GroupNorm(1, channels)
        self.pointwise = nn.Conv2d(channels, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.pointwise(F.gelu(self.norm(self.depthwise(x))))


class ConvReadout(nn.Module):
    """Shared pad-aware readout: (B, 2, rows·cols, d) decoded queries → (B, 2, rows, cols, C) latent.

    Each pad is its own 12×32 map (zero padding at its border), so no convolution crosses the
    left|right seam; the learned side embedding tells the shared trunk which finger it reads.
    """

    def __init__(self, dim: int, channels: int, n_blocks: int, kernel: int, rows: int, cols: int):
        super().__init__()
        self.rows, self.cols = rows, cols
        self.proj = nn.Conv2d(dim, channels, 1)
        self.side_embed = nn.Parameter(torch.empty(N_PADS, channels))
        nn.init.trunc_normal_(self.side_embed, std=0.02)
        self.blocks = nn.Sequential(*(DepthwiseSeparableBlock(channels, kernel) for _ in range(n_blocks)))

    def forward(self, pads: Tensor) -> Tensor:
        batch, n_pads, _, dim = pads.shape
        x = pads.reshape(batch * n_pads, self.rows, self.cols, dim).permute(0, 3, 1, 2)
        x = self.proj(x) + self.side_embed.repeat(batch, 1)[:, :, None, None]
        x = self.blocks(x)
        return x.permute(0, 2, 3, 1).reshape(batch, n_pads, self.rows, self.cols, -1)


class PointwiseReadout(nn.Module):
    """The ablations' readout: a per-cell MLP hidden layer (LayerNorm → Linear → GELU), no convolution."""

    def __init__(self, dim: int, channels: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fc = nn.Linear(dim, channels)

    def forward(self, cells: Tensor) -> Tensor:
        return F.gelu(self.fc(self.norm(cells)))


class TactileHeads(nn.Module):
    """Two 1×1 heads on channels-last features: a contact logit and a nonnegative (softplus) intensity."""

    def __init__(self, channels: int, softplus_beta: float = 10.0):
        super().__init__()
        self.contact = nn.Linear(channels, 1)
        self.intensity = nn.Linear(channels, 1)
        self.softplus_beta = softplus_beta

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        intensity = F.softplus(self.intensity(features).squeeze(-1), beta=self.softplus_beta)
        return self.contact(features).squeeze(-1), intensity


class DenseQueryInit(nn.Module):
    """Each query's starting content from the tokens: ``q0[cell] += Σ_t W[cell, t] · token[t]``.

    A dense, linear path from every token to every tactile cell (the "dense head" of a plain CNN,
    factorised as cells × tokens over the decoder width), which the decoder layers then refine.
    W starts at 0, so the decoder starts as the paper's.
    """

    def __init__(self, n_queries: int, n_tokens: int, scale: float = 1.0):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(n_queries, n_tokens))
        self.scale = float(scale)

    def forward(self, tokens: Tensor) -> Tensor:
        if tokens.shape[1] != self.weight.shape[1]:
            raise ValueError(
                f"the dense query initialisation is for {self.weight.shape[1]} tokens, got "
                f"{tokens.shape[1]} (num_tokens must match the encoder's token count)"
            )
        return torch.einsum("qt,btd->bqd", (self.scale * self.weight).to(tokens.dtype), tokens)


class DecoderStack(nn.Module):
    """One branch: queries, decoder layers and the closing LayerNorm (exchange lives outside)."""

    def __init__(self, config: GeneratorConfig, rows: int):
        super().__init__()
        self.queries = TactileQueries(rows, config.panel_cols, config.d_model)
        self.query_init: DenseQueryInit | None = None
        if config.dense_query_init:
            self.query_init = DenseQueryInit(
                rows * config.panel_cols, config.num_tokens, config.dense_query_scale
            )
        bias_shape = (rows * config.panel_cols, config.num_tokens) if config.position_bias else None
        self.layers = nn.ModuleList(
            DecoderLayer(
                config.d_model,
                config.num_heads,
                config.mlp_ratio,
                config.dropout,
                bias_shape,
                config.position_bias_scale,
            )
            for _ in range(config.num_layers)
        )
        self.norm = nn.LayerNorm(config.d_model)


class TactileDecoder(nn.Module):
    """G_φ without the encoder: visual tokens (B, T, token_dim) → :class:`GeneratorOutput`.

    Named for what it does (the paper's "tactile decoder": queries, dual-branch decoder, exchange,
    readout, heads), so as not to share its name with the online API
    :class:`feltcli.model.inference.TactileGenerator`. It is ``FeltModel.generator``: state-dict keys
    stay ``generator.*`` and checkpoints written under its old name load unchanged.
    """

    def __init__(self, config: GeneratorConfig):
        super().__init__()
        self.config = config
        c = config
        self.token_proj: nn.Module = (
            nn.Identity() if c.token_dim == c.d_model else nn.Linear(c.token_dim, c.d_model)
        )
        if c.ablation == "single-decoder":
            self.branches = nn.ModuleList([DecoderStack(c, N_PADS * c.panel_rows)])
        else:
            self.branches = nn.ModuleList([DecoderStack(c, c.panel_rows) for _ in range(N_PADS)])
        self.exchanges: nn.ModuleList | None = None
        if c.ablation in ("none", "no-conv-head"):
            self.exchanges = nn.ModuleList(
                PanelExchange(c.d_model, c.num_heads, c.exchange_gate_init, c.dropout)
                for _ in range(c.num_layers)
            )
        if c.ablation in ("none", "no-panel-exchange"):
            self.readout: nn.Module = ConvReadout(
                c.d_model, c.readout_channels, c.conv_blocks, c.conv_kernel, c.panel_rows, c.panel_cols
            )
        else:
            self.readout = PointwiseReadout(c.d_model, c.readout_channels)
        self.heads = TactileHeads(c.readout_channels, c.intensity_softplus_beta)
        self.apply(functools.partial(_init_weights, scheme=c.weight_init))
        if c.weight_init == "xavier":
            # softplus(β 10) is flat below ≈ -0.3: a Glorot-initialised intensity head would start with
            # ~13 % of the cells dead. A zero head starts every cell at softplus(0) = log(2)/10.
            nn.init.zeros_(self.heads.intensity.weight)
        nn.init.constant_(self.heads.contact.bias, math.log(CONTACT_PRIOR / (1 - CONTACT_PRIOR)))

    def decode(self, tokens: Tensor) -> Tensor:
        """Decoded queries per pad, (B, 2, rows·cols, d_model)."""
        tokens = self.token_proj(tokens)
        batch = tokens.shape[0]
        c = self.config
        states = [branch.queries(batch) for branch in self.branches]
        if c.dense_query_init:
            states = [x + branch.query_init(tokens) for branch, x in zip(self.branches, states, strict=True)]
        for i in range(c.num_layers):
            states = [branch.layers[i](x, tokens) for branch, x in zip(self.branches, states, strict=True)]
            if self.exchanges is not None:
                states = list(self.exchanges[i](states[0], states[1]))
        states = [branch.norm(x) for branch, x in zip(self.branches, states, strict=True)]
        if len(states) == 1:  # single decoder: rows 0–11 are the left pad, rows 12–23 the right
            return states[0].reshape(batch, N_PADS, c.panel_rows * c.panel_cols, c.d_model)
        return torch.stack(states, dim=1)

    def forward(self, tokens: Tensor) -> GeneratorOutput:
        if tokens.ndim != 3 or tokens.shape[-1] != self.config.token_dim:
            raise ValueError(
                f"expected visual tokens (B, T, {self.config.token_dim}), got {tuple(tokens.shape)}"
            )
        return self.read_out(self.decode(tokens))

    def read_out(self, pads: Tensor) -> GeneratorOutput:
        """Decoded queries (B, 2, rows·cols, d_model) → the heads' maps and the latent."""
        c = self.config
        batch = pads.shape[0]
        if isinstance(self.readout, ConvReadout):
            latent = self.readout(pads)
        else:
            latent = self.readout(pads).reshape(batch, N_PADS, c.panel_rows, c.panel_cols, -1)
        logits, intensity = self.heads(latent)
        logits, intensity = pads_to_image(logits), pads_to_image(intensity)
        return GeneratorOutput(
            contact_logits=logits,
            intensity=intensity,
            pressure=predicted_pressure(logits, intensity, c.pressure_readout, c.contact_threshold),
            latent=latent,
        )


def _init_weights(module: nn.Module, scheme: str = "trunc_normal") -> None:
    """``"trunc_normal"``: std 0.02 (ViT / DETR-style transformers of width ~768, where a layer's gain
    0.02·√width is ≈ 0.55); ``"xavier"``: Glorot-uniform, gain ≈ 1 at any width (module docstring)."""
    if isinstance(module, nn.Linear | nn.Conv2d):
        if scheme == "xavier":
            nn.init.xavier_uniform_(module.weight)
        else:
            nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


class FeltModel(nn.Module):
    """Encoder + generator: what a checkpoint holds and ``felt augment`` runs.

    With ``freeze_encoder`` (the paper: "the visual encoder remains frozen") the encoder runs
    without gradients and stays in eval mode; the tiny preset trains its small encoder from
    scratch, because a random frozen encoder carries no visual information.
    """

    def __init__(self, encoder: Encoder, generator: TactileDecoder, *, freeze_encoder: bool = True):
        super().__init__()
        if generator.config.token_dim != encoder.config.embed_dim:
            raise ConfigError(
                f"generator token_dim {generator.config.token_dim} != "
                f"encoder embed_dim {encoder.config.embed_dim}"
            )
        self.encoder = encoder
        self.generator = generator
        self.freeze_encoder = freeze_encoder
        if freeze_encoder:
            self.encoder.requires_grad_(False)
            self.encoder.eval()

    @property
    def input_size(self) -> int:
        return int(self.encoder.config.img_size)

    def train(self, mode: bool = True) -> FeltModel:
        super().train(mode)
        if self.freeze_encoder:
            self.encoder.eval()
        return self

    def encode(self, images: Tensor) -> Tensor:
        """Visual tokens (B, num_patches, embed_dim) of preprocessed images."""
        if self.freeze_encoder:
            with torch.no_grad():
                return self.encoder(images)
        return self.encoder(images)

    def forward(self, images: Tensor) -> GeneratorOutput:
        return self.generator(self.encode(images))

    def forward_tokens(self, tokens: Tensor) -> GeneratorOutput:
        return self.generator(tokens)


def init_position_grid(encoder: DinoV2Encoder) -> None:
    """Start a randomly initialised encoder's patch position embedding as a 2-D sine-cosine grid.

    Training from scratch (the tiny preset), a random position embedding is learned only at the
    image positions where objects happened to be in the training set, so the decoder's
    position-to-cell mapping does not carry over to new positions; a smooth 2-D code does (MAE and
    ViT-from-scratch practice). Pretrained weights overwrite it.
    """
    grid = encoder.config.pretrain_grid
    with torch.no_grad():
        encoder.pos_embed[0, 1:] = sincos_grid_embedding(grid, encoder.config.embed_dim)
        encoder.pos_embed[0, :1] = 0


def build_model(
    encoder_config: EncoderConfig,
    generator_config: GeneratorConfig,
    *,
    freeze_encoder: bool = True,
    encoder_weights: str | os.PathLike[str] | None = None,
    require_weights: bool = False,
) -> FeltModel:
    """A :class:`FeltModel` whose generator reads the encoder's token width."""
    weights = None if encoder_weights is None else Path(encoder_weights)
    encoder = build_encoder(encoder_config, weights, require_weights=require_weights, freeze=freeze_encoder)
    if weights is None and isinstance(encoder, DinoV2Encoder):
        init_position_grid(encoder)
    generator = TactileDecoder(generator_config.fitted_to(encoder_config))
    return FeltModel(encoder, generator, freeze_encoder=freeze_encoder)


__getattr__ = renamed_getattr(
    __name__,
    {
        "PANEL_ROWS": "PAD_ROWS",
        "PANEL_COLS": "PAD_COLS",
        "N_PANELS": "N_PADS",
        "panels_to_image": "pads_to_image",
    },
)  # the names of feltcli 0.2, deprecated
