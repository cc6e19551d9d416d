"""LPIPS (AlexNet, v0.1) for tactile images, written in the project.

Learned Perceptual Image Patch Similarity (Zhang et al. 2018), as the paper uses it (supplement,
"Tactile Prediction Metrics", "LPIPS": "we repeat the channel three times and bilinearly upsample
before applying the LPIPS network"). The network is the reference ``lpips.LPIPS(net="alex",
version="0.1")``:

1. inputs in [-1, 1] go through the scaling layer ``(x - shift) / scale`` with
   ``shift = (-0.030, -0.088, -0.188)``, ``scale = (0.458, 0.448, 0.450)``;
2. the torchvision AlexNet ``features`` trunk gives the five ReLU outputs (64, 192, 384, 256,
   256 channels);
3. each feature map is unit-normalised over channels (``x / (||x||_2 + 1e-10)``), the two
   images' maps are subtracted and squared;
4. a 1×1 convolution without bias per layer (the v0.1 "linear heads") maps it to one channel,
   which is averaged over space; the five layer values are summed.

Weights are never downloaded and never random: the trunk comes from torchvision's
``alexnet-owt-7be5be79.pth`` (``--lpips-weights`` or the torch hub cache folder), the heads from
LPIPS's ``weights/v0.1/alex.pth`` (``--lpips-heads`` or an installed ``lpips`` package's folder,
found without importing it). :func:`load_lpips_scorer` returns ``(None, reason)`` when either is
missing, so the caller reports LPIPS as unavailable.

Tactile preprocessing (ours; the paper names no size): values clipped to [0, 1] (predictions can
overshoot; the sensor range is [0, 1]), mapped to [-1, 1] by ``2x - 1``, repeated to three
channels and bilinearly upsampled (``align_corners=False``) from 12×64 to 48×256: each cell becomes
a 4×4 pixel block, the aspect ratio is kept exactly, and AlexNet's stride-4 first layer sees one
cell per step. AlexNet needs at least 31 pixels per side for its third layer to exist.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from feltcli.base.defaults import LPIPS_SIZE as DEFAULT_LPIPS_SIZE
from feltcli.base.errors import CheckpointError, ConfigError

ALEXNET_FILENAME = "alexnet-owt-7be5be79.pth"
LPIPS_HEADS_RELATIVE = Path("weights") / "v0.1" / "alex.pth"
LPIPS_CHANNELS: tuple[int, ...] = (64, 192, 384, 256, 256)
LPIPS_SHIFT = (-0.030, -0.088, -0.188)
LPIPS_SCALE = (0.458, 0.448, 0.450)
MIN_LPIPS_SIDE = 31
NORMALIZE_EPS = 1e-10
# torchvision AlexNet `features` indices of the five convolutions and of the ReLUs LPIPS taps.
_CONV_INDICES = (0, 3, 6, 8, 10)
_TAP_INDICES = (1, 4, 7, 9, 11)


class AlexNetFeatures(nn.Module):
    """torchvision's ``AlexNet.features`` up to the fifth ReLU; keys ``features.{0,3,6,8,10}.*``."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, kernel_size=11, stride=4, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.Conv2d(64, 192, kernel_size=5, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.Conv2d(192, 384, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(384, 256, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(256, 256, kernel_size=3, padding=1),
            nn.ReLU(),
        )

    def forward(self, x: Tensor) -> list[Tensor]:
        taps = []
        for index, layer in enumerate(self.features):
            x = layer(x)
            if index in _TAP_INDICES:
                taps.append(x)
        return taps


def unit_normalize(features: Tensor, eps: float = NORMALIZE_EPS) -> Tensor:
    """Divide each spatial position's feature vector by its L2 norm (over channels), as LPIPS does."""
    return features / (features.pow(2).sum(dim=1, keepdim=True).sqrt() + eps)


