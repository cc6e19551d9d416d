"""Training the FELT generator: the resumable training loop.

What a run depends on (presets, :class:`RunConfig`) is :mod:`feltcli.train.config`; what validation
adds up and reports is :mod:`feltcli.train.validation`. The ``paper`` preset is the supplement's protocol:
validation every 2 epochs on the EMA model (torch ``AveragedModel``), the checkpoint with the lowest
validation tactile-image MAE kept as ``best.pt``.

A run reads at one level in :func:`_run`: split and model (:class:`_Training`), restore, feature
cache (:mod:`feltcli.train.feature_cache`) and input kind, epochs of steps (:meth:`_Training._step`,
one path for one and for several processes), validate and calibrate, save. The loop's position and
what validation found are one :class:`LoopState`. What the run folder holds and how a new run takes
it over is :mod:`feltcli.train.run_folder`; starting or resuming (exactly) is
:mod:`feltcli.train.resume`; the optimiser and schedule are :mod:`feltcli.train.optim`; a stop
signal (Ctrl-C, SIGTERM, SIGUSR1) is :mod:`feltcli.base.stop_signals`. ``<runs>/latest`` points at the
newest run (see :mod:`feltcli.model.checkpoint`).

Several processes (``torchrun --nproc-per-node N -m feltcli train ...``, see ``docs/scaling.md``)
train one run with DistributedDataParallel (:mod:`feltcli.train.ddp`): ``batch_size`` is the global
batch, each rank reads its contiguous slice of the batches one process would read, the loss is the
global batch's (:func:`~feltcli.train.ddp.global_batch_loss`), validation sums are all-reduced
(:class:`ValidationSums`), and rank 0 alone writes the run folder, so the run equals a
single-process one up to reduction order.
"""

from __future__ import annotations

import functools
import math
import os
import signal
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from feltcli.base.disk_space import check_free_space
from feltcli.base.distributed import (
    SINGLE_PROCESS,
    DistContext,
    ReportedByRankZero,
    rank_device,
    run_everywhere,
)
from feltcli.base.errors import FeltError
from feltcli.base.output_errors import NothingToResume, output_failure_in
from feltcli.base.outputs import check_no_overlap
from feltcli.base.plurals import counted
from feltcli.base.stop_signals import Interrupted, StopRequest
from feltcli.base.write_lock import write_lock
from feltcli.frames.cleanup import load_validity_mask
from feltcli.model.checkpoint import save_checkpoint, update_latest
from feltcli.model.generator import ABLATIONS, FeltModel, build_model
from feltcli.model.inference import autocast_dtype, check_device_precision, resolve_device
from feltcli.model.losses import felt_loss
from feltcli.train.config import (
    CONFIG_SECTIONS,
    PRECISIONS,
    PRESETS,
    RUNTIME_FIELDS,
    RunConfig,
    TrainConfig,
    apply_overrides,
    autocast_context,
    load_config_file,
    preset_config,
    without_runtime,
)
from feltcli.train.data import (
    BatchPlan,
    DecodedFrames,
    FrameSet,
    TactileBatches,
    check_global_batch,
    decode_frames,
    decoded_frames_bytes,
    make_loader,
    split_by_episode,
    training_cameras,
)
from feltcli.train.ddp import (
    GlobalLoss,
    LocalLoss,
    TrainForward,
    global_batch_loss,
    leaving_together,
    peer_failures,
    stop_between_phases,
    wrap_in_ddp,
)
from feltcli.train.events import TrainEvent, TrainResult, run_warnings
from feltcli.train.feature_cache import CacheSettings, build_feature_caches, feature_cache_bytes_to_write
from feltcli.train.optim import build_optimizer, lr_factor, parameter_groups
from feltcli.train.resume import open_run
from feltcli.train.run_folder import (
    METRIC_COLUMNS,
    RUN_FILES,
    MetricsLog,
    discard_unstarted_run,
    finish_run_dir,
    prepare_run_dir,
    write_run_json,
)
from feltcli.train.validation import (
    LOSS_NAMES,
    READOUTS,
    ModelInput,
    ValidationSums,
    evaluate,
    readout_args,
    readout_name,
    validation_sums,
)


