"""The FELT generator objective: contact detection plus value-weighted pressure intensity.

Implements the supplement's "Contact and Pressure Losses" (§ Generator Training and Metric
Definitions) term by term::

    L = L_contact + L_intensity + 0.05 L_bg + 0.05 L_shape
    L_contact = L_focal + 0.5 L_dice + 0.01 E[l^2]

Inputs are per-frame tactile images in the stored layout ``(B, 12, 64)``: the left finger pad is
columns 0-31, the right pad columns 32-63. Together they are the paper's 24x32 "canonical grid"
of 768 cells; every per-frame sum runs over all 768 cells. The one-cell dilation that defines the
boundary band and the background region is done per pad, so contact on one finger never leaks
across the left|right seam onto the other.

Choices the paper leaves open (documented, switchable through :class:`LossConfig`):

- Huber delta: the paper does not give one; we use torch's default ``delta=1.0``. Targets are
  normalised pressures (the contact-weight reference 0.3832 suggests values well below 1), so
  with delta 1 the intensity term is quadratic for almost every cell.
- ``E_{t,q in Omega_bg}`` in L_bg is one mean over all background cells of the batch (pooled over
  frames, not a mean of per-frame means); a batch with no background cell gives L_bg = 0.
- L_shape is the L1 norm of a frame's difference (a sum over its 768 cells), averaged over frames.
  It is applied to every frame exactly as written, including frames without contact: there the
  target distribution is 0 and the term equals ``sum(y_hat) / (sum(y_hat) + 1e-6)``, ~1 for any
  visibly nonzero prediction (a near-constant that carries almost no gradient); L_bg is what
  pushes such frames to zero.
- All terms are computed in float32, whatever dtype the network produced under autocast.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from feltcli.base.renamed_names import renamed_getattr
from feltcli.base.settings import field_names, reject_unknown

TACTILE_ROWS = 12
PAD_COLS = 32
TACTILE_COLS = 2 * PAD_COLS


@dataclass(frozen=True)
class LossConfig:
    """Loss constants; every default is the supplement's value (§ Contact and Pressure Losses)."""

    contact_eps: float = 0.01  # c = 1[y > eps_c]
    focal_alpha: float = 0.75  # alpha for contact cells, 1 - alpha for background
    focal_gamma: float = 2.0
    dice_weight: float = 0.5
    dice_smooth: float = 1.0  # the "+1" in numerator and denominator of the soft Dice
    logit_reg_weight: float = 0.01  # weight of E[l^2]
    contact_weight_scale: float = 4.0  # contact-cell weight 4.0 (y / 0.3832)^0.5
    contact_weight_ref: float = 0.3832
    contact_weight_power: float = 0.5
    band_weight: float = 2.0  # one-cell dilation band around contact
    background_weight: float = 0.25
    huber_delta: float = 1.0  # not given by the paper: torch's default (module docstring)
    bg_weight: float = 0.05  # weight of L_bg in the total
    shape_weight: float = 0.05  # weight of L_shape in the total
    shape_eps: float = 1e-6  # added to each frame's total energy before normalising

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> LossConfig:
        reject_unknown(values, field_names(cls), what="loss settings")
        return cls(**{k: float(v) for k, v in values.items()})


@dataclass
class LossTerms:
    """The total objective and each of its parts, all 0-dim tensors (``total`` carries the graph)."""

    total: Tensor
    contact: Tensor
    focal: Tensor
    dice: Tensor
    logit_reg: Tensor
    intensity: Tensor
    bg: Tensor
    shape: Tensor

    def as_floats(self) -> dict[str, float]:
        """Plain floats for logging (detached)."""
        return {f.name: float(getattr(self, f.name).detach()) for f in fields(self)}


def check_tactile_shape(name: str, x: Tensor) -> None:
    if x.ndim != 3 or tuple(x.shape[1:]) != (TACTILE_ROWS, TACTILE_COLS):
        raise ValueError(f"{name} must have shape (B, {TACTILE_ROWS}, {TACTILE_COLS}), got {tuple(x.shape)}")


def contact_labels(target: Tensor, eps: float = LossConfig.contact_eps) -> Tensor:
    """Binary contact labels ``c = 1[y > eps]`` as float (supplement eq. for ``c_{t,q}``)."""
    return (target > eps).to(target.dtype)


def dilate_pads(mask: Tensor) -> Tensor:
    """One-cell (3x3) binary dilation of a ``(B, 12, 64)`` mask, done per finger pad.

    Each 12x32 pad is dilated on its own, so a contact cell in column 31 (left pad edge) does not
    mark column 32 (the right pad's first column).
    """
    batch = mask.shape[0]
    pads = mask.reshape(batch, TACTILE_ROWS, 2, PAD_COLS).permute(0, 2, 1, 3)
    pads = pads.reshape(batch * 2, 1, TACTILE_ROWS, PAD_COLS).float()
    # max_pool2d pads with -inf, so border cells only see their real neighbours.
    dilated = F.max_pool2d(pads, kernel_size=3, stride=1, padding=1)
    dilated = dilated.reshape(batch, 2, TACTILE_ROWS, PAD_COLS).permute(0, 2, 1, 3)
    return dilated.reshape(batch, TACTILE_ROWS, TACTILE_COLS).to(mask.dtype)


