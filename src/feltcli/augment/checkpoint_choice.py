"""Which checkpoint ``felt augment`` runs (``--checkpoint``, ``$FELT_CHECKPOINT`` or the latest
``felt train`` run), and what the new key records about the model and the run that made it."""

from __future__ import annotations

import hashlib
import json
import os
import shlex
from pathlib import Path
from typing import Any

from feltcli.augment.config import AugmentConfig
from feltcli.base.errors import CheckpointError
from feltcli.model.inference import TactileGenerator
from feltcli.train.events import NO_BETTER_THAN_ZEROS, run_warnings

CHECKPOINT_ENV = "FELT_CHECKPOINT"
DEFAULT_RUNS_DIR = Path("runs")


def resolve_checkpoint(
    checkpoint: str | os.PathLike[str] | None,
    *,
    runs_dir: str | os.PathLike[str] | None = None,
    environ: dict[str, str] | None = None,
) -> Path:
    """The checkpoint to use: ``--checkpoint``, else ``$FELT_CHECKPOINT``, else ``<runs-dir>/latest/best.pt``.

    ``runs/latest`` is kept by ``felt train``, so ``felt augment STORE --mode latent`` works as the
    README writes it right after a training run.
    """
    from feltcli.model.checkpoint import check_checkpoint_path, latest_checkpoint

    env = os.environ if environ is None else environ
    if checkpoint is not None:
        return check_checkpoint_path(checkpoint)  # a run folder: "pass RUN/best.pt"
    if env.get(CHECKPOINT_ENV):
        path = Path(env[CHECKPOINT_ENV])
        if not path.is_file():
            raise CheckpointError(f"${CHECKPOINT_ENV} names a file that does not exist", path=path)
        return path
    runs = Path(runs_dir) if runs_dir is not None else DEFAULT_RUNS_DIR
    if not _has_latest(runs) and runs_dir in (None, DEFAULT_RUNS_DIR):
        # `felt train data.zarr --out exp/run` keeps exp/latest: a single such folder here is the one
        found = runs_folders(Path.cwd())
        if len(found) == 1:
            runs = found[0]
        elif found:
            listed = ", ".join(shlex.join(["--runs-dir", str(f)]) for f in found)
            raise CheckpointError(
                f"no checkpoint given, no latest run in {runs}/, and several runs folders here: {listed}",
                hint="pass --runs-dir DIR (the parent of felt train's --out) or --checkpoint RUN/best.pt",
            )
    if _has_latest(runs):
        return latest_checkpoint(runs)  # a symlink or a text file, as felt train keeps it
    raise CheckpointError(
        f"no checkpoint given and no latest run in {runs}/ (--runs-dir: the parent of felt train's --out)",
        hint=(
            "train one first (felt train DATA.zarr --out runs/NAME), pass --runs-dir DIR, "
            f"--checkpoint RUN/best.pt, or set ${CHECKPOINT_ENV}"
        ),
    )


def recorded_warnings(checkpoint: Path) -> list[str]:
    """The warnings the ``felt train`` run that made ``checkpoint`` recorded: its ``summary.json``'s
    ``warnings`` (a run of 0.2 recorded none: its best validation tells); none without a summary."""
    try:
        summary = json.loads((Path(checkpoint).parent / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    if not isinstance(summary, dict):
        return []
    warnings = summary.get("warnings")
    if isinstance(warnings, list):
        return [str(w) for w in warnings]
    best = summary.get("best_val")
    return run_warnings(best) if isinstance(best, dict) else []


def check_run_warnings(checkpoint: Path, *, force: bool) -> list[str]:
    """What ``felt augment`` says about the run that made ``checkpoint``: a model no better than
    predicting all zeros is refused unless ``force``; any other recorded warning is passed on."""
    warnings = recorded_warnings(checkpoint)
    zeros = [w for w in warnings if w.startswith(NO_BETTER_THAN_ZEROS)]
    if zeros and not force:
        raise CheckpointError(  # the path names the run
            f"its felt train run recorded: {zeros[0]}",
            path=checkpoint,
            hint="train longer (felt train … --resume), pick another run with --checkpoint, "
            "or pass --force to use this one anyway",
        )
    return [f"{checkpoint.parent}: {w}" for w in warnings]


def _has_latest(runs: Path) -> bool:
    from feltcli.model.checkpoint import LATEST_NAME

    latest = runs / LATEST_NAME
    return latest.exists() or latest.is_symlink()


def runs_folders(here: Path) -> list[Path]:
    """The folders directly under ``here`` that hold a ``latest`` run pointer (relative to ``here``)."""
    try:
        children = sorted(p for p in here.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError:
        return []
    return [Path(p.name) for p in children if _has_latest(p)]


def file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def model_summary(generator: TactileGenerator) -> dict[str, Any]:
    """The checkpoint's model settings worth recording next to the data they produced."""
    summary: dict[str, Any] = {"input_size": generator.input_size, "frame_size": generator.frame_size}
    model = generator.model
    encoder_config = getattr(getattr(model, "encoder", None), "config", None)
    if encoder_config is not None and hasattr(encoder_config, "to_dict"):
        summary["encoder"] = encoder_config.to_dict()
    generator_config = getattr(getattr(model, "generator", None), "config", None)
    if generator_config is not None and hasattr(generator_config, "to_dict"):
        summary["generator"] = generator_config.to_dict()
    for name in ("preset", "kind", "version", "step", "epoch"):
        value = generator.model_config.get(name)
        if isinstance(value, str | int | float | bool):
            summary[name] = value
    return summary


def key_settings(config: AugmentConfig, generator: TactileGenerator) -> dict[str, Any]:
    """What the new key records about how it was made (and what a resumed run must match)."""
    from feltcli.base.version import __version__

    path = generator.checkpoint_path
    return {
        "checkpoint": None if path is None else str(Path(path).resolve()),
        "checkpoint_sha256": None if path is None else file_sha256(Path(path)),
        "mode": config.mode,
        "latent_pool": config.latent_pool if config.mode == "latent" else None,
        "output": config.output_kind,
        "precision": config.precision,
        "rgb_key": config.rgb_key,
        "feltcli_version": __version__,
        "model": model_summary(generator),
    }
