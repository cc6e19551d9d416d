"""The frozen DINOv2 visual encoder: a ViT-B/14 written here, with Meta's state-dict names.

The paper (§ Method and supplement § Visual Feature Extraction, Tab. "generator architecture")
resizes RGB to 224x224, converts to [0, 1], normalises with ImageNet statistics, removes invalid
fisheye border pixels with a validity mask, runs a frozen DINOv2-B/14, drops the CLS token and
averages the 256 patch tokens of layers 3, 7 and 11 (0-based blocks, Meta's
``get_intermediate_layers(n=[3, 7, 11])``) into 256x768 visual tokens.

Parameter names are Meta's (``cls_token``, ``pos_embed``, ``mask_token``, ``patch_embed.proj``,
``blocks.N.{norm1, attn.qkv, attn.proj, ls1.gamma, norm2, mlp.fc1, mlp.fc2, ls2.gamma}``, ``norm``),
so ``dinov2_vitb14_pretrain.pth`` loads as it is; a Hugging Face ``facebook/dinov2-base`` folder
loads through :func:`hf_to_meta_state_dict`.

Two documented choices:

- Final norm on the intermediate outputs: each block output is passed through the final
  ``norm`` before averaging, as Meta's ``get_intermediate_layers(..., norm=True)`` does (the
  default there and what DINOv2 feature users get). ``EncoderConfig.final_norm_on_features``
  turns it off.
- Position-embedding interpolation (37x37 -> 16x16 at 224 input) replicates Meta's current
  ``interpolate_pos_encoding`` (the torch.hub ``dinov2_vitb14`` defaults: bicubic, no antialias,
  ``scale_factor = (16 + 0.1) / 37``). The +0.1 is not cosmetic: with an explicit scale factor
  torch maps output cell ``i`` to input ``(i + 0.5) * 37 / 16.1 - 0.5`` rather than
  ``(i + 0.5) * 37 / 16 - 0.5``, a shift growing to 0.22 pretrain-grid cells at the far edge. Hugging Face's
  ``Dinov2Model`` interpolates to an output *size* instead; ``interpolate_offset=0.0`` reproduces
  it exactly (that is the mode the equivalence test against ``transformers`` uses). The weights are
  the same either way; the offset only decides which of the two published pipelines the features
  match, and Meta's is the one the checkpoint's authors ship.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors import SafetensorError
from safetensors.torch import load_file as load_safetensors
from torch import Tensor, nn

from feltcli.base.contained_paths import contained
from feltcli.base.errors import CheckpointError, ConfigError, InputError
from feltcli.base.settings import field_names, reject_unknown

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
LAYER_NORM_EPS = 1e-6  # DINOv2's norm_layer = partial(nn.LayerNorm, eps=1e-6)
ARCHITECTURES: tuple[str, ...] = ("vit", "conv")

WEIGHTS_HINT = (
    "download Meta's dinov2_vitb14_pretrain.pth "
    "(https://dl.fbaipublicfiles.com/dinov2/dinov2_vitb14/dinov2_vitb14_pretrain.pth) or the Hugging Face "
    "folder facebook/dinov2-base (config.json + model.safetensors) and pass its path"
)


@dataclass(frozen=True)
class EncoderConfig:
    """ViT hyper-parameters; the defaults are DINOv2 ViT-B/14 (paper Tab. "generator architecture")."""

    img_size: int = 224  # the paper resizes RGB to 224x224
    patch_size: int = 14
    embed_dim: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: float = 4.0
    layerscale_init: float = 1e-5  # DINOv2's init_values for ViT-B/14 (only used for random init)
    pretrain_grid: int = 37  # pos_embed trained at 518 / 14 = 37 patches per side
    feature_layers: tuple[int, ...] = (3, 7, 11)  # 0-based blocks averaged (paper: layers 3, 7, 11)
    final_norm_on_features: bool = True  # Meta's get_intermediate_layers(norm=True)
    interpolate_offset: float = 0.1  # Meta's pos-embed kludge; 0.0 = Hugging Face's size-based resize
    interpolate_antialias: bool = False  # Meta's torch.hub default
    # Not in the paper: "conv" is the tiny preset's small CNN (:class:`ConvEncoder`): a patchify stem
    # (a conv_stem x conv_stem conv of that stride) and one stage per width, the first at the stem's
    # resolution, each later one halving it. For it embed_dim is the last width and patch_size the
    # total stride (conv_stem * 2 ** (stages - 1)), so grid_size and num_patches mean what they mean
    # for the ViT. The ViT-only fields (depth, num_heads, mlp_ratio, layerscale_init, pretrain_grid,
    # feature_layers, ...) are unused.
    architecture: str = "vit"  # "vit" (DINOv2, the paper's) or "conv"
    conv_widths: tuple[int, ...] = ()
    conv_stem: int = 4

    def __post_init__(self) -> None:
        object.__setattr__(self, "feature_layers", tuple(int(i) for i in self.feature_layers))
        object.__setattr__(self, "conv_widths", tuple(int(w) for w in self.conv_widths))
        problems = []
        if self.architecture not in ARCHITECTURES:
            problems.append(f"architecture {self.architecture!r} is not one of {', '.join(ARCHITECTURES)}")
        elif self.architecture == "conv":
            stride = self.conv_stem * 2 ** (len(self.conv_widths) - 1)
            if not self.conv_widths or min(self.conv_widths) < 1 or self.conv_stem < 1:
                problems.append(
                    "a conv encoder needs conv_widths (one positive width per stage) and conv_stem >= 1"
                )
            elif self.embed_dim != self.conv_widths[-1]:
                problems.append(
                    f"embed_dim {self.embed_dim} must equal the last conv width {self.conv_widths[-1]}"
                )
            elif self.patch_size != stride:
                problems.append(
                    f"patch_size {self.patch_size} must be the total stride {stride} of the conv encoder "
                    f"(conv_stem {self.conv_stem} x 2 ** {len(self.conv_widths) - 1})"
                )
        if self.img_size <= 0 or self.patch_size <= 0 or self.img_size % self.patch_size:
            problems.append(
                f"img_size {self.img_size} is not a positive multiple of patch_size {self.patch_size}"
            )
        if self.architecture == "vit":
            problems += self._vit_problems()
        if problems:
            raise ConfigError("invalid encoder config: " + "; ".join(problems))

    def _vit_problems(self) -> list[str]:
        problems = []
        if self.num_heads <= 0 or self.embed_dim % self.num_heads:
            problems.append(f"embed_dim {self.embed_dim} is not divisible by num_heads {self.num_heads}")
        if self.depth <= 0 or self.pretrain_grid <= 0:
            problems.append("depth and pretrain_grid must be positive")
        if not self.feature_layers:
            problems.append("feature_layers is empty")
        if any(not 0 <= i < self.depth for i in self.feature_layers):
            problems.append(f"feature_layers {self.feature_layers} must lie in 0..{self.depth - 1}")
        if len(set(self.feature_layers)) != len(self.feature_layers):
            problems.append(f"feature_layers {self.feature_layers} has duplicates")
        return problems

    @classmethod
    def dinov2_vitb14(cls) -> EncoderConfig:
        """DINOv2 ViT-B/14 at 224x224 input, features from blocks 3, 7, 11 (the paper's encoder)."""
        return cls()

    @classmethod
    def tiny(cls) -> EncoderConfig:
        """A small ViT for CPU training from scratch: 112x112 input (8x8 = 64 tokens), dim 128, 4 blocks."""
        return cls(
            img_size=112, embed_dim=128, depth=4, num_heads=4, pretrain_grid=8, feature_layers=(1, 2, 3)
        )

    @classmethod
    def tiny_conv(cls) -> EncoderConfig:
        """The tiny preset's encoder: a CNN on 128x128 input (a 4x4 patchify stem, stages of widths 32,
        64, 128), 8x8 = 64 tokens of width 128, trained from scratch (docs/train.md: on 2 CPU cores it
        learns in minutes where the tiny ViT did not)."""
        return cls(
            img_size=128,
            patch_size=16,
            embed_dim=128,
            architecture="conv",
            conv_widths=(32, 64, 128),
            conv_stem=4,
        )

    @property
    def grid_size(self) -> int:
        return self.img_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid_size**2

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["feature_layers"] = list(self.feature_layers)
        d["conv_widths"] = list(self.conv_widths)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EncoderConfig:
        reject_unknown(d, field_names(cls), what="encoder settings")
        values = dict(d)
        for name in ("feature_layers", "conv_widths"):
            if name in values:
                values[name] = tuple(values[name])
        return cls(**values)


class PatchEmbed(nn.Module):
    """Non-overlapping ``patch_size`` patches projected to ``embed_dim`` by one strided convolution."""

    def __init__(self, patch_size: int, embed_dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # (B, N, D)


class Attention(nn.Module):
    """Multi-head self-attention with a fused ``qkv`` projection (Meta's layout: q, k, v stacked)."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        batch, tokens, dim = x.shape
        qkv = (
            self.qkv(x)
            .reshape(batch, tokens, 3, self.num_heads, dim // self.num_heads)
            .permute(2, 0, 3, 1, 4)
        )
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(out.transpose(1, 2).reshape(batch, tokens, dim))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class LayerScale(nn.Module):
    """Per-channel residual scaling (CaiT); DINOv2 initialises ``gamma`` at 1e-5."""

    def __init__(self, dim: int, init: float):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init)))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Block(nn.Module):
    """Pre-norm transformer block with LayerScale on both residual branches."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, layerscale_init: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim, layerscale_init)
        self.norm2 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim, layerscale_init)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoV2Encoder(nn.Module):
    """DINOv2 ViT whose ``forward`` returns the averaged patch tokens of ``config.feature_layers``."""

    def __init__(self, config: EncoderConfig = EncoderConfig()):
        super().__init__()
        self.config = config
        dim = config.embed_dim
        self.patch_embed = PatchEmbed(config.patch_size, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, config.pretrain_grid**2 + 1, dim))
        # Unused here (no masked inputs); kept so Meta's state dict loads and saves key for key.
        self.mask_token = nn.Parameter(torch.zeros(1, dim))
        self.blocks = nn.ModuleList(
            Block(dim, config.num_heads, config.mlp_ratio, config.layerscale_init)
            for _ in range(config.depth)
        )
        self.norm = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Meta's random init: trunc-normal(0.02) pos_embed and Linear weights, ~0 CLS token."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        nn.init.zeros_(self.mask_token)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)

    def interpolate_pos_encoding(self, tokens: Tensor, height: int, width: int) -> Tensor:
        """The position embedding for a ``height x width`` input, resized the way Meta's code does it."""
        n_patches = tokens.shape[1] - 1
        n_pretrain = self.pos_embed.shape[1] - 1
        if n_patches == n_pretrain and height == width:
            return self.pos_embed
        pos_embed = self.pos_embed.float()
        cls_pos, patch_pos = pos_embed[:, :1], pos_embed[:, 1:]
        grid_h, grid_w = height // self.config.patch_size, width // self.config.patch_size
        m = self.config.pretrain_grid
        if self.config.interpolate_offset:
            offset = self.config.interpolate_offset
            resize: dict[str, Any] = {
                "scale_factor": (float(grid_h + offset) / m, float(grid_w + offset) / m)
            }
        else:
            resize = {"size": (grid_h, grid_w)}
        patch_pos = F.interpolate(
            patch_pos.reshape(1, m, m, -1).permute(0, 3, 1, 2),
            mode="bicubic",
            antialias=self.config.interpolate_antialias,
            **resize,
        )
        assert patch_pos.shape[-2:] == (grid_h, grid_w), patch_pos.shape
        patch_pos = patch_pos.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, -1)
        return torch.cat((cls_pos, patch_pos), dim=1).to(tokens.dtype)

    def prepare_tokens(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
        height, width = images.shape[-2:]
        if height % self.config.patch_size or width % self.config.patch_size:
            raise ValueError(
                f"image size {height}x{width} is not a multiple of patch {self.config.patch_size}"
            )
        x = self.patch_embed(images)
        x = torch.cat((self.cls_token.expand(x.shape[0], -1, -1).to(x.dtype), x), dim=1)
        return x + self.interpolate_pos_encoding(x, height, width)

    def get_intermediate_layers(
        self, images: Tensor, n: Sequence[int], norm: bool = True
    ) -> tuple[Tensor, ...]:
        """Patch tokens (CLS dropped) after each 0-based block in ``n``, in block order, like Meta's.

        ``norm=True`` applies the final LayerNorm to each output (Meta's default). Blocks after the
        last requested one are not run.
        """
        wanted = sorted(set(int(i) for i in n))
        if not wanted or wanted[0] < 0 or wanted[-1] >= len(self.blocks):
            raise ValueError(f"block indices {list(n)} must lie in 0..{len(self.blocks) - 1}")
        x = self.prepare_tokens(images)
        outputs = []
        for i, block in enumerate(self.blocks[: wanted[-1] + 1]):
            x = block(x)
            if i in wanted:
                outputs.append(self.norm(x) if norm else x)
        return tuple(out[:, 1:] for out in outputs)

    def forward(self, images: Tensor) -> Tensor:
        """ImageNet-normalised ``(B, 3, S, S)`` images -> ``(B, num_patches, embed_dim)`` averaged tokens."""
        layers = self.get_intermediate_layers(
            images, self.config.feature_layers, norm=self.config.final_norm_on_features
        )
        return torch.stack(layers).mean(0)

    def freeze(self) -> DinoV2Encoder:
        """No gradients and eval mode (the paper's encoder is frozen throughout training)."""
        self.requires_grad_(False)
        return self.eval()


class ConvStage(nn.Module):
    """One stage: a downsampling conv (``stride`` x ``stride`` patchify for the stem, else 3x3 with
    stride 2) and a 3x3 conv, each followed by GroupNorm(1) and GELU."""

    def __init__(self, in_channels: int, channels: int, stride: int = 2, stem: bool = False):
        super().__init__()
        if stem:
            self.down = nn.Conv2d(in_channels, channels, stride, stride=stride)
        else:
            self.down = nn.Conv2d(in_channels, channels, 3, stride=stride, padding=1)
        self.norm1 = nn.GroupNorm(1, channels)
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)
        self.norm2 = nn.GroupNorm(1, channels)

    def forward(self, x: Tensor) -> Tensor:
        x = F.gelu(self.norm1(self.down(x)))
        return F.gelu(self.norm2(self.conv(x)))


