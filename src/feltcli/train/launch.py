"""``felt train`` as the core sees it: what the command asks for, resolved before the ranks join, then run.

:class:`TrainRequest` is the command's options as settings (a preset, a config file, overrides by
section). :meth:`TrainLaunch.prepare` applies the resume policy (:mod:`feltcli.train.resume`) and
resolves the device, in each process before it joins torchrun's process group (which needs to
know the device); :meth:`TrainLaunch.run` sets the process up for its rank and runs
:func:`feltcli.train.loop.train`. A Python user calls :func:`~feltcli.train.loop.train` directly.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from feltcli.base.distributed import DistContext
from feltcli.model.inference import check_device_precision, resolve_device
from feltcli.train.config import RunConfig, apply_overrides, load_config_file, preset_config
from feltcli.train.ddp import prepare_rank_process
from feltcli.train.events import TrainEvent, TrainResult
from feltcli.train.loop import train
from feltcli.train.resume import resume_request_config, run_device

DEFAULT_PRESET = "tiny"


@dataclass(frozen=True)
class TrainRequest:
    """A run as ``felt train`` asks for it; ``overrides`` are ``{section: {name: value}}`` from flags."""

    data: Sequence[Path]
    out: Path
    val: Sequence[Path] = ()
    preset: str = DEFAULT_PRESET
    config_file: Path | None = None
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    encoder_weights: Path | None = None
    resume: bool = False
    overwrite: bool = False

    def run_config(self) -> RunConfig | None:
        """The preset, then the config file, then the flags; with ``resume`` the run's own (None:
        unchanged)."""
        if self.resume:
            return resume_request_config(
                self.out,
                self.overrides,
                preset_given=self.preset != DEFAULT_PRESET,
                config_file_given=self.config_file is not None,
            )
        config = preset_config(self.preset)
        if self.config_file is not None:
            config = apply_overrides(config, load_config_file(self.config_file))
        return apply_overrides(config, self.overrides)


@dataclass(frozen=True)
class TrainLaunch:
    """A request resolved: its run config (None: a resumed run's own) and the device to join ranks on."""

    request: TrainRequest
    config: RunConfig | None
    device: str

    @classmethod
    def prepare(cls, request: TrainRequest) -> TrainLaunch:
        """Every refusal that needs no run folder work, before any process group exists."""
        config = request.run_config()
        device = resolve_device(run_device(config, request.out))
        if config is not None:
            check_device_precision(device, config.train.precision)
        return cls(request, config, str(device))

    def run(self, dist: DistContext, on_event: Callable[[TrainEvent], None] | None = None) -> TrainResult:
        """This rank's part of the run (the whole run in one process)."""
        prepare_rank_process(dist, torch.device(self.device))
        request = self.request
        return train(
            self.config,
            request.data,
            request.out,
            val_data=request.val,
            encoder_weights=request.encoder_weights,
            resume=request.resume,
            overwrite=request.overwrite,
            on_event=on_event,
            dist=dist,
        )
