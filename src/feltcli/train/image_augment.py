"""Image augmentation of training frames (supplement "Generator Training Protocol").

Colour jitter, occasional gamma, small in-plane rotations and Gaussian noise, drawn per image from
one seeded generator per batch (:class:`feltcli.train.data.BatchPlan` gives every batch its seed),
so a batch is augmented alike whichever worker, or which rank's slice of it, does the work.
Not to be confused with ``felt augment`` (:class:`feltcli.augment.run.AugmentConfig`), which writes
generated tactile data into a store.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from feltcli.base.errors import ConfigError
from feltcli.base.settings import field_names, reject_unknown
from feltcli.model.encoder import IMAGENET_MEAN, IMAGENET_STD


@dataclass(frozen=True)
class ImageAugmentConfig:
    """Image augmentation (supplement "Generator Training Protocol"); the ``augment`` section of a run.

    The paper names colour jitter, Gaussian noise with σ 0.03, occasional gamma perturbation and
    small in-plane rotations, and gives only σ; the other magnitudes are ours (documented in
    ``docs/train.md``). Values act on [0, 1] RGB after the validity mask.
    """

    enabled: bool = True
    brightness: float = 0.2  # multiply by U(1 - b, 1 + b)
    contrast: float = 0.2  # scale around the frame's mean grey by U(1 - c, 1 + c)
    saturation: float = 0.2  # blend with the grey image by U(1 - s, 1 + s)
    hue: float = 0.02  # rotate chroma by U(-h, h) turns (YIQ rotation)
    noise_std: float = 0.03  # the paper's Gaussian noise σ
    gamma_prob: float = 0.3  # "occasional" gamma perturbation
    gamma_max: float = 1.3  # gamma log-uniform in [1 / g, g]
    rotation_deg: float = 5.0  # "small in-plane rotations": U(-r, r) degrees about the centre

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "enabled" and (not isinstance(value, int | float) or value < 0):
                raise ConfigError(f"augment {f.name} must be a nonnegative number (got {value!r})")
        if self.gamma_prob > 1 or self.gamma_max < 1:
            raise ConfigError("augment gamma_prob must be in [0, 1] and gamma_max >= 1")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ImageAugmentConfig:
        reject_unknown(values, field_names(cls), what="augment settings")
        return cls(**values)


_RGB_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ_TO_RGB = torch.linalg.inv(_RGB_TO_YIQ)


class _BatchDraws:
    """Random draws for images ``part`` of a batch of ``drawn``: each draw is made for the whole batch
    and sliced, so an image gets the same values whichever slice of the batch it is augmented in."""

    def __init__(self, generator: torch.Generator, drawn: int, part: slice):
        self.generator, self.drawn, self.part = generator, drawn, part

    def uniform(self, low: float, high: float, shape: tuple[int, ...] = (1, 1, 1)) -> Tensor:
        return low + (high - low) * self.rand(shape)

    def rand(self, shape: tuple[int, ...]) -> Tensor:
        return torch.rand((self.drawn, *shape), generator=self.generator)[self.part]

    def randn(self, shape: tuple[int, ...]) -> Tensor:
        return torch.randn((self.drawn, *shape), generator=self.generator)[self.part]


def augment_images(
    images: Tensor,
    config: ImageAugmentConfig,
    generator: torch.Generator,
    *,
    offset: int = 0,
    global_size: int | None = None,
) -> Tensor:
    """Augment a batch of [0, 1] RGB images (B, 3, S, S); parameters drawn per image from ``generator``.

    Order: colour jitter (brightness, contrast, saturation, hue), clip, occasional gamma, in-plane
    rotation (the only spatial step; black fill, like the masked border), Gaussian noise, clip.

    ``images`` may be images ``offset … offset + B`` of a batch of ``global_size`` (one rank's
    slice of a multi-process batch): every random draw is then made for the whole batch and
    sliced, so each image gets exactly what it gets when one process augments the whole batch.
    """
    batch = images.shape[0]
    drawn = batch if global_size is None else global_size
    if offset < 0 or offset + batch > drawn:
        raise ValueError(f"images {offset}..{offset + batch} are not inside a batch of {drawn}")
    draws = _BatchDraws(generator, drawn, slice(offset, offset + batch))
    x = _colour_jitter(images, config, draws).clamp(0, 1)
    if config.gamma_prob > 0 and config.gamma_max > 1:
        apply = draws.rand((1, 1, 1)) < config.gamma_prob
        log_max = math.log(config.gamma_max)
        gamma = torch.exp(draws.uniform(-log_max, log_max))
        x = torch.where(apply, x.clamp_min(1e-6).pow(gamma), x)
    if config.rotation_deg > 0:
        angle = draws.uniform(-config.rotation_deg, config.rotation_deg, ()) * (math.pi / 180)
        cos, sin = torch.cos(angle), torch.sin(angle)
        theta = torch.zeros(batch, 2, 3)
        theta[:, 0, 0], theta[:, 0, 1], theta[:, 1, 0], theta[:, 1, 1] = cos, -sin, sin, cos
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    if config.noise_std > 0:
        x = x + config.noise_std * draws.randn(tuple(x.shape[1:]))
    return x.clamp(0, 1)


def _colour_jitter(images: Tensor, config: ImageAugmentConfig, draws: _BatchDraws) -> Tensor:
    """Brightness, contrast (about the frame's mean grey), saturation, then hue (a YIQ chroma rotation)."""
    x = images * draws.uniform(1 - config.brightness, 1 + config.brightness)
    luma = _RGB_TO_YIQ[0].view(1, 3, 1, 1)
    grey = (x * luma).sum(1, keepdim=True)
    mean = grey.mean(dim=(2, 3), keepdim=True)
    x = (x - mean) * draws.uniform(1 - config.contrast, 1 + config.contrast) + mean
    grey = (x * luma).sum(1, keepdim=True)
    x = grey + (x - grey) * draws.uniform(1 - config.saturation, 1 + config.saturation)
    if config.hue > 0:
        angle = draws.uniform(-config.hue, config.hue, ()) * 2 * math.pi
        cos, sin = torch.cos(angle), torch.sin(angle)
        rot = torch.zeros(images.shape[0], 3, 3)
        rot[:, 0, 0] = 1
        rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
        transform = _YIQ_TO_RGB @ rot @ _RGB_TO_YIQ  # (B, 3, 3)
        x = torch.einsum("bij,bjhw->bihw", transform, x)
    return x


def normalise(images01: Tensor) -> Tensor:
    """[0, 1] RGB → ImageNet-normalised (what the encoder reads)."""
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (images01 - mean) / std


def denormalise(images: Tensor) -> Tensor:
    """ImageNet-normalised → [0, 1] RGB (what augmentation acts on)."""
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return images * std + mean