class ConvEncoder(nn.Module):
    """The tiny preset's encoder (not in the paper): a patchify stem and stride-2 conv stages, then the
    feature map's cells as tokens ``(B, grid², width)`` through a LayerNorm, the shape the generator
    reads from DINOv2.

    Trained from scratch (there are no pretrained weights for it); PyTorch's default conv init. Its
    tokens carry position only through the convolutions' zero padding: the generator's position
    bias and dense query initialisation index tokens by place, so they need no position embedding.
    """

    def __init__(self, config: EncoderConfig):
        super().__init__()
        if config.architecture != "conv":
            raise ConfigError(f"ConvEncoder needs architecture 'conv', got {config.architecture!r}")
        self.config = config
        widths = (3, *config.conv_widths)
        self.stages = nn.Sequential(
            *(
                ConvStage(a, b, config.conv_stem if i == 0 else 2, stem=i == 0)
                for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True))
            )
        )
        self.norm = nn.LayerNorm(config.embed_dim, eps=LAYER_NORM_EPS)

    def forward(self, images: Tensor) -> Tensor:
        """ImageNet-normalised ``(B, 3, S, S)`` images -> ``(B, num_patches, embed_dim)`` tokens."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
        return self.norm(self.stages(images).flatten(2).transpose(1, 2))

    def freeze(self) -> ConvEncoder:
        self.requires_grad_(False)
        return self.eval()


Encoder = DinoV2Encoder | ConvEncoder


def make_encoder(config: EncoderConfig) -> Encoder:
    """A randomly initialised encoder of ``config``'s architecture."""
    return ConvEncoder(config) if config.architecture == "conv" else DinoV2Encoder(config)


