"""A run folder: what ``felt train`` writes, and how a new run takes over an old run's folder.

``config.json`` (the full resolved config, including the data split), ``metrics.csv`` (train rows
every ``log_every_steps``, validation rows), ``last.pt`` and ``best.pt`` (:mod:`feltcli.model.checkpoint`),
``summary.json`` when training ends, and ``feature_cache/`` with ``--cache-features``. Rank 0
alone writes here. ``--overwrite`` moves the old run's files aside and deletes them only when the
new run is done, so an interrupted overwrite loses nothing.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from feltcli.base.atomic_file import write_text_atomically
from feltcli.base.errors import ConfigError
from feltcli.base.outputs import aside_path, remove_ours
from feltcli.train.validation import LOSS_NAMES

METRIC_COLUMNS = (
    "time_s",
    "epoch",
    "step",
    "phase",
    "lr",
    "frames_per_s",
    *LOSS_NAMES,
    "mae",
    "frame_accuracy",
    "zeros_mae",
    "zeros_frame_accuracy",
    "readout",
)
RUN_FILES = ("config.json", "metrics.csv", "last.pt", "best.pt", "summary.json", "feature_cache")


class MetricsLog:
    """``metrics.csv``: one row per train log interval and per validation."""

    def __init__(self, path: Path, *, truncate_after_step: int | None = None):
        self.path = path
        rows: list[dict[str, str]] = []
        if truncate_after_step is not None and path.exists():
            with path.open(newline="") as f:
                rows = [
                    r for r in csv.DictReader(f) if r.get("step") and int(r["step"]) <= truncate_after_step
                ]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
            writer.writeheader()
            writer.writerows({k: r.get(k, "") for k in METRIC_COLUMNS} for r in rows)

    def write(self, row: Mapping[str, Any]) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=METRIC_COLUMNS, extrasaction="ignore").writerow(
                {k: _fmt(row.get(k, "")) for k in METRIC_COLUMNS}
            )


def _fmt(value: Any) -> Any:
    return f"{value:.6g}" if isinstance(value, float) else value


# ---------------------------------------------------------------------------------- the run folder
def prepare_run_dir(out_dir: Path, *, resume: bool, overwrite: bool) -> None:
    if resume:
        if not (out_dir / "last.pt").is_file():
            raise ConfigError("nothing to resume: the run folder has no last.pt", path=out_dir)
        return
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("output exists and is not a folder", path=out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise ConfigError(
                "run folder already exists",
                path=out_dir,
                hint="pass --resume to continue it or --overwrite to replace it",
            )
        if not (out_dir / "config.json").is_file():
            raise ConfigError(
                "refusing to overwrite a folder that is not a felt run (it has no config.json)", path=out_dir
            )
        # The old run's files go aside, and are deleted only when the new run is done: an
        # interrupted --overwrite leaves them there (and --resume continues the new run).
        replaced = aside_path(out_dir)
        remove_ours(replaced, _replaced_run_files)
        replaced.mkdir()
        for name in RUN_FILES:
            if (out_dir / name).exists():
                os.rename(out_dir / name, replaced / name)
    out_dir.mkdir(parents=True, exist_ok=True)


def _replaced_run_files(folder: Path) -> bool:
    return folder.is_dir() and {c.name for c in folder.iterdir()} <= set(RUN_FILES)


def finish_run_dir(out_dir: Path) -> None:
    """The run is done: delete the files of the run it replaced (see :func:`prepare_run_dir`)."""
    remove_ours(aside_path(out_dir), _replaced_run_files)


def discard_unstarted_run(out_dir: Path, *, overwrote: bool) -> None:
    """A new run stopped before its first ``last.pt``: remove what it wrote (an empty folder goes too)
    and put back the run it was replacing (``overwrote``), so that the same command starts it again."""
    for name in RUN_FILES:
        path = out_dir / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
    replaced = aside_path(out_dir)
    if overwrote and _replaced_run_files(replaced):
        for child in replaced.iterdir():
            os.rename(child, out_dir / child.name)
        replaced.rmdir()
    elif out_dir.is_dir() and not any(out_dir.iterdir()):
        out_dir.rmdir()


def write_run_json(out_dir: Path, name: str, value: Mapping[str, Any]) -> None:
    """``config.json`` or ``summary.json``: indented JSON and a newline, replaced atomically."""
    write_text_atomically(out_dir / name, json.dumps(value, indent=2) + "\n")
