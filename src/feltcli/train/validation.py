"""Validation of a generator run: the readouts it scores, the sums it adds up, the metrics it reports.

Tactile-image MAE and the supplement's frame accuracy (:func:`feltcli.eval.metrics.frame_pad_matches`,
the definition ``felt metrics`` uses) for the model and for the all-zeros predictor, and the mean
loss terms. :class:`ValidationSums` are sums over frames, so ranks that each validate a shard
all-reduce them and finish the same metrics (:mod:`feltcli.train.loop` under torchrun).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from feltcli.base.distributed import SINGLE_PROCESS, DistContext, all_reduce_sum
from feltcli.eval.metrics import frame_pad_matches
from feltcli.model.generator import FeltModel, GeneratorOutput, predicted_pressure
from feltcli.model.losses import LossConfig, LossTerms, felt_loss
from feltcli.train.config import autocast_context

LOSS_NAMES = ("total", "contact", "focal", "dice", "logit_reg", "intensity", "bg", "shape")


@dataclass(frozen=True)
class ModelInput:
    """What a run's batches feed the model, decided once per run: RGB images, or the encoder's tokens
    read from a feature cache (``--cache-features``), which skip the frozen encoder."""

    from_tokens: bool = False

    @property
    def key(self) -> str:
        """The batch entry (:class:`feltcli.train.data.TactileBatches`) that holds the input."""
        return "tokens" if self.from_tokens else "images"

    def tensor(
        self, batch: Mapping[str, torch.Tensor], device: torch.device, *, non_blocking: bool = False
    ) -> torch.Tensor:
        return batch[self.key].to(device, non_blocking=non_blocking)

    def forward(self, model: FeltModel, inputs: torch.Tensor) -> GeneratorOutput:
        return model.forward_tokens(inputs) if self.from_tokens else model(inputs)


READOUTS: tuple[tuple[str, float], ...] = (("expected", 0.5),) + tuple(
    ("gated", round(0.30 + 0.05 * i, 2)) for i in range(14)
)
"""The tactile-image readouts validation scores (``GeneratorConfig.pressure_readout`` and
``contact_threshold``): σ(logit)·intensity, and the intensity gated at σ(logit) ≥ 0.30 … 0.95. The
focal loss (α 0.75), soft Dice and logit penalty leave σ(logit) biased upwards and uncalibrated,
so the readout with the lowest validation MAE is chosen at every validation and stored with the
checkpoint (``readout``); :func:`feltcli.model.checkpoint.load_model` applies it."""


def readout_name(readout: str, threshold: float) -> str:
    return readout if readout == "expected" else f"{readout}@{threshold:.2f}"


def readout_args(calibration: Mapping[str, Any]) -> dict[str, Any]:
    return {"readout": calibration["pressure_readout"], "threshold": calibration["contact_threshold"]}


@dataclass
class ValidationSums:
    """What validation adds up over frames. Sums over disjoint shards of the validation frames add
    up to the sums over all of them, so ranks all-reduce these and finish the metrics alike."""

    losses: dict[str, float] = field(default_factory=dict)  # each batch's loss term × its frames
    frames: int = 0
    abs_error: float = 0.0  # |predicted - true| pressure, summed over cells
    abs_target: float = 0.0  # |true| pressure: the all-zeros predictor's absolute error
    cells: int = 0
    pads: int = 0
    pad_matches: int = 0  # pads whose predicted contact flag equals the true one
    zero_matches: int = 0  # pads without contact: what the all-zeros predictor gets right
    # per READOUTS entry: summed |readout image - true| and pads whose contact flag matches
    readout_abs_error: list[float] = field(default_factory=lambda: [0.0] * len(READOUTS))
    readout_pad_matches: list[int] = field(default_factory=lambda: [0] * len(READOUTS))

    def add_batch(
        self,
        terms: LossTerms,
        pressure: torch.Tensor,
        target: torch.Tensor,
        contact_logits: torch.Tensor | None = None,
        intensity: torch.Tensor | None = None,
    ) -> None:
        n = target.shape[0]
        for k, v in terms.as_floats().items():
            self.losses[k] = self.losses.get(k, 0.0) + float(v) * n
        self.frames += n
        self.abs_error += float((pressure - target).abs().sum())
        self.abs_target += float(target.abs().sum())
        self.cells += target.numel()
        truth = target.cpu().numpy()
        self.pad_matches += int(frame_pad_matches(pressure.cpu().numpy(), truth).sum())
        self.zero_matches += int(frame_pad_matches(np.zeros_like(truth), truth).sum())
        self.pads += 2 * n
        if contact_logits is not None and intensity is not None:
            for i, (readout, threshold) in enumerate(READOUTS):
                image = predicted_pressure(contact_logits.float(), intensity.float(), readout, threshold)
                self.readout_abs_error[i] += float((image - target).abs().sum())
                self.readout_pad_matches[i] += int(frame_pad_matches(image.cpu().numpy(), truth).sum())

    _COUNTS = ("frames", "cells", "pads", "pad_matches", "zero_matches")

    def vector(self) -> torch.Tensor:
        """Every sum in one float64 vector (counts stay exact up to 2**53), for an all-reduce."""
        values = [self.losses.get(k, 0.0) for k in LOSS_NAMES] + [self.abs_error, self.abs_target]
        values += [float(getattr(self, k)) for k in self._COUNTS]
        values += self.readout_abs_error + [float(m) for m in self.readout_pad_matches]
        return torch.tensor(values, dtype=torch.float64)

    @classmethod
    def from_vector(cls, vector: torch.Tensor) -> ValidationSums:
        values = vector.tolist()
        n, c, r = len(LOSS_NAMES), len(cls._COUNTS), len(READOUTS)
        sums = cls(
            dict(zip(LOSS_NAMES, values[:n], strict=True)), abs_error=values[n], abs_target=values[n + 1]
        )
        for k, v in zip(cls._COUNTS, values[n + 2 : n + 2 + c], strict=True):
            setattr(sums, k, round(v))
        rest = values[n + 2 + c :]
        sums.readout_abs_error = rest[:r]
        sums.readout_pad_matches = [round(v) for v in rest[r : 2 * r]]
        return sums

    def best_readout(self) -> int:
        """Index into READOUTS of the readout with the lowest MAE (the first on ties)."""
        return int(np.argmin(self.readout_abs_error))

    def all_reduced(self, dist: DistContext) -> ValidationSums:
        """The sums over every rank's shard."""
        if not dist.is_distributed:
            return self
        return self.from_vector(all_reduce_sum(dist, self.vector()))

    def metrics(self) -> dict[str, float]:
        result = {k: v / max(1, self.frames) for k, v in self.losses.items()} if self.frames else {}
        result.update(
            mae=self.abs_error / max(1, self.cells),
            frame_accuracy=self.pad_matches / max(1, self.pads),
            zeros_mae=self.abs_target / max(1, self.cells),
            zeros_frame_accuracy=self.zero_matches / max(1, self.pads),
            frames=float(self.frames),
        )
        if any(self.readout_abs_error):
            best = self.best_readout()
            result.update(
                readout_index=float(best),
                readout_mae=self.readout_abs_error[best] / max(1, self.cells),
                readout_frame_accuracy=self.readout_pad_matches[best] / max(1, self.pads),
            )
        return result