def preprocess_images(
    images: np.ndarray | Tensor,
    img_size: int,
    *,
    validity_mask: np.ndarray | Tensor | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """uint8 RGB ``(H, W, 3)`` or ``(B, H, W, 3)`` -> float32 ``(B, 3, img_size, img_size)`` encoder input.

    Steps (supplement § Visual Feature Extraction): optional fisheye validity mask (``(H, W)`` bool,
    ``False`` pixels set to black) at the input resolution, conversion to [0, 1], bilinear antialiased
    resize to ``img_size`` when the frame has another size (non-square frames are stretched, as UMI
    does), ImageNet normalisation. The uint8 frames move to ``device`` before conversion, so pass
    them in blocks: memory is 16 bytes per input pixel of the block.
    """
    x = torch.from_numpy(np.ascontiguousarray(images)) if isinstance(images, np.ndarray) else images
    if not isinstance(x, Tensor):
        raise InputError(f"images must be a numpy array or torch tensor, got {type(images).__name__}")
    if x.dtype != torch.uint8:
        raise InputError(f"images must be uint8 RGB, got dtype {x.dtype}")
    if x.ndim == 3:
        x = x.unsqueeze(0)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise InputError(f"images must be (H, W, 3) or (B, H, W, 3) RGB, got shape {tuple(images.shape)}")
    if device is not None:
        x = x.to(device)
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    if validity_mask is not None:
        mask = torch.as_tensor(
            validity_mask if isinstance(validity_mask, Tensor) else np.asarray(validity_mask)
        )
        if tuple(mask.shape) != tuple(x.shape[-2:]):
            raise InputError(
                f"validity mask shape {tuple(mask.shape)} does not match the frame size {tuple(x.shape[-2:])}"
            )
        x = x * mask.to(device=x.device, dtype=torch.bool).to(x.dtype)
    if tuple(x.shape[-2:]) != (img_size, img_size):
        x = F.interpolate(x, size=(img_size, img_size), mode="bilinear", align_corners=False, antialias=True)
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous()


# --- weights ------------------------------------------------------------------------------------

# Suffixes after "encoder.layer.N." in a Hugging Face Dinov2Model state dict -> Meta's "blocks.N." names.
# Both the names save_pretrained writes (those of facebook/dinov2-base) and transformers 5's in-memory
# names (q_proj, o_proj) are accepted.
_HF_LAYER_RENAMES = {
    "norm1.": "norm1.",
    "norm2.": "norm2.",
    "mlp.fc1.": "mlp.fc1.",
    "mlp.fc2.": "mlp.fc2.",
    "attention.output.dense.": "attn.proj.",
    "attention.o_proj.": "attn.proj.",
    "layer_scale1.lambda1": "ls1.gamma",
    "layer_scale2.lambda1": "ls2.gamma",
}
_HF_QKV = {
    "attention.attention.query.": "q",
    "attention.attention.key.": "k",
    "attention.attention.value.": "v",
    "attention.q_proj.": "q",
    "attention.k_proj.": "k",
    "attention.v_proj.": "v",
}
_HF_TOP_RENAMES = {
    "embeddings.cls_token": "cls_token",
    "embeddings.mask_token": "mask_token",
    "embeddings.position_embeddings": "pos_embed",
    "embeddings.patch_embeddings.projection.weight": "patch_embed.proj.weight",
    "embeddings.patch_embeddings.projection.bias": "patch_embed.proj.bias",
    "layernorm.weight": "norm.weight",
    "layernorm.bias": "norm.bias",
}


def hf_to_meta_state_dict(hf_state: Mapping[str, Tensor]) -> tuple[dict[str, Tensor], list[str]]:
    """Rename a Hugging Face ``Dinov2Model`` state dict to Meta's keys; separate q/k/v become ``qkv``.

    Returns the converted dict and the HF keys that have no Meta counterpart (e.g. a classifier head).
    """
    meta: dict[str, Tensor] = {}
    qkv_parts: dict[tuple[int, str], dict[str, Tensor]] = {}
    unknown: list[str] = []
    for key, value in hf_state.items():
        name = key.removeprefix("dinov2.")
        if name in _HF_TOP_RENAMES:
            meta[_HF_TOP_RENAMES[name]] = value
            continue
        parts = name.split(".", 3)
        if len(parts) != 4 or parts[:2] != ["encoder", "layer"] or not parts[2].isdigit():
            unknown.append(key)
            continue
        layer, suffix = int(parts[2]), parts[3]
        rename = next((p for p in _HF_LAYER_RENAMES if suffix.startswith(p)), None)
        qkv = next((p for p in _HF_QKV if suffix.startswith(p)), None)
        if rename is not None:
            meta[f"blocks.{layer}.{_HF_LAYER_RENAMES[rename]}{suffix.removeprefix(rename)}"] = value
        elif qkv is not None:
            qkv_parts.setdefault((layer, suffix.removeprefix(qkv)), {})[_HF_QKV[qkv]] = value
        else:
            unknown.append(key)
    for (layer, param), parts_qkv in sorted(qkv_parts.items()):
        if set(parts_qkv) != {"q", "k", "v"}:
            present = ", ".join(sorted(parts_qkv))
            unknown.append(f"encoder.layer.{layer}.attention {param} (only {present} of q, k, v)")
            continue
        qkv = torch.cat((parts_qkv["q"], parts_qkv["k"], parts_qkv["v"]), dim=0)
        meta[f"blocks.{layer}.attn.qkv.{param}"] = qkv
    return meta, unknown


def _read_hf_folder(folder: Path, config: EncoderConfig) -> dict[str, Tensor]:
    config_path = folder / "config.json"
    try:
        hf_config = json.loads(config_path.read_text())
    except FileNotFoundError:
        raise CheckpointError("not a Hugging Face model folder (no config.json)", path=folder) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"cannot read config.json: {exc}", path=config_path) from None
    if hf_config.get("model_type") != "dinov2":
        model_type = hf_config.get("model_type")
        raise CheckpointError(f"model_type is {model_type!r}, expected 'dinov2'", path=config_path)
    image_size, patch_size = hf_config.get("image_size"), hf_config.get("patch_size")
    expected = {
        "hidden_size": config.embed_dim,
        "num_hidden_layers": config.depth,
        "num_attention_heads": config.num_heads,
        "patch_size": config.patch_size,
        "mlp_ratio": config.mlp_ratio,
        "layer_norm_eps": LAYER_NORM_EPS,
        "hidden_act": "gelu",
        "use_swiglu_ffn": False,
        "qkv_bias": True,
    }
    found = {k: hf_config.get(k, {"qkv_bias": True, "use_swiglu_ffn": False}.get(k)) for k in expected}
    mismatched = [f"{k}={found[k]!r} (expected {v!r})" for k, v in expected.items() if found[k] != v]
    if isinstance(image_size, int) and patch_size and image_size // patch_size != config.pretrain_grid:
        mismatched.append(f"image_size={image_size} (expected {config.pretrain_grid * config.patch_size})")
    if mismatched:
        problem = "model does not match the encoder config: " + ", ".join(mismatched)
        raise CheckpointError(problem, path=config_path)

    weights_path = folder / "model.safetensors"
    index_path = folder / "model.safetensors.index.json"
    if weights_path.is_file():
        shard_paths = [weights_path]
    elif index_path.is_file():
        try:
            weight_map = json.loads(index_path.read_text())["weight_map"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise CheckpointError(f"cannot read the shard index: {exc}", path=index_path) from None
        what, within = "model.safetensors.index.json weight_map", "the model folder"
        shard_paths = [
            contained(folder, name, what=what, within=within) for name in sorted(set(weight_map.values()))
        ]
    else:
        hint = "only safetensors weights are read" if (folder / "pytorch_model.bin").exists() else None
        raise CheckpointError("model.safetensors is missing", path=folder, hint=hint)
    hf_state: dict[str, Tensor] = {}
    for shard in shard_paths:
        hf_state.update(_read_safetensors(shard))
    return _converted_hf_state(hf_state, shard_paths[0])


def _converted_hf_state(hf_state: Mapping[str, Tensor], path: Path) -> dict[str, Tensor]:
    meta, unknown = hf_to_meta_state_dict(hf_state)
    if unknown:
        first = ", ".join(unknown[:5])
        raise CheckpointError(
            f"{len(unknown)} weight(s) are not part of a DINOv2 backbone, first: {first}", path=path
        )
    return meta


def _read_safetensors(path: Path) -> dict[str, Tensor]:
    try:
        return load_safetensors(str(path), device="cpu")
    except FileNotFoundError:
        raise CheckpointError("weights file is missing", path=path) from None
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"not a readable safetensors file ({exc})", path=path) from None


