"""Starting or resuming a run: the run folder checked and prepared, and what a resumed run keeps.

Resume is exact: the batches are a pure function of ``(seed, epoch)``
(:class:`feltcli.train.data.BatchPlan`), and ``last.pt`` carries the model, EMA, optimiser,
scheduler, RNG state and the position inside the epoch, so a run stopped at step N and resumed
reaches step 2N with the weights an uninterrupted run has (on the same device with deterministic
kernels). A resumed run keeps every setting in its ``config.json`` except the
:data:`~feltcli.train.config.RUNTIME_FIELDS` (stopping point, workers, device), which do not
change what is learned.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from feltcli.base.distributed import DistContext, on_rank, run_everywhere, run_on_main
from feltcli.base.errors import ConfigError, FeltError
from feltcli.model.checkpoint import read_checkpoint
from feltcli.train.config import RUNTIME_FIELDS, RunConfig, apply_overrides, preset_config, without_runtime
from feltcli.train.data import check_global_batch
from feltcli.train.run_folder import prepare_run_dir


def open_run(
    config: RunConfig | None,
    out_dir: Path,
    data_paths: list[str],
    val_paths: list[str],
    *,
    resume: bool,
    overwrite: bool,
    dist: DistContext,
) -> tuple[RunConfig, dict[str, Any] | None]:
    """The run's config on every rank, and ``last.pt`` when resuming (None for a new run).

    Rank 0 alone checks and prepares the run folder; under several ranks each then reads ``last.pt``
    itself (the run folder is on a shared filesystem) instead of receiving it from rank 0.
    """
    on_main = _OpenOnMain(
        config, out_dir, data_paths, val_paths, resume=resume, overwrite=overwrite, world=dist.world_size
    )
    config = run_on_main(dist, on_main)
    state = on_main.state
    if resume and dist.is_distributed:
        state = run_everywhere(dist, functools.partial(_state_on_rank, state, out_dir, dist))
    return config, state


class _OpenOnMain:
    """:func:`resolve_run` as rank 0's call: the config is handed to every rank, ``last.pt`` kept here."""

    def __init__(
        self,
        config: RunConfig | None,
        out_dir: Path,
        data_paths: list[str],
        val_paths: list[str],
        *,
        resume: bool,
        overwrite: bool,
        world: int,
    ):
        self.config, self.out_dir, self.data_paths, self.val_paths = config, out_dir, data_paths, val_paths
        self.resume, self.overwrite, self.world = resume, overwrite, world
        self.state: dict[str, Any] | None = None

    def __call__(self) -> RunConfig:
        config, self.state = resolve_run(
            self.config,
            self.out_dir,
            self.data_paths,
            self.val_paths,
            resume=self.resume,
            overwrite=self.overwrite,
            world=self.world,
        )
        return config


def _state_on_rank(main_state: dict[str, Any] | None, out_dir: Path, dist: DistContext) -> dict[str, Any]:
    if dist.is_main:
        assert main_state is not None
        return main_state
    try:
        return read_checkpoint(out_dir / "last.pt")
    except FeltError as exc:
        raise on_rank(exc, dist) from exc


def resolve_run(
    config: RunConfig | None,
    out_dir: Path,
    data_paths: list[str],
    val_paths: list[str],
    *,
    resume: bool,
    overwrite: bool,
    world: int,
) -> tuple[RunConfig, dict[str, Any] | None]:
    """The run's config (and ``last.pt`` when resuming), after checking and preparing the run folder."""
    if not resume and world > 1:
        check_global_batch(0, (config or preset_config("tiny")).train.batch_size, world)
    prepare_run_dir(out_dir, resume=resume, overwrite=overwrite)
    state: dict[str, Any] | None = None
    if resume:
        state = read_checkpoint(out_dir / "last.pt")
        config = resumed_run_config(config, state["config"], out_dir, data_paths, val_paths)
    if config is None:
        config = preset_config("tiny")
    if resume and world > 1:
        check_global_batch(0, config.train.batch_size, world)
    return config, state


def resumed_run_config(
    config: RunConfig | None,
    saved: dict[str, Any],
    out_dir: Path,
    data_paths: list[str],
    val_paths: list[str],
) -> RunConfig:
    """The saved run's config with ``config``'s runtime fields (without ``config``: to the schedule's end).

    ``config`` must otherwise equal the saved one, and the data stores must be the run's own.
    """
    saved_config = RunConfig.from_dict(saved)
    if config is not None and without_runtime(config) != without_runtime(saved_config):
        raise ConfigError(
            "--resume continues a run with its own settings; they differ from the ones given",
            path=out_dir / "config.json",
            hint="drop the preset/config/override options when resuming",
        )
    # Without new settings a resumed run goes on to the end of its schedule.
    runtime_from = config or replace(saved_config, train=replace(saved_config.train, max_steps=0))
    runtime = {k: getattr(runtime_from.train, k) for k in RUNTIME_FIELDS}
    if not _same_paths(saved["data"]["train_stores"], data_paths) or not _same_paths(
        saved["data"]["val_stores"], val_paths
    ):
        validation = saved["data"]["val_stores"]
        raise ConfigError(
            "--resume needs the same data stores the run started with: "
            + ", ".join(saved["data"]["train_stores"])
            + (f" (validation: {', '.join(validation)})" if validation else ""),
            path=out_dir,
        )
    return replace(saved_config, train=replace(saved_config.train, **runtime))


def _same_paths(a: Sequence[str], b: Sequence[str]) -> bool:
    return [str(Path(p).resolve()) for p in a] == [str(Path(p).resolve()) for p in b]


# ---------------------------------------------------------------------------------- asked to resume
def resume_request_config(
    out_dir: Path, overrides: Mapping[str, Mapping[str, Any]], *, preset_given: bool, config_file_given: bool
) -> RunConfig | None:
    """The config ``--resume`` runs with: the run's own, with the runtime overrides given (None: none).

    Any other setting (a preset, a config file, an override of what is learned) is refused: a
    resumed run keeps its settings.
    """
    train_overrides = dict(overrides.get("train", {}))
    runtime = {k: v for k, v in train_overrides.items() if k in RUNTIME_FIELDS}
    given = [k for k in train_overrides if k not in RUNTIME_FIELDS] + [s for s in overrides if s != "train"]
    if given or config_file_given or preset_given:
        raise ConfigError(
            "--resume continues a run with the settings in its config.json",
            path=out_dir,
            hint="drop --preset/--config and the override flags "
            "(--max-steps, --num-workers and --device may be given)",
        )
    if not runtime:
        return None
    saved = read_checkpoint(out_dir / "last.pt")["config"]
    return apply_overrides(RunConfig.from_dict(saved), {"train": runtime})


def run_device(config: RunConfig | None, out_dir: Path) -> str:
    """The device setting of the run: ``config``'s, or (None: resumed unchanged) its ``config.json``'s."""
    if config is not None:
        return config.train.device
    try:
        return str(json.loads((out_dir / "config.json").read_text())["train"]["device"])
    except (OSError, ValueError, KeyError, TypeError):
        return "auto"  # train() says what is wrong with the run folder