def focal_loss(logits: Tensor, labels: Tensor, alpha: float = 0.75, gamma: float = 2.0) -> Tensor:
    """``E_{t,q}[alpha_t (1 - p_t)^gamma BCE(l, c)]`` (Lin et al.; supplement alpha 0.75, gamma 2)."""
    bce = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    prob = torch.sigmoid(logits)
    p_true = prob * labels + (1.0 - prob) * (1.0 - labels)
    alpha_t = alpha * labels + (1.0 - alpha) * (1.0 - labels)
    return (alpha_t * (1.0 - p_true).pow(gamma) * bce).mean()


def soft_dice_loss(logits: Tensor, labels: Tensor, smooth: float = 1.0) -> Tensor:
    """Soft Dice ``1 - (2 sum(p c) + 1) / (sum p + sum c + 1)`` per frame (768 cells), mean over frames."""
    prob = torch.sigmoid(logits).flatten(1)
    labels = labels.flatten(1)
    dice = (2.0 * (prob * labels).sum(1) + smooth) / (prob.sum(1) + labels.sum(1) + smooth)
    return (1.0 - dice).mean()


def logit_regularizer(logits: Tensor) -> Tensor:
    """``E_{t,q}[l^2]``: keeps contact logits from drifting to large magnitudes."""
    return logits.pow(2).mean()


def intensity_weights(target: Tensor, labels: Tensor, config: LossConfig = LossConfig()) -> Tensor:
    """Per-cell weights of the intensity loss.

    Contact cells ``4.0 (y / 0.3832)^0.5``; cells in the one-cell dilation of the contact mask but not
    in it (the boundary band) 2.0; all other cells 0.25.
    """
    band = dilate_pads(labels) * (1.0 - labels)
    contact_w = config.contact_weight_scale * (target.clamp(min=0.0) / config.contact_weight_ref).pow(
        config.contact_weight_power
    )
    weights = torch.where(labels > 0, contact_w, torch.full_like(target, config.background_weight))
    return torch.where(band > 0, torch.full_like(target, config.band_weight), weights)


def weighted_huber_loss(intensity: Tensor, target: Tensor, weights: Tensor, delta: float = 1.0) -> Tensor:
    """``E[w Huber(y_hat, y)] / E[w]``: the value-weighted Huber loss normalised by the mean weight."""
    huber = F.huber_loss(intensity, target, reduction="none", delta=delta)
    return (weights * huber).sum() / weights.sum()


def background_loss(intensity: Tensor, dilated_contact: Tensor) -> Tensor:
    """``E_{t,q in Omega_bg}[max(y_hat, 0)]`` over cells outside the dilated contact region (0 if none)."""
    background = 1.0 - dilated_contact
    count = background.sum()
    if count == 0:
        return intensity.sum() * 0.0  # keeps the graph (and the device) of the other terms
    return (intensity.clamp(min=0.0) * background).sum() / count


def shape_loss(intensity: Tensor, target: Tensor, eps: float = 1e-6) -> Tensor:
    """L1 between energy-normalised maps ``y_hat / (sum y_hat + eps)`` and ``y / (sum y + eps)``.

    The norm sums over a frame's 768 cells; the result is the mean over frames.
    """
    pred = intensity.flatten(1)
    true = target.flatten(1)
    pred_dist = pred / (pred.sum(1, keepdim=True) + eps)
    true_dist = true / (true.sum(1, keepdim=True) + eps)
    return (pred_dist - true_dist).abs().sum(1).mean()


def felt_loss(
    contact_logits: Tensor, intensity: Tensor, target: Tensor, config: LossConfig = LossConfig()
) -> LossTerms:
    """The full FELT objective for a batch of ``(B, 12, 64)`` predictions against tactile targets."""
    for name, x in (("contact_logits", contact_logits), ("intensity", intensity), ("target", target)):
        check_tactile_shape(name, x)
    if not contact_logits.shape == intensity.shape == target.shape:
        raise ValueError(
            "contact_logits, intensity and target must have the same batch size, got "
            f"{tuple(contact_logits.shape)}, {tuple(intensity.shape)}, {tuple(target.shape)}"
        )
    logits = contact_logits.float()
    intensity = intensity.float()
    target = target.detach().float()

    labels = contact_labels(target, config.contact_eps)
    focal = focal_loss(logits, labels, config.focal_alpha, config.focal_gamma)
    dice = soft_dice_loss(logits, labels, config.dice_smooth)
    logit_reg = logit_regularizer(logits)
    contact = focal + config.dice_weight * dice + config.logit_reg_weight * logit_reg

    weights = intensity_weights(target, labels, config)
    intensity_term = weighted_huber_loss(intensity, target, weights, config.huber_delta)
    bg = background_loss(intensity, dilate_pads(labels))
    shape = shape_loss(intensity, target, config.shape_eps)

    total = contact + intensity_term + config.bg_weight * bg + config.shape_weight * shape
    return LossTerms(
        total=total,
        contact=contact,
        focal=focal,
        dice=dice,
        logit_reg=logit_reg,
        intensity=intensity_term,
        bg=bg,
        shape=shape,
    )


__getattr__ = renamed_getattr(
    __name__, {"PANEL_COLS": "PAD_COLS", "dilate_panels": "dilate_pads"}
)  # the names of feltcli 0.2, deprecated