@torch.no_grad()
def evaluate(
    model: FeltModel,
    loader: Any,
    *,
    device: torch.device,
    precision: str,
    loss_config: LossConfig,
    inputs: ModelInput,
    dist: DistContext = SINGLE_PROCESS,
) -> dict[str, float]:
    """Validation losses, tactile-image MAE and frame accuracy, and the all-zeros predictor's.

    With several ranks each one evaluates its shard of the batches (whole batches, so every loss
    term is the one a single process computes) and the sums are all-reduced: every rank returns
    the metrics of all the validation frames.
    """
    sums = validation_sums(
        model, loader, device=device, precision=precision, loss_config=loss_config, inputs=inputs
    )
    return sums.all_reduced(dist).metrics()


@torch.no_grad()
def validation_sums(
    model: FeltModel,
    loader: Any,
    *,
    device: torch.device,
    precision: str,
    loss_config: LossConfig,
    inputs: ModelInput,
) -> ValidationSums:
    """The sums behind :func:`evaluate` over the batches of ``loader`` (this rank's shard)."""
    was_training = model.training
    model.eval()
    sums = ValidationSums()
    for batch in loader:
        target = batch["tactile"].to(device)
        with autocast_context(device, precision):
            out = inputs.forward(model, inputs.tensor(batch, device))
        terms = felt_loss(out.contact_logits, out.intensity, target, loss_config)
        sums.add_batch(terms, out.pressure.float(), target, out.contact_logits, out.intensity)
    model.train(was_training)
    return sums
