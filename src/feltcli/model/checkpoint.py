"""Generator checkpoints: what ``felt train`` writes and ``felt augment`` / ``felt baseline`` read.

A checkpoint is a ``torch.save`` dict (read back with ``weights_only=True``, so loading a file runs
no code from it)::

    format            "feltcli-generator"
    format_version    1
    feltcli_version   the writer's version
    config            the resolved run config: encoder, generator, train, augment, loss, data
    model             FeltModel state dict (encoder included, so the file is self-contained)
    ema               the EMA's state dict (torch AveragedModel: "module.*" + "n_averaged")
    ema_scope         "model" (encoder trained too) or "generator" (frozen encoder: EMA of the rest)
    optimizer, scheduler, step, epoch, batch_in_epoch, rng, best_val_mae, val_metrics

:func:`load_model` rebuilds the model from ``config`` alone (no training state is needed) and loads
the EMA weights by default, the weights the paper evaluates ("the EMA checkpoint is used for all
evaluation"). Files are written to a temporary name and renamed, so a crash never leaves a torn
``last.pt``.

Run folders sit side by side under a runs folder; ``<runs>/latest`` is a relative symlink to the
newest run (a one-line text file holding the run's folder name where symlinks are unavailable),
so ``<runs>/latest/best.pt`` is the default checkpoint of ``felt augment``.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from feltcli.base.contained_paths import contained
from feltcli.base.errors import CheckpointError, ConfigError
from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import FeltModel, GeneratorConfig, TactileDecoder

CHECKPOINT_FORMAT = "feltcli-generator"
CHECKPOINT_FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "format_version", "config", "model")
LATEST_NAME = "latest"
EMA_PREFIX = "module."


def save_checkpoint(path: str | os.PathLike[str], state: Mapping[str, Any]) -> None:
    """Write a checkpoint dict atomically; ``format``/``format_version``/``feltcli_version`` are added."""
    from feltcli.base.version import __version__

    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "feltcli_version": __version__,
        **state,
    }
    tmp = path.with_name(path.name + ".tmp")
    try:
        # through a Python file: a full disk then stays an OSError (the context of torch's
        # RuntimeError) instead of a bare C++ "iostream error"
        with tmp.open("wb") as f:
            torch.save(payload, f)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def check_checkpoint_path(path: str | os.PathLike[str]) -> Path:
    """``path`` if it is a file; a run folder, a runs folder or a missing path says what to pass."""
    path = Path(path)
    if path.is_dir():
        _refuse_folder(path)
    if not path.is_file():
        raise CheckpointError(
            "no such checkpoint file", path=path, hint="pass the best.pt of a felt train run"
        )
    return path


def _refuse_folder(path: Path) -> None:
    """A folder given as a checkpoint: a run folder or a runs folder says which file to pass."""
    shown = str(path).rstrip("/")
    if (path / "best.pt").is_file() or (path / "last.pt").is_file():
        best = "best.pt" if (path / "best.pt").is_file() else "last.pt"
        raise CheckpointError(f"is a run folder: pass {shlex.quote(f'{shown}/{best}')}", path=path)
    if (path / LATEST_NAME).exists():
        latest = shlex.quote(f"{shown}/{LATEST_NAME}/best.pt")
        raise CheckpointError(
            f"is a folder of runs: pass {latest} (or --runs-dir {shlex.quote(shown)})", path=path
        )
    raise CheckpointError("is a folder, not a checkpoint file", path=path, hint="pass RUN/best.pt")


def read_checkpoint(
    path: str | os.PathLike[str], *, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Read and check a checkpoint file; :class:`CheckpointError` for anything that is not ours."""
    path = Path(path)
    if path.is_dir():
        _refuse_folder(path)
    if not path.is_file():
        raise CheckpointError("checkpoint file does not exist", path=path, hint="train one with `felt train`")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception:  # torch raises pickle, zip and runtime errors of many kinds (KeyError: 174812789)
        raise CheckpointError(
            "not a readable torch checkpoint: truncated, damaged or not a torch file",
            path=path,
            hint="pass a best.pt or last.pt written by felt train; copy it again if it was cut short",
        ) from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"not a feltcli generator checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})",
            path=path,
            hint="pass a best.pt or last.pt written by `felt train`",
        )
    version = state.get("format_version")
    if not isinstance(version, int) or version > CHECKPOINT_FORMAT_VERSION or version < 1:
        raise CheckpointError(
            f"checkpoint format version {version!r} is not supported (this feltcli reads up to "
            f"{CHECKPOINT_FORMAT_VERSION})",
            path=path,
            hint="upgrade feltcli"
            if isinstance(version, int) and version > CHECKPOINT_FORMAT_VERSION
            else None,
        )
    missing = [k for k in REQUIRED_KEYS if k not in state]
    config = state.get("config")
    if not missing and isinstance(config, dict):
        missing = [f"config.{k}" for k in ("encoder", "generator") if not isinstance(config.get(k), dict)]
    if missing:
        raise CheckpointError(f"checkpoint is missing {', '.join(missing)}", path=path)
    return state


