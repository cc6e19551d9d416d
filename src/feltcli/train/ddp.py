"""Training on several ranks (DistributedDataParallel) with the single-process run's loss and weights.

Each rank trains on its contiguous slice of every global batch; :func:`global_batch_loss` makes
the loss the global batch's (one small all-reduce per step, which also carries a stop request), DDP
averages the gradients, and the training forward runs as one module call (:class:`TrainForward`)
so that DDP sees it. One process takes the same path with :class:`LocalLoss`. Before the steps
(set-up, frame and feature caches) the ranks agree on a stop between the phases instead
(:func:`stop_between_phases`). A collective that fails because another rank died becomes one clear
error (:func:`peer_failures`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import torch
from torch import nn

from feltcli.base.cores import usable_cores
from feltcli.base.distributed import DistContext, PeerFailed, all_gather_object, all_reduce_sum, barrier
from feltcli.base.stop_signals import Interrupted, StopRequest
from feltcli.model.generator import FeltModel
from feltcli.model.losses import LossConfig, LossTerms, contact_labels, dilate_pads, intensity_weights
from feltcli.train.validation import ModelInput


def prepare_rank_process(dist: DistContext, device: torch.device) -> None:
    """Process settings for one rank of a torchrun run (nothing for one process)."""
    if not dist.is_distributed:
        return
    # a depthwise conv's gradient differs from DDP's bucket only in the stride of a size-1 dimension
    warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
    if device.type == "cpu" and os.environ.get("OMP_NUM_THREADS") == "1":
        # torchrun's default of one thread per process leaves cores idle on a CPU-only node
        torch.set_num_threads(max(1, usable_cores() // dist.local_world_size))


class TrainForward(nn.Module):
    """The training forward as one module call, for one process and, wrapped by :func:`wrap_in_ddp`,
    for several: DDP synchronises the gradients of what runs through its ``forward``
    (``forward_tokens`` called on the bare model would not be)."""

    def __init__(self, model: FeltModel, inputs: ModelInput):
        super().__init__()
        self.model, self.inputs = model, inputs

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.inputs.forward(self.model, inputs)
        return out.contact_logits, out.intensity

    def unused_parameters(self, device: torch.device) -> list[str]:
        """Trainable parameters without a gradient path: found with one frame of zeros (eval mode, so no
        random draws), without touching any ``.grad``."""
        cfg = self.model.encoder.config
        shape = (
            (1, cfg.num_patches, cfg.embed_dim)
            if self.inputs.from_tokens
            else (1, 3, cfg.img_size, cfg.img_size)
        )
        named = [(name, p) for name, p in self.named_parameters() if p.requires_grad]
        was_training = self.model.training
        self.model.eval()
        try:
            logits, intensity = self(torch.zeros(shape, device=device))
            grads = torch.autograd.grad(
                (logits.sum() + intensity.sum()), [p for _, p in named], allow_unused=True
            )
        finally:
            self.model.train(was_training)
        return [name for (name, _), grad in zip(named, grads, strict=True) if grad is None]


def wrap_in_ddp(forward: TrainForward, device: torch.device) -> nn.Module:
    """``forward`` in DistributedDataParallel: the model is wrapped once, and stays ``forward.model``."""
    # DDP waits for a gradient of every trainable parameter; those the forward never uses
    # (DINOv2's mask_token) are left out of its reduction.
    forward._ddp_params_and_buffers_to_ignore = forward.unused_parameters(device)
    return torch.nn.parallel.DistributedDataParallel(
        forward,
        device_ids=[device.index] if device.type == "cuda" else None,
        gradient_as_bucket_view=True,  # gradients live in DDP's buckets: no copy, no layout warning
    )


def global_batch_loss(
    terms: LossTerms,
    target: torch.Tensor,
    loss_config: LossConfig,
    dist: DistContext,
    flags: Sequence[float] = (),
) -> tuple[torch.Tensor, dict[str, float], list[float]]:
    """This rank's loss to backpropagate, the global batch's loss terms, and ``flags`` summed over ranks.

    Focal, Dice, logit and shape terms are means over frames (or cells) of equal rank slices, so
    their mean over ranks is the global batch's value. The intensity and background terms are
    ratios of sums over the whole batch (weighted Huber / weight sum, background intensity /
    background cells); each rank's term is rescaled by its share ``R · d_r / D`` of the
    denominator, so that DDP's mean of the ranks' gradients is the gradient of the global loss.
    One all-reduce of a few numbers per step, before ``backward`` (so every rank agrees on a
    non-finite loss and on a stop request).
    """
    world = dist.world_size
    target = target.detach().float()
    labels = contact_labels(target, loss_config.contact_eps)
    weight_sum = intensity_weights(target, labels, loss_config).sum()
    background_cells = (1.0 - dilate_pads(labels)).sum()
    local = (
        torch.stack(
            [
                weight_sum,
                background_cells,
                terms.intensity.detach() * weight_sum,
                terms.bg.detach() * background_cells,
                terms.focal.detach(),
                terms.dice.detach(),
                terms.logit_reg.detach(),
                terms.contact.detach(),
                terms.shape.detach(),
            ]
        )
        .double()
        .cpu()
    )
    summed = all_reduce_sum(dist, torch.cat([local, torch.tensor(list(flags), dtype=torch.float64)]))
    w_all, bg_all, intensity_x_w, bg_x_cells, focal, dice, logit_reg, contact, shape = summed[:9].tolist()
    intensity = intensity_x_w / w_all
    bg = bg_x_cells / bg_all if bg_all > 0 else 0.0
    contact, shape = contact / world, shape / world
    total = contact + intensity + loss_config.bg_weight * bg + loss_config.shape_weight * shape
    logged = {
        "total": total,
        "contact": contact,
        "focal": focal / world,
        "dice": dice / world,
        "logit_reg": logit_reg / world,
        "intensity": intensity,
        "bg": bg,
        "shape": shape,
    }
    intensity_scale = float(weight_sum) * world / w_all
    bg_scale = float(background_cells) * world / bg_all if bg_all > 0 else 0.0
    loss = (
        terms.contact
        + terms.intensity * intensity_scale
        + loss_config.bg_weight * terms.bg * bg_scale
        + loss_config.shape_weight * terms.shape
    )
    return loss, logged, summed[9:].tolist()


@contextlib.contextmanager
def peer_failures(dist: DistContext, step: Callable[[], int]) -> Any:
    """A collective that fails (another rank died or stopped answering) becomes one clear error."""
    try:
        yield
    except RuntimeError as exc:
        if not dist.is_distributed or not _is_collective_failure(exc):
            raise
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PeerFailed(
            f"{dist.describe()}: lost contact with another rank after step {step()} ({detail})",
            hint="torchrun names the rank that failed; --resume continues from last.pt",
        ) from exc


_COLLECTIVE_FAILURES = ("gloo", "nccl", "connection reset", "connection closed", "timed out", "timeout")


def _is_collective_failure(exc: RuntimeError) -> bool:
    """Gloo reports a lost peer as a plain RuntimeError ("[...gloo/transport/tcp/pair.cc] Read error
    ... Connection reset by peer"); torch's own are DistError. Anything else is a bug."""
    text = str(exc).lower()
    return isinstance(exc, torch.distributed.DistError) or any(s in text for s in _COLLECTIVE_FAILURES)


def agreed_stop_signal(stop: StopRequest, dist: DistContext) -> int | None:
    """The stop signal any rank was sent (the lowest such rank's), the same answer on every rank; None
    when none was. Several ranks: a collective (every rank calls it at the same point of the run)."""
    mine = stop.signum if stop.requested else None
    return next((signum for signum in all_gather_object(dist, mine, patient=True) if signum), None)


def stop_between_phases(stop: StopRequest, dist: DistContext, *, resumable: bool) -> None:
    """Raise :class:`Interrupted` on every rank when a stop reached any of them, with one signal (so
    one exit code) for all: a stop before the steps ends every rank at the same phase, none left
    waiting in a collective of the next one. One process: :meth:`StopRequest.check`."""
    if not dist.is_distributed:
        stop.check(resumable=resumable)
        return
    signum = agreed_stop_signal(stop, dist)
    if signum is not None:
        raise Interrupted(signum, resumable=resumable)


@contextlib.contextmanager
def leaving_together(dist: DistContext) -> Iterator[None]:
    """A stop (which every rank agreed on, so every rank meets it) leaves the block on every rank
    only once all are there: no rank exits, and has torchrun stop the others, while rank 0 still
    saves or cleans up the run folder and holds its lock. The first rank out makes torchrun send
    the others SIGTERM: a stopped rank on its way out ignores it, so that it exits with the stop's
    code (128 + the signal) like the others, not killed by a second signal."""
    try:
        yield
    except Interrupted:
        if dist.is_distributed and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        barrier(dist)
        raise


class LocalLoss:
    """One process: the batch's own loss; a stop request is read once the step is done."""

    def __init__(self, loss_config: LossConfig):
        self.loss_config = loss_config

    def __call__(
        self, terms: LossTerms, target: torch.Tensor, stop: StopRequest
    ) -> tuple[torch.Tensor, dict[str, float], int]:
        return terms.total, terms.as_floats(), target.shape[0]

    def stop_agreed(self, stop: StopRequest) -> bool:
        return stop.requested


class GlobalLoss(LocalLoss):
    """Several ranks: the global batch's loss (:func:`global_batch_loss`), whose one all-reduce also
    makes the ranks agree on a stop request before ``backward``."""

    def __init__(self, loss_config: LossConfig, dist: DistContext):
        super().__init__(loss_config)
        self.dist, self._agreed = dist, False

    def __call__(
        self, terms: LossTerms, target: torch.Tensor, stop: StopRequest
    ) -> tuple[torch.Tensor, dict[str, float], int]:
        loss, logged, flags = global_batch_loss(
            terms, target, self.loss_config, self.dist, [float(stop.requested)]
        )
        self._agreed = flags[0] > 0
        return loss, logged, target.shape[0] * self.dist.world_size

    def stop_agreed(self, stop: StopRequest) -> bool:
        return self._agreed