def _short(exc: Exception) -> str:
    """One line of a (possibly multi-paragraph) torch.load error: the unpickler's reason if it gave one."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reason = next(
        (line for line in lines if line.startswith("WeightsUnpickler error:")), lines[0] if lines else ""
    )
    reason = reason.removeprefix("WeightsUnpickler error: ").split(". Please use")[0]
    return f"{type(exc).__name__}: {reason[:200]}"


def _read_weights_file(path: Path) -> dict[str, Tensor]:
    if path.suffix == ".safetensors":
        state = _read_safetensors(path)
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise CheckpointError("weights file is missing", path=path, hint=WEIGHTS_HINT) from None
        except Exception as exc:  # torch raises pickle, zip and runtime errors of many kinds
            raise CheckpointError(f"not a readable torch weights file ({_short(exc)})", path=path) from None
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError("not a state dict of tensors (expected Meta's DINOv2 weights)", path=path)
    if any(k.startswith(("embeddings.", "encoder.layer.", "dinov2.")) for k in state):
        return _converted_hf_state(state, path)
    return dict(state)


def load_encoder_weights(encoder: DinoV2Encoder, path: Path) -> None:
    """Load DINOv2 weights into ``encoder``: a Meta ``.pth`` state dict or a Hugging Face folder.

    Meta's ``mask_token`` is loaded when present (the encoder never uses it). Any missing key,
    unexpected key or shape mismatch raises :class:`CheckpointError` naming the file and the first
    offending keys; nothing is loaded in that case.
    """
    path = Path(path)
    if path.is_dir():
        state = _read_hf_folder(path, encoder.config)
    elif path.exists():
        state = _read_weights_file(path)
    else:
        raise CheckpointError("weights file or folder does not exist", path=path, hint=WEIGHTS_HINT)

    own = encoder.state_dict()
    missing = [k for k in own if k not in state and k != "mask_token"]
    unexpected = [k for k in state if k not in own]
    wrong_shape = [
        f"{k} {tuple(state[k].shape)} (expected {tuple(own[k].shape)})"
        for k in own
        if k in state and state[k].shape != own[k].shape
    ]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key(s), first: {', '.join(missing[:5])}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected key(s), first: {', '.join(unexpected[:5])}")
    if wrong_shape:
        problems.append(f"{len(wrong_shape)} shape mismatch(es), first: {', '.join(wrong_shape[:3])}")
    if problems:
        c = encoder.config
        raise CheckpointError(
            "weights do not fit the encoder: " + "; ".join(problems),
            path=path,
            hint=f"the encoder is a ViT dim {c.embed_dim}, depth {c.depth}, patch {c.patch_size}, "
            f"{c.pretrain_grid}x{c.pretrain_grid} pos-embed grid",
        )
    with torch.no_grad():
        for key, value in state.items():
            own[key].copy_(value.to(own[key].dtype))


def build_encoder(
    config: EncoderConfig,
    weights: Path | None = None,
    *,
    require_weights: bool = False,
    freeze: bool | None = None,
) -> Encoder:
    """An encoder for ``config``, with ``weights`` loaded when given.

    ``require_weights=True`` without ``weights`` is a :class:`CheckpointError` that says where to get
    DINOv2 weights: the pretrained path never silently runs on random weights. ``freeze`` defaults to
    "frozen iff pretrained weights were loaded" (the paper's frozen encoder; a random encoder, as in
    the tiny preset, stays trainable); pass it to override.
    """
    if weights is None and require_weights:
        raise CheckpointError("DINOv2 weights are required but none were given", hint=WEIGHTS_HINT)
    encoder = make_encoder(config)
    if weights is not None:
        if not isinstance(encoder, DinoV2Encoder):
            raise CheckpointError(
                "the conv encoder has no pretrained weights; it is trained from scratch",
                path=weights,
                hint="drop --encoder-weights, or use a ViT encoder config",
            )
        load_encoder_weights(encoder, Path(weights))
    if freeze if freeze is not None else weights is not None:
        encoder.freeze()
    return encoder


__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "ConvEncoder",
    "DinoV2Encoder",
    "Encoder",
    "EncoderConfig",
    "build_encoder",
    "make_encoder",
    "hf_to_meta_state_dict",
    "load_encoder_weights",
    "preprocess_images",
]