def model_from_config(config: Mapping[str, Any], *, path: str | os.PathLike[str] | None = None) -> FeltModel:
    """An untrained :class:`FeltModel` with the architecture a resolved run config describes."""
    try:
        encoder_config = EncoderConfig.from_dict(config["encoder"])
        generator_config = GeneratorConfig.from_dict(config["generator"])
    except (ConfigError, TypeError, ValueError) as exc:
        problem = exc.problem if isinstance(exc, ConfigError) else str(exc)
        raise CheckpointError(f"checkpoint config is invalid: {problem}", path=path) from None
    from feltcli.model.encoder import make_encoder

    freeze = bool(config.get("train", {}).get("freeze_encoder", True))
    return FeltModel(make_encoder(encoder_config), TactileDecoder(generator_config), freeze_encoder=freeze)


def ema_state_for_model(state: Mapping[str, Any]) -> tuple[dict[str, torch.Tensor], str]:
    """The EMA weights of a checkpoint as a plain state dict, and the module they belong to."""
    ema = state.get("ema")
    if not isinstance(ema, Mapping):
        return {}, ""
    weights = {k.removeprefix(EMA_PREFIX): v for k, v in ema.items() if k.startswith(EMA_PREFIX)}
    return weights, str(state.get("ema_scope", "model"))


def _load_strict(module: torch.nn.Module, weights: Mapping[str, torch.Tensor], path: Path, what: str) -> None:
    result = module.load_state_dict(weights, strict=False)
    wrong = list(result.missing_keys) + list(result.unexpected_keys)
    if wrong:
        raise CheckpointError(
            f"{what} weights do not match the architecture in its config: "
            f"{len(result.missing_keys)} missing, {len(result.unexpected_keys)} unexpected, first: "
            + ", ".join(wrong[:5]),
            path=path,
        )


def load_model(
    path: str | os.PathLike[str], *, device: str = "cpu", use_ema: bool = True
) -> tuple[FeltModel, dict[str, Any]]:
    """The model of a ``felt train`` checkpoint in eval mode, and the checkpoint's resolved config.

    ``use_ema`` (default) loads the EMA weights the paper evaluates; a checkpoint without EMA
    weights loads its raw weights. Shape mismatches and missing weights are a
    :class:`CheckpointError` naming the file.
    """
    path = Path(path)
    state = read_checkpoint(path)
    config = state["config"]
    model = model_from_config(config, path=path)
    try:
        _load_strict(model, state["model"], path, "model")
        ema_weights, scope = ema_state_for_model(state)
        if use_ema and ema_weights:
            target = model.generator if scope == "generator" else model
            _load_strict(target, ema_weights, path, "EMA")
    except RuntimeError as exc:  # size mismatches
        raise CheckpointError(
            f"weights do not fit the architecture in its config: {exc}", path=path
        ) from None
    readout = state.get("readout")
    if isinstance(readout, Mapping):  # the tactile-image readout felt train calibrated on validation
        generator_config = dict(config["generator"], **readout)
        try:
            model.generator.config = GeneratorConfig.from_dict(generator_config)
        except (ConfigError, TypeError) as exc:
            problem = exc.problem if isinstance(exc, ConfigError) else str(exc)
            raise CheckpointError(f"checkpoint readout is invalid: {problem}", path=path) from None
        config = {**config, "generator": generator_config}
    model.to(device)
    model.eval()
    return model, config


def update_latest(run_dir: str | os.PathLike[str]) -> Path:
    """Point ``<runs>/latest`` at ``run_dir`` (a relative symlink, else a text file); returns its path."""
    run_dir = Path(run_dir).resolve()
    link = run_dir.parent / LATEST_NAME
    if run_dir.name == LATEST_NAME:
        raise ConfigError(f"a run folder cannot be named {LATEST_NAME!r}", path=run_dir)
    tmp = link.with_name(f".{LATEST_NAME}.{os.getpid()}.tmp")
    if tmp.exists() or tmp.is_symlink():
        tmp.unlink()
    try:
        tmp.symlink_to(run_dir.name, target_is_directory=True)
    except OSError:
        tmp.write_text(run_dir.name + "\n")
    if link.is_dir() and not link.is_symlink():
        tmp.unlink()
        raise ConfigError(f"{link} is a real folder; not replacing it with the latest-run pointer", path=link)
    os.replace(tmp, link)
    return link


def latest_run(runs_dir: str | os.PathLike[str]) -> Path:
    """The run folder ``<runs>/latest`` points at (symlink or text file)."""
    link = Path(runs_dir) / LATEST_NAME
    if link.is_symlink() or link.is_dir():
        target = link.resolve()
    elif link.is_file():
        # felt train writes the run's name; a pointer leading out of the runs folder is not its
        target = contained(
            link.parent, link.read_text().strip(), what="latest", within="the runs folder"
        ).resolve()
    else:
        raise CheckpointError(
            "no latest run", path=link, hint="train one with `felt train DATA --out runs/NAME`"
        )
    if not target.is_dir():
        raise CheckpointError(f"latest run points at {target}, which does not exist", path=link)
    return target


def latest_checkpoint(runs_dir: str | os.PathLike[str], name: str = "best.pt") -> Path:
    """``<runs>/latest/<name>``: the default checkpoint of the commands that use a trained model."""
    path = latest_run(runs_dir) / name
    if not path.is_file():
        raise CheckpointError(
            f"the latest run has no {name}", path=path, hint="has its training finished a validation?"
        )
    return path
