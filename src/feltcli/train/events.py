"""What a training run reports while it runs (:class:`TrainEvent`) and when it ends (:class:`TrainResult`).

The core never prints: :func:`feltcli.train.loop.train` hands events to the caller's callback, and
``felt train`` (:mod:`feltcli.cli.train`) draws its bars and tables from them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from feltcli.base.plurals import counted


@dataclass
class TrainEvent:
    """Progress reported to the caller's callback (the CLI draws bars and tables from these)."""

    # "start" | "note" | "cache" | "epoch" | "step" | "validation" | "checkpoint" | "stopped" | "done"
    kind: str
    epoch: int = 0  # 0-based epoch in progress
    epochs: int = 0
    step: int = 0  # optimiser steps done in total
    total_steps: int = 0
    batch: int = 0  # batches done in this epoch
    batches: int = 0  # batches in this epoch
    frames_per_s: float = 0.0
    lr: float = 0.0
    losses: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    message: str = ""
    stop_step: int = 0  # "start": the step the run ends at (total_steps, or --max-steps when fewer)

    def start_words(self) -> str:
        """The "start" event's count: the steps that will run, the schedule's total beside a cap."""
        end = self.stop_step or self.total_steps
        words = f"{end - self.step} steps"
        if self.step:
            words += f" (steps {self.step + 1}..{end})"
        if end < self.total_steps:
            words += f", to --max-steps {end} of the schedule's {self.total_steps}"
        return words


NO_BETTER_THAN_ZEROS = "the model is no better than predicting all zeros"


def run_warnings(best_val: dict[str, float]) -> list[str]:
    """What ``felt train`` warns about its best validation, as ``summary.json`` records it (``warnings``)
    and ``felt augment`` reads it back: a model no better than all zeros."""
    best = best_val
    if best and "mae" in best and "zeros_mae" in best and best["mae"] >= best["zeros_mae"]:
        return [
            f"{NO_BETTER_THAN_ZEROS}: validation MAE {best['mae']:.5f}, "
            f"all-zeros MAE {best['zeros_mae']:.5f} (train longer, or check the data's pairing)"
        ]
    return []


@dataclass
class TrainResult:
    run_dir: Path
    status: str  # "done" or "stopped"
    steps: int
    epochs_done: int
    best_checkpoint: Path | None
    last_checkpoint: Path
    best_val: dict[str, float]
    last_val: dict[str, float]
    config: dict[str, Any]
    steps_per_epoch: int = 0
    batch_in_epoch: int = 0  # batches done of the epoch in progress (0: none begun)

    def progress_words(self) -> str:
        """How far the run went: "1008 steps, 8 epochs", "120 steps, 0.95 of epoch 1"."""
        words = f"{self.steps} steps"
        if self.batch_in_epoch and self.steps_per_epoch:
            part = f"{self.batch_in_epoch / self.steps_per_epoch:.2f} of epoch {self.epochs_done + 1}"
            done = f"{counted(self.epochs_done, 'epoch')} and " if self.epochs_done else ""
            return f"{words}, {done}{part}"
        return f"{words}, {counted(self.epochs_done, 'epoch')}"

    def warnings(self) -> list[str]:
        """Plain words where the best validation would mislead: a model no better than all zeros."""
        return run_warnings(self.best_val)

    def to_dict(self) -> dict[str, Any]:
        """The result as ``felt train --json`` writes it."""
        return {
            "warnings": self.warnings(),
            "status": self.status,
            "run_dir": str(self.run_dir),
            "steps": self.steps,
            "epochs_done": self.epochs_done,
            "best_checkpoint": str(self.best_checkpoint) if self.best_checkpoint else None,
            "last_checkpoint": str(self.last_checkpoint),
            "best_val": self.best_val,
            "last_val": self.last_val,
            "config": self.config,
        }