class Lpips(nn.Module):
    """LPIPS v0.1 with the AlexNet trunk: ``forward(x0, x1)`` → ``(B,)`` distances for inputs in [-1, 1]."""

    def __init__(self) -> None:
        super().__init__()
        self.trunk = AlexNetFeatures()
        self.heads = nn.ModuleList(nn.Conv2d(c, 1, kernel_size=1, bias=False) for c in LPIPS_CHANNELS)
        self.register_buffer("shift", torch.tensor(LPIPS_SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(LPIPS_SCALE).view(1, 3, 1, 1))

    def layer_distances(self, x0: Tensor, x1: Tensor) -> Tensor:
        """Per-layer contributions ``(B, 5)``; their sum is the LPIPS distance."""
        feats0 = self.trunk((x0 - self.shift) / self.scale)
        feats1 = self.trunk((x1 - self.shift) / self.scale)
        # The 1x1 head and the spatial mean are both linear, so they commute: averaging the squared
        # differences first gives the reference's value without running the head over every position.
        per_layer = [
            (unit_normalize(f0) - unit_normalize(f1)).pow(2).mean(dim=(2, 3)) @ head.weight.view(-1, 1)
            for head, f0, f1 in zip(self.heads, feats0, feats1, strict=True)
        ]
        return torch.cat(per_layer, dim=1)

    def forward(self, x0: Tensor, x1: Tensor) -> Tensor:
        return self.layer_distances(x0, x1).sum(dim=1)


# ---------------------------------------------------------------------------------------- weights
def default_alexnet_path() -> Path:
    """Where torch keeps hub downloads: ``$TORCH_HOME/hub/checkpoints/alexnet-owt-7be5be79.pth``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_FILENAME


def installed_lpips_heads_path() -> Path | None:
    """``weights/v0.1/alex.pth`` inside an installed ``lpips`` package, located without importing it."""
    spec = importlib.util.find_spec("lpips")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))) / LPIPS_HEADS_RELATIVE


def _load_state_dict(path: Path, what: str) -> dict[str, Tensor]:
    if not path.is_file():
        raise CheckpointError(f"{what} file not found", path=path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"not a torch weights file ({type(exc).__name__}: {exc})", path=path) from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(f"not a state dict of tensors ({what})", path=path)
    return state


def _check_and_take(
    state: dict[str, Tensor], expected: dict[str, tuple[int, ...]], path: Path, what: str
) -> dict:
    missing = [k for k in expected if k not in state]
    if missing:
        raise CheckpointError(
            f"is not {what}: missing keys {', '.join(missing[:4])}"
            + (f" (+{len(missing) - 4} more)" if len(missing) > 4 else ""),
            path=path,
        )
    wrong = [
        f"{k} {tuple(state[k].shape)} != {shape}"
        for k, shape in expected.items()
        if tuple(state[k].shape) != shape
    ]
    if wrong:
        raise CheckpointError(f"is not {what}: shape mismatch {'; '.join(wrong[:3])}", path=path)
    return {k: state[k].float() for k in expected}


def load_lpips(alexnet_path: Path, heads_path: Path) -> Lpips:
    """An :class:`Lpips` in eval mode with the torchvision AlexNet trunk and the v0.1 linear heads.

    Any missing key or wrong shape → :class:`CheckpointError` naming the file and the first keys.
    """
    model = Lpips()
    trunk_expected = {
        k: tuple(v.shape) for k, v in model.trunk.state_dict().items()
    }  # features.{0,3,6,8,10}.*
    trunk_state = _check_and_take(
        _load_state_dict(alexnet_path, "AlexNet weights"),
        trunk_expected,
        alexnet_path,
        f"torchvision AlexNet weights ({ALEXNET_FILENAME})",
    )
    heads_expected = {f"lin{i}.model.1.weight": (1, c, 1, 1) for i, c in enumerate(LPIPS_CHANNELS)}
    heads_state = _check_and_take(
        _load_state_dict(heads_path, "LPIPS heads"),
        heads_expected,
        heads_path,
        "LPIPS v0.1 AlexNet heads (alex.pth)",
    )
    model.trunk.load_state_dict(trunk_state)
    for i, head in enumerate(model.heads):
        head.weight.data.copy_(heads_state[f"lin{i}.model.1.weight"])
    return model.eval().requires_grad_(False)


def tactile_to_lpips_input(
    tactile: np.ndarray | Tensor, size: tuple[int, int] = DEFAULT_LPIPS_SIZE
) -> Tensor:
    """``(B, H, W)`` tactile in [0, 1] → ``(B, 3, *size)`` in [-1, 1]: clip, 2x-1, 3 channels, bilinear."""
    x = torch.as_tensor(np.asarray(tactile, dtype=np.float32) if isinstance(tactile, np.ndarray) else tactile)
    x = (2.0 * x.float().clamp(0.0, 1.0) - 1.0).unsqueeze(1)
    if tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    return x.expand(-1, 3, -1, -1)


@dataclass
class LpipsScorer:
    """Scores tactile batches with a loaded :class:`Lpips`; ``distances(pred, gt)`` → ``(N,)`` numpy."""

    model: Lpips
    size: tuple[int, int] = DEFAULT_LPIPS_SIZE
    device: str = "cpu"
    batch_size: int = 256
    alexnet_path: str = ""
    heads_path: str = ""

    def __post_init__(self) -> None:
        if min(self.size) < MIN_LPIPS_SIDE:
            raise ConfigError(
                f"LPIPS input size {self.size[0]}x{self.size[1]} is too small",
                hint=f"AlexNet needs at least {MIN_LPIPS_SIDE} pixels per side",
            )
        self.model = self.model.to(self.device)

    @property
    def settings(self) -> dict[str, Any]:
        return {
            "net": "alex",
            "version": "0.1",
            "size": list(self.size),
            "input": "clip to [0,1], 2x-1, 3 channels, bilinear (align_corners=False)",
            "alexnet_weights": self.alexnet_path,
            "heads": self.heads_path,
        }

    @torch.inference_mode()
    def distances(self, pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
        out = np.empty(len(gt), dtype=np.float64)
        for lo in range(0, len(gt), self.batch_size):
            hi = min(lo + self.batch_size, len(gt))
            x0 = tactile_to_lpips_input(pred[lo:hi], self.size).to(self.device)
            x1 = tactile_to_lpips_input(gt[lo:hi], self.size).to(self.device)
            out[lo:hi] = self.model(x0, x1).double().cpu().numpy()
        return out


def load_lpips_scorer(
    alexnet_weights: str | os.PathLike[str] | None = None,
    heads: str | os.PathLike[str] | None = None,
    *,
    size: tuple[int, int] = DEFAULT_LPIPS_SIZE,
    device: str = "cpu",
    batch_size: int = 256,
) -> tuple[LpipsScorer | None, str]:
    """``(scorer, "ok")``, or ``(None, reason)`` when a weights file is not found in its default place.

    A path given explicitly that is missing or wrong raises :class:`CheckpointError` instead: the
    user asked for that file. A default-location file that exists but is broken raises too.
    """
    if alexnet_weights is not None:
        alexnet_path = Path(alexnet_weights)
    else:
        alexnet_path = default_alexnet_path()
        if not alexnet_path.is_file():
            return None, (
                f"AlexNet weights not found at {alexnet_path} (pass --lpips-weights PATH to "
                f"torchvision's {ALEXNET_FILENAME})"
            )
    if heads is not None:
        heads_path = Path(heads)
    else:
        found = installed_lpips_heads_path()
        if found is None or not found.is_file():
            where = "no 'lpips' package is installed" if found is None else f"{found} does not exist"
            return (
                None,
                f"LPIPS v0.1 heads not found ({where}; pass --lpips-heads PATH to "
                "lpips' weights/v0.1/alex.pth)",
            )
        heads_path = found
    model = load_lpips(alexnet_path, heads_path)
    scorer = LpipsScorer(model, size, device, batch_size, str(alexnet_path), str(heads_path))
    return scorer, "ok"