class _Mean:
    """Frame-weighted running means of named values."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.count = 0

    def add(self, values: Mapping[str, float], n: int) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + float(v) * n
        self.count += n

    def means(self) -> dict[str, float]:
        return {k: v / max(1, self.count) for k, v in self.sums.items()}


def train(
    config: RunConfig | None,
    data: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    val_data: Sequence[str | os.PathLike[str]] = (),
    encoder_weights: str | os.PathLike[str] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    on_event: Callable[[TrainEvent], None] | None = None,
    dist: DistContext = SINGLE_PROCESS,
) -> TrainResult:
    """Train (or resume) a generator run in ``out_dir`` on the replay buffers ``data``.

    With ``resume`` the run's own config is used and training continues from ``last.pt``;
    ``config`` may then be None or must equal it except for :data:`RUNTIME_FIELDS` (stopping point,
    workers, device), which it sets. Progress goes to ``on_event``; nothing is printed.

    ``dist`` (from :func:`feltcli.base.distributed.setup` under torchrun) makes this one rank of a
    DistributedDataParallel run: every rank trains on its slice of each global batch
    (``batch_size`` frames in all, split evenly), validates its shard of the validation batches,
    and keeps identical weights, EMA and optimiser; rank 0 alone checks and writes the run folder.
    The result equals a single-process run's up to floating-point reduction order.
    """
    emit = on_event or _ignore_event
    out_dir = Path(out_dir)
    check_no_overlap(out_dir, [*data, *val_data, encoder_weights], what="run folder")
    data_paths = [str(Path(p).resolve()) for p in data]
    val_paths = [str(Path(p).resolve()) for p in val_data]
    # one writer per run folder; on a stop every rank waits for rank 0 to let go of it
    with leaving_together(dist), write_lock(out_dir, "felt train", dist), StopRequest() as stop:
        try:
            config, state = open_run(
                config, out_dir, data_paths, val_paths, resume=resume, overwrite=overwrite, dist=dist
            )
            stop_between_phases(stop, dist, resumable=resume)
            return _train_on(config, data_paths, val_paths, out_dir, state, encoder_weights, emit, dist, stop)
        except Interrupted as stopped:
            if not stopped.resumable and not resume and dist.is_main:
                discard_unstarted_run(out_dir, overwrote=overwrite)  # a plain re-run starts it again
            raise
        except Exception as failed:  # a full disk before the first last.pt: nothing to --resume
            unstarted = not resume and dist.is_main and not (out_dir / "last.pt").is_file()
            if unstarted and output_failure_in(failed) and _discarded(out_dir, overwrote=overwrite):
                raise NothingToResume(out_dir) from failed  # the CLI says: start again
            raise


def _tensor_bytes(tensors: Iterable[torch.Tensor]) -> int:
    return sum(t.numel() * t.element_size() for t in tensors if isinstance(t, torch.Tensor))


def _discarded(out_dir: Path, *, overwrote: bool) -> bool:
    """Whether what a new run wrote before failing is removed (and a replaced run put back), so that
    the same command starts it again; False when even that fails (the disk's own error stands)."""
    try:
        discard_unstarted_run(out_dir, overwrote=overwrote)
    except OSError:
        return False
    return True


def _train_on(
    config: RunConfig,
    data_paths: list[str],
    val_paths: list[str],
    out_dir: Path,
    state: dict[str, Any] | None,
    encoder_weights: str | os.PathLike[str] | None,
    emit: Callable[[TrainEvent], None],
    dist: DistContext,
    stop: StopRequest,
) -> TrainResult:
    """The run opened: its device and determinism set for the run, then its phases."""
    tc = config.train

    device = resolve_device(tc.device)
    check_device_precision(device, tc.precision)
    if dist.is_distributed:
        device = torch.device(rank_device(str(device), dist))
    deterministic_before = torch.are_deterministic_algorithms_enabled()
    if tc.deterministic:
        torch.use_deterministic_algorithms(True)
    try:
        return _run(config, data_paths, val_paths, out_dir, device, state, encoder_weights, emit, dist, stop)
    finally:
        torch.use_deterministic_algorithms(deterministic_before)


def _ignore_event(event: TrainEvent) -> None:
    """The callback of a caller that asked for no events."""


def _run(
    config: RunConfig,
    data_paths: list[str],
    val_paths: list[str],
    out_dir: Path,
    device: torch.device,
    state: dict[str, Any] | None,
    encoder_weights: str | os.PathLike[str] | None,
    emit: Callable[[TrainEvent], None],
    dist: DistContext = SINGLE_PROCESS,
    stop: StopRequest | None = None,
) -> TrainResult:
    """Training in its phases: data and model, restore, (feature cache), epochs of steps, finish.

    A stop signal before the steps ends the run between phases (or between blocks of the frame and
    feature caches) with :class:`Interrupted`; during the steps, after the step in progress."""
    stop = stop or StopRequest()
    resumed = state is not None
    run = _Training(config, data_paths, val_paths, out_dir, device, emit, dist, stop)
    stop_between_phases(stop, dist, resumable=resumed)  # every rank stops at the same phase
    run.build_model(encoder_weights if state is None else None, resumed=resumed)
    if state is not None:
        run.restore(state)
    run.open_log(resumed=resumed)
    run.check_space(resumed=resumed)
    stop_between_phases(stop, dist, resumable=resumed)
    run.prepare_inputs()
    stop_between_phases(stop, dist, resumable=resumed)
    return run.train_epochs(validate_first=state is None and config.train.val_at_start)


@dataclass
class LoopState:
    """Where the loop stands and what validation found: what ``last.pt`` holds besides module states
    (as Diffusion Policy's workspace collects what it checkpoints), under the keys it always had."""

    calibration: dict[str, Any]  # the readout the model uses: pressure_readout, contact_threshold
    step: int = 0  # optimiser steps done in total
    epoch: int = 0  # 0-based epoch in progress
    batch_in_epoch: int = 0  # batches of that epoch done
    best_mae: float = math.inf
    best_val: dict[str, float] = field(default_factory=dict)
    last_val: dict[str, float] = field(default_factory=dict)

    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "best_val_mae": self.best_mae,
            "best_val": self.best_val,
            "last_val": self.last_val,
            "readout": self.calibration,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.calibration = dict(state.get("readout") or self.calibration)
        self.step, self.epoch = int(state["step"]), int(state["epoch"])
        self.batch_in_epoch = int(state["batch_in_epoch"])
        self.best_mae = float(state.get("best_val_mae", math.inf))
        self.best_val = dict(state.get("best_val", {}))
        self.last_val = dict(state.get("last_val", {}))


class _Training:
    """One run (or one rank of it) from its data to its last checkpoint; see :func:`_run` for the order."""

    def __init__(
        self,
        config: RunConfig,
        data_paths: list[str],
        val_paths: list[str],
        out_dir: Path,
        device: torch.device,
        emit: Callable[[TrainEvent], None],
        dist: DistContext,
        stop: StopRequest,
    ):
        self.config, self.tc, self.out_dir, self.device, self.emit, self.dist = (
            config, config.train, out_dir, device, emit, dist,
        )  # fmt: skip
        self.stop = stop
        self.data_paths, self.val_paths = data_paths, val_paths
        self.train_frames, self.val_frames, self.mask, self.resolved = self._split()
        self.steps_per_epoch = BatchPlan.batches_per_epoch(
            len(self.train_frames), self.tc.batch_size, shuffle=True
        )
        self.total_steps = self.steps_per_epoch * self.tc.epochs
        self.loop = LoopState(
            {
                "pressure_readout": config.generator.pressure_readout,
                "contact_threshold": config.generator.contact_threshold,
            }
        )
        self.log: MetricsLog | None = None
        self.pin = device.type == "cuda"
        self.inputs = ModelInput()
        self.cache_paths: list[Path] | None = None
        self.loss = GlobalLoss(config.loss, dist) if dist.is_distributed else LocalLoss(config.loss)
        self.validated_at_step = -1  # the step of this process's last validation

    # ------------------------------------------------------------------ phases
    def _split(self) -> tuple[FrameSet, FrameSet, np.ndarray | None, dict[str, Any]]:
        """The episode split (refusals reported once), and ``config.json`` for a new run."""
        train_frames, val_frames, frame_shape, mask, skipped = run_everywhere(self.dist, self._split_on_rank)
        resolved = self.config.to_dict()
        resolved["data"] = {
            "train_stores": self.data_paths,
            "val_stores": self.val_paths,
            "frame_size": int(frame_shape[0]),
            "frame_shape": list(frame_shape),
            "train_frames": len(train_frames),
            "val_frames": len(val_frames),
            "split": {"train": train_frames.describe(), "val": val_frames.describe()},
            "cameras": [pair.camera for pair in train_frames.cameras],
        }
        self.skipped_cameras = skipped
        if skipped:
            resolved["data"]["skipped_cameras"] = list(skipped)
        return train_frames, val_frames, mask, resolved

    def _split_on_rank(
        self,
    ) -> tuple[FrameSet, FrameSet, tuple[int, ...], np.ndarray | None, tuple[int, ...]]:
        """This rank's split, frame shape, validity mask and the cameras it skips (every rank
        computes the same)."""
        tc = self.tc
        frames = split_by_episode(
            self.data_paths,
            val_stores=self.val_paths,
            val_fraction=tc.val_fraction,
            seed=tc.seed,
            rgb_key=tc.rgb_key,
            tactile_key=tc.tactile_key,
            cameras=tc.cameras,
        )
        skipped: tuple[int, ...] = ()
        if tc.cameras is None:
            stores = [*self.data_paths, *self.val_paths]
            skipped = training_cameras(stores, rgb_key=tc.rgb_key, tactile_key=tc.tactile_key)[1]
        if self.dist.is_distributed:
            check_global_batch(len(frames[0]), tc.batch_size, self.dist.world_size)
        mask = load_validity_mask(tc.validity_mask, frames[2][:2]) if tc.validity_mask else None
        return (*frames, mask, skipped)

    def build_model(self, encoder_weights: str | os.PathLike[str] | None, *, resumed: bool) -> None:
        """The model, its EMA, the optimiser and the schedule (seeded: a new run's weights are a function
        of the seed). A resumed run's encoder comes from ``last.pt``, so it reads no weights file."""
        tc = self.tc
        if not resumed and self.dist.is_main:
            write_run_json(self.out_dir, "config.json", self.resolved)
        torch.manual_seed(tc.seed)
        # a missing weights file is reported once
        self.model = run_everywhere(self.dist, functools.partial(self._new_model, encoder_weights, resumed))
        self.ema_target: nn.Module = self.model.generator if tc.freeze_encoder else self.model
        self.ema = AveragedModel(
            self.ema_target, multi_avg_fn=get_ema_multi_avg_fn(tc.ema_decay), use_buffers=True
        )
        eval_model = (
            FeltModel(self.model.encoder, self.ema.module, freeze_encoder=True)
            if tc.freeze_encoder
            else self.ema.module
        )
        assert isinstance(eval_model, FeltModel)
        self.eval_model = eval_model
        self.optimizer, self.scheduler = build_optimizer(
            self.model,
            lr=tc.lr,
            weight_decay=tc.weight_decay,
            warmup_steps=round(tc.warmup_epochs * self.steps_per_epoch),
            total_steps=self.total_steps,
            min_lr_ratio=tc.min_lr_ratio,
        )
        # fp16 gradients underflow without loss scaling; disabled (a pass-through) for bf16 and fp32
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=tc.precision == "fp16")

    def _new_model(self, encoder_weights: str | os.PathLike[str] | None, resumed: bool) -> FeltModel:
        config = self.config
        return build_model(
            config.encoder,
            config.generator,
            freeze_encoder=self.tc.freeze_encoder,
            encoder_weights=encoder_weights,
            require_weights=not resumed and config.preset == "paper",
        ).to(self.device)

    def restore(self, state: Mapping[str, Any]) -> None:
        """Modules, optimiser, schedule, RNG and loop state from ``last.pt``."""
        self.loop.load_state_dict(state)
        self.model.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if "grad_scaler" in state:
            self.scaler.load_state_dict(state["grad_scaler"])
        torch.set_rng_state(state["rng"]["torch"])
        if self.device.type == "cuda" and state["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])

    def open_log(self, *, resumed: bool) -> None:
        """``metrics.csv`` (rank 0 alone writes the run folder), cut back to the restored step."""
        if self.dist.is_main:
            self.log = MetricsLog(
                self.out_dir / "metrics.csv", truncate_after_step=self.loop.step if resumed else None
            )

    def check_space(self, *, resumed: bool) -> None:
        """Rank 0 warns when what the run writes may not fit on the run folder's disk: a checkpoint
        (the model's and the EMA's tensors, AdamW's two moments of each trained parameter) for
        ``last.pt``, ``best.pt`` and the next ``last.pt`` written beside the old one (one for a resumed
        run, whose two exist already), and the feature caches still to build."""
        if not self.dist.is_main:
            return
        weights = _tensor_bytes([*self.model.state_dict().values(), *self.ema.state_dict().values()])
        moments = 2 * _tensor_bytes(p for p in self.model.parameters() if p.requires_grad)
        checkpoints = 1 if resumed else 3
        needed, what = (weights + moments) * checkpoints, counted(checkpoints, "checkpoint")
        if self.tc.cache_features:
            cache = feature_cache_bytes_to_write(
                self.config.encoder, self.train_frames.stores, self.out_dir / "feature_cache"
            )
            needed, what = needed + cache, f"{what} and its feature caches"
        check_free_space(self.out_dir, needed, what=f"training ({what})")

    def prepare_inputs(self) -> None:
        """The input kind (decided here, once), the training forward (wrapped in DDP once, under
        several ranks) and the datasets."""
        tc = self.tc
        if tc.cache_features:
            # one cache per store for each camera in turn (TactileBatches' order); a single
            # camera's caches stay where they always were, in feature_cache/
            cameras = self.train_frames.cameras
            self.cache_paths = []
            for pair in cameras or (None,):
                settings = CacheSettings(
                    rgb_key=tc.rgb_key if pair is None else pair.rgb_key,
                    validity_mask=self.mask,
                    batch_size=tc.batch_size,
                    device=self.device,
                    autocast_dtype=autocast_dtype(tc.precision),
                )
                cache_dir = self.out_dir / "feature_cache"
                if len(cameras) > 1 and pair is not None:
                    cache_dir = cache_dir / f"camera{pair.camera}"
                self.cache_paths += build_feature_caches(
                    self.model.encoder,
                    self.train_frames.stores,
                    cache_dir,
                    settings,
                    dist=self.dist,
                    progress=self._cache_progress,
                )
        self.inputs = ModelInput(from_tokens=self.cache_paths is not None)
        forward = TrainForward(self.model, self.inputs)
        self.forward: nn.Module = wrap_in_ddp(forward, self.device) if self.dist.is_distributed else forward
        dataset_args: dict[str, Any] = {
            "img_size": self.config.encoder.img_size,
            "rgb_key": tc.rgb_key,
            "tactile_key": tc.tactile_key,
            "validity_mask": self.mask,
            "feature_caches": self.cache_paths,
        }
        decoded = self._decode_frames(dataset_args) if self.cache_paths is None else None
        self.loader_workers = tc.num_workers
        if decoded is not None and not self.config.augment.enabled:
            self.loader_workers = 0  # a batch is an index into memory: no worker process to feed
        train_decoded, val_decoded = decoded if decoded is not None else (None, None)
        self.train_set = TactileBatches(
            self.train_frames, augment=self.config.augment, decoded=train_decoded, **dataset_args
        )
        self.val_set = TactileBatches(self.val_frames, augment=None, decoded=val_decoded, **dataset_args)

    def _decode_frames(self, dataset_args: dict[str, Any]) -> tuple[DecodedFrames, DecodedFrames] | None:
        """Train and validation frames decoded once into memory, when ``frame_cache_gib`` allows."""
        tc, size = self.tc, self.config.encoder.img_size
        if tc.frame_cache_gib <= 0:
            return None
        n_frames = len(self.train_frames) + len(self.val_frames)
        need = decoded_frames_bytes(n_frames, size)
        if need > tc.frame_cache_gib * 2**30:
            self._event(
                "note",
                message=f"frames are read from the store each epoch: {n_frames} frames at {size} px need "
                f"{_size_text(need)}, more than frame_cache_gib {tc.frame_cache_gib:g}",
            )
            return None
        progress = _FramesIntoMemory(self.emit, n_frames, self._check_stop)
        train = decode_frames(TactileBatches(self.train_frames, **dataset_args), progress=progress)
        progress.offset = len(self.train_frames)
        val = decode_frames(TactileBatches(self.val_frames, **dataset_args), progress=progress)
        return train, val

    def _cache_progress(self, done: int, total: int, label: str) -> None:
        self.emit(TrainEvent("cache", batch=done, batches=total, message=label))
        self._check_stop()

    def _check_stop(self) -> None:
        """A stop before the steps: ``last.pt`` is the restored one (resumable) or none yet. Several
        ranks do not each stop inside a cache (one would leave the others waiting in its collectives):
        they agree at the end of the phase (:func:`stop_between_phases`)."""
        if not self.dist.is_distributed:
            self.stop.check(resumable=self.loop.step > 0 or (self.out_dir / "last.pt").is_file())

    def train_epochs(self, *, validate_first: bool) -> TrainResult:
        """Epochs of steps, validation and checkpoints on their schedule, until the end or a stop."""
        tc, loop = self.tc, self.loop
        if self.dist.is_main:
            update_latest(self.out_dir)
        message = f"{len(self.train_frames)} train / {len(self.val_frames)} val frames"
        if len(self.train_frames.cameras) > 1:
            message += f" of {_cameras_text(tuple(p.camera for p in self.train_frames.cameras))}"
        if self.skipped_cameras:
            skipped = _cameras_text(self.skipped_cameras)
            self._event("note", message=f"{skipped} without tactile in every store: not trained on")
        stop_step = min(self.total_steps, tc.max_steps) if tc.max_steps else self.total_steps
        self._event("start", batches=self.steps_per_epoch, message=message, stop_step=stop_step)
        self.t_start = time.monotonic()
        if validate_first:
            self.validate()
        self.last_save = time.monotonic()
        first_step = loop.step
        status = "done"
        self.model.train()
        self.trainable = [p for p in self.model.parameters() if p.requires_grad]
        stop = self.stop
        with peer_failures(self.dist, lambda: loop.step):
            while loop.epoch < tc.epochs:
                stopped = self._train_epoch(stop)
                if stopped and loop.batch_in_epoch < self.steps_per_epoch:
                    status = "stopped"
                    break
                loop.epoch += 1
                loop.batch_in_epoch = 0
                validated = loop.epoch % tc.val_every_epochs == 0 or loop.epoch == tc.epochs
                if validated:
                    self.validate()
                if validated or stopped or self._save_due() or loop.epoch == tc.epochs:
                    self.save_last()
                if stopped:
                    status = "stopped" if loop.epoch < tc.epochs else "done"
                    break
            # A run that ends having stepped (its epochs, --max-steps, Ctrl-C) validates once more, so
            # it always leaves a best.pt for felt augment, and last.pt records that validation.
            final = loop.step > first_step and loop.step != self.validated_at_step
            if final:
                if self.loss.stop_agreed(stop):
                    # a scheduler's stop may be followed by SIGKILL before the validation ends: the
                    # step is saved first, and saved again with what the validation found
                    self.save_last()
                self.validate()
            if status == "stopped" or final:
                self.save_last()
            interrupted = self.loss.stop_agreed(stop)
        result = self._finish(status)
        if interrupted:
            raise Interrupted(stop.signum or signal.SIGINT, resumable=True, step=loop.step)
        return result

    def _train_epoch(self, stop: StopRequest) -> bool:
        """The rest of the epoch in progress; True when it stopped early (a stop request or max_steps)."""
        tc, loop = self.tc, self.loop
        plan = BatchPlan(
            len(self.train_frames),
            tc.batch_size,
            shuffle=True,
            seed=tc.seed,
            epoch=loop.epoch,
            start_batch=loop.batch_in_epoch,
            augment=self.config.augment.enabled,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
        )
        loader = make_loader(
            self.train_set,
            plan,
            num_workers=self.loader_workers,
            prefetch_batches=tc.prefetch_batches,
            pin_memory=self.pin,
        )
        self._event("epoch", batch=loop.batch_in_epoch, batches=self.steps_per_epoch)
        window, t_window = _Mean(), time.monotonic()
        for batch in loader:
            losses_now, frames_now = self._step(batch, stop)
            window.add(losses_now, frames_now)
            if loop.batch_in_epoch % tc.log_every_steps == 0 or loop.batch_in_epoch == self.steps_per_epoch:
                self._log_window(window, t_window)
                window, t_window = _Mean(), time.monotonic()
            if self.loss.stop_agreed(stop) or (tc.max_steps and loop.step >= tc.max_steps):
                return True
            if self._save_due():
                self.save_last()
        return False

    def _step(self, batch: Mapping[str, torch.Tensor], stop: StopRequest) -> tuple[dict[str, float], int]:
        """One optimiser step on a batch (this rank's slice of it); its logged loss terms and frames."""
        target = batch["tactile"].to(self.device, non_blocking=self.pin)
        inputs = self.inputs.tensor(batch, self.device, non_blocking=self.pin)
        with autocast_context(self.device, self.tc.precision):
            logits, intensity = self.forward(inputs)
        terms = felt_loss(logits, intensity, target, self.config.loss)
        loss, losses_now, frames_now = self.loss(terms, target, stop)
        if not math.isfinite(losses_now["total"]):
            error = FeltError(
                f"the training loss became {losses_now['total']} at step {self.loop.step + 1}",
                path=self.out_dir,
                hint="lower --lr (last.pt holds the last good state; --resume continues from it)",
            )
            raise error if self.dist.is_main else ReportedByRankZero(error.problem)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if self.tc.grad_clip_norm > 0:
            self.scaler.unscale_(self.optimizer)  # clip the true gradients
            torch.nn.utils.clip_grad_norm_(self.trainable, self.tc.grad_clip_norm)
        self.scaler.step(self.optimizer)  # skipped when an fp16 gradient overflowed
        self.scaler.update()
        self.scheduler.step()
        self.ema.update_parameters(self.ema_target)
        self.loop.step += 1
        self.loop.batch_in_epoch += 1
        return losses_now, frames_now

    def validate(self) -> None:
        """The EMA model on the validation frames; the best readout becomes the model's; ``best.pt``."""
        tc, loop = self.tc, self.loop
        plan = BatchPlan(
            len(self.val_frames),
            tc.batch_size,
            shuffle=False,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
            shard="batches",
        )
        loader = make_loader(
            self.val_set,
            plan,
            num_workers=self.loader_workers,
            prefetch_batches=tc.prefetch_batches,
            pin_memory=self.pin,
        )
        loop.last_val = evaluate(
            self.eval_model,
            loader,
            device=self.device,
            precision=tc.precision,
            loss_config=self.config.loss,
            inputs=self.inputs,
            dist=self.dist,
        )
        if "readout_index" in loop.last_val:  # the readout with the lowest MAE becomes the model's
            readout, threshold = READOUTS[int(loop.last_val.pop("readout_index"))]
            loop.calibration = {"pressure_readout": readout, "contact_threshold": threshold}
            loop.last_val["mae"] = loop.last_val.pop("readout_mae")
            loop.last_val["frame_accuracy"] = loop.last_val.pop("readout_frame_accuracy")
        improved = loop.last_val["mae"] < loop.best_mae  # the same on every rank: the metrics are all-reduced
        self._write_row(
            "val",
            {
                **loop.last_val,
                **{k: loop.last_val.get(k, "") for k in LOSS_NAMES},
                "readout": readout_name(**readout_args(loop.calibration)),
            },
        )
        if improved:
            loop.best_mae = loop.last_val["mae"]
            loop.best_val = {**loop.last_val, "step": float(loop.step), "epoch": float(loop.epoch)}
            if self.dist.is_main:
                save_checkpoint(self.out_dir / "best.pt", self.checkpoint_state())
        metrics = {**loop.last_val, "best_mae": loop.best_mae, "improved": float(improved)}
        self.validated_at_step = loop.step
        self._event("validation", metrics=metrics)

    def checkpoint_state(self) -> dict[str, Any]:
        """What ``last.pt`` and ``best.pt`` hold: config, modules, optimiser, schedule, loop state, RNG."""
        loop_state = self.loop.state_dict()
        state = {
            "config": self.resolved,
            "model": self.model.state_dict(),
            "ema": self.ema.state_dict(),
            "ema_scope": "generator" if self.tc.freeze_encoder else "model",
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            **{k: loop_state[k] for k in ("step", "epoch", "batch_in_epoch")},
            **{k: loop_state[k] for k in ("best_val_mae", "best_val", "last_val", "readout")},
            "rng": {
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None,
            },
        }
        if self.scaler.is_enabled():  # fp16 only: the loss scale a resumed run goes on with
            state["grad_scaler"] = self.scaler.state_dict()
        return state

    def save_last(self) -> None:
        if self.dist.is_main:
            save_checkpoint(self.out_dir / "last.pt", self.checkpoint_state())
            self._event("checkpoint", message="last.pt")
        self.last_save = time.monotonic()

    def _finish(self, status: str) -> TrainResult:
        """``summary.json`` and the replaced run's files gone when done; the last event; the result."""
        loop, out_dir = self.loop, self.out_dir
        if status == "done" and self.dist.is_main:
            summary = {
                "status": status,
                "steps": loop.step,
                "epochs": loop.epoch,
                "best_val": loop.best_val,
                "last_val": loop.last_val,
                "warnings": run_warnings(loop.best_val),  # felt augment refuses a zeros-grade model
            }
            write_run_json(out_dir, "summary.json", summary)
            finish_run_dir(out_dir)
        self._event("done" if status == "done" else "stopped", metrics=loop.best_val)
        return TrainResult(
            run_dir=out_dir,
            status=status,
            steps=loop.step,
            epochs_done=loop.epoch,
            best_checkpoint=(out_dir / "best.pt") if (out_dir / "best.pt").exists() else None,
            last_checkpoint=out_dir / "last.pt",
            best_val=loop.best_val,
            last_val=loop.last_val,
            config=self.resolved,
            steps_per_epoch=self.steps_per_epoch,
            batch_in_epoch=loop.batch_in_epoch,
        )

    # ------------------------------------------------------------------ reporting
    def _save_due(self) -> bool:
        return time.monotonic() - self.last_save > self.tc.checkpoint_every_minutes * 60

    def _log_window(self, window: _Mean, t_window: float) -> None:
        """A train row and a step event for the steps since the last one."""
        elapsed = max(1e-9, time.monotonic() - t_window)
        losses, fps = window.means(), window.count / elapsed
        lr = self.optimizer.param_groups[0]["lr"]
        self._write_row("train", {"lr": lr, "frames_per_s": fps, **losses})
        self._event(
            "step",
            batch=self.loop.batch_in_epoch,
            batches=self.steps_per_epoch,
            frames_per_s=fps,
            lr=lr,
            losses=losses,
        )

    def _write_row(self, phase: str, values: Mapping[str, Any]) -> None:
        if self.log is not None:
            self.log.write(
                {
                    "time_s": time.monotonic() - self.t_start,
                    "epoch": self.loop.epoch,
                    "step": self.loop.step,
                    "phase": phase,
                    **values,
                }
            )

    def _event(self, kind: str, **values: Any) -> None:
        """A :class:`TrainEvent` with the loop's position filled in."""
        loop = self.loop
        self.emit(
            TrainEvent(
                kind,
                epoch=loop.epoch,
                epochs=self.tc.epochs,
                step=loop.step,
                total_steps=self.total_steps,
                **values,
            )
        )


def _cameras_text(cameras: tuple[int, ...]) -> str:
    """``camera 1`` / ``cameras 0, 1``."""
    return ("camera " if len(cameras) == 1 else "cameras ") + ", ".join(map(str, cameras))


class _FramesIntoMemory:
    """Decoding progress of the train then the validation frames, as one "cache" bar over both; a stop
    request ends it between blocks (``check_stop``), never inside a store read."""

    def __init__(self, emit: Callable[[TrainEvent], None], n_frames: int, check_stop: Callable[[], None]):
        self.emit, self.n_frames, self.offset, self.check_stop = emit, n_frames, 0, check_stop

    def __call__(self, done: int, total: int) -> None:
        self.emit(
            TrainEvent("cache", batch=self.offset + done, batches=self.n_frames, message="frames into memory")
        )
        self.check_stop()


def _size_text(n_bytes: int) -> str:
    return f"{n_bytes / 2**30:.1f} GiB" if n_bytes >= 2**30 else f"{n_bytes / 2**20:.0f} MiB"


__all__ = [
    "ABLATIONS",
    "CONFIG_SECTIONS",
    "METRIC_COLUMNS",
    "PRECISIONS",
    "PRESETS",
    "READOUTS",
    "RUNTIME_FIELDS",
    "RUN_FILES",
    "FrameSet",
    "LoopState",
    "MetricsLog",
    "RunConfig",
    "TrainConfig",
    "TrainEvent",
    "TrainResult",
    "ValidationSums",
    "apply_overrides",
    "autocast_context",
    "evaluate",
    "finish_run_dir",
    "global_batch_loss",
    "load_config_file",
    "lr_factor",
    "parameter_groups",
    "prepare_run_dir",
    "preset_config",
    "readout_name",
    "resolve_device",
    "train",
    "validation_sums",
    "without_runtime",
]
