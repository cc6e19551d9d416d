"""What ``felt metrics`` does, as one call: check the outputs, load LPIPS, score, write JSON and the report.

:func:`run_metrics` opens the prediction / ground-truth pair once: the scoring pass and the report's
sampled frames read the same open stores. It reports progress through a callback and prints
nothing; ``felt metrics`` draws the bar and the tables.
"""

from __future__ import annotations

from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from feltcli.base.defaults import BASELINE_KEYS, DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, LPIPS_SIZE
from feltcli.base.errors import ConfigError
from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
from feltcli.base.write_lock import WriteLock
from feltcli.eval.metrics import (
    MetricsConfig,
    MetricsReport,
    ProgressCallback,
    run_settings,
    score_store_pair,
)
from feltcli.eval.report import check_report_dir, choose_sample_rows, read_samples, write_report
from feltcli.eval.store_pair import Align, StorePair, open_store_pair

ALIGNMENTS = ("index", "timestamp")


@dataclass(frozen=True)
class MetricsRequest:
    """Everything one ``felt metrics`` run is asked to do; defaults are the command's."""

    pred: Path
    gt: Path
    pred_key: str = DEFAULT_TACTILE_KEY
    gt_key: str = DEFAULT_TACTILE_KEY
    align: str = "index"
    config: MetricsConfig = field(default_factory=MetricsConfig)
    sweep: bool = False  # the threshold grid (always computed when a report is written)
    events: bool = True  # contact events (timing, precision / recall, coverage)
    use_lpips: bool = True
    lpips_weights: Path | None = None
    lpips_heads: Path | None = None
    lpips_size: tuple[int, int] = LPIPS_SIZE
    device: str = "auto"
    json_path: Path | None = None
    report_dir: Path | None = None
    samples: int = 8  # frames shown in the report
    sample_seed: int = 0
    rgb_key: str = DEFAULT_RGB_KEY
    allow_nonfinite: bool = False
    overwrite: bool = False

    def check(self) -> None:
        """Refuse bad settings and outputs that may not be written, before any work."""
        if self.align not in ALIGNMENTS:
            raise ConfigError(f"--align {self.align!r} is not one of {', '.join(ALIGNMENTS)}")
        if self.samples < 0:
            raise ConfigError(f"--samples must be >= 0, got {self.samples}")
        inputs = [self.pred, self.gt, self.lpips_weights, self.lpips_heads]
        for written in (self.json_path, self.report_dir):
            if written is not None:
                check_no_overlap(written, inputs, what="--json / --report path")
        check_json_report(self.json_path, allowed=self.overwrite)
        if self.report_dir is not None:
            check_report_dir(self.report_dir, overwrite=self.overwrite)


@dataclass
class MetricsRun:
    """What :func:`run_metrics` produced: the figures and the files it wrote."""

    report: MetricsReport
    json_path: Path | None = None
    report_index: Path | None = None  # the report's index.html


def baseline_maes(pair: StorePair, block_rows: int = 8192) -> dict[str, float]:
    """The MAE of each `felt baseline` prediction key the ground-truth store holds beside its tactile
    key (``felt baseline nn`` writes ``camera0_tactile_pred_nn`` there), against the same ground truth,
    so that a model no better than nearest neighbour is called out. Tactile keys only: cheap."""
    gt = pair.gt
    found: dict[str, float] = {}
    for name, key in (("nearest neighbour", BASELINE_KEYS["nn"]),):
        if (
            key == pair.pred_key
            and gt is pair.pred
            or key not in gt
            or gt.row_shape(key) != gt.row_shape(pair.gt_key)
        ):
            continue
        total, cells = 0.0, 0
        for (_, truth), (_, guess) in zip(
            gt.iter_blocks(pair.gt_key, block_rows), gt.iter_blocks(key, block_rows), strict=True
        ):
            error = np.abs(guess.astype(np.float64) - truth)
            total += float(np.nansum(error))
            cells += int(np.isfinite(error).sum())
        if cells:
            found[name] = total / cells
    return found


def run_metrics(request: MetricsRequest, progress: ProgressCallback | None = None) -> MetricsRun:
    """Score ``request.pred`` against ``request.gt``; write the JSON and the report when asked.

    The ``--json`` file and the ``--report`` folder are each held by one writer for the whole run
    (:mod:`feltcli.base.write_lock`): a second run naming either is refused at once."""
    request.check()
    with ExitStack() as held:
        held.enter_context(json_report_lock(request.json_path, "felt metrics"))
        if request.report_dir is not None:
            held.enter_context(WriteLock(request.report_dir, "felt metrics --report"))
        return _score_and_write(request, progress)


def _score_and_write(request: MetricsRequest, progress: ProgressCallback | None) -> MetricsRun:
    lpips, lpips_status = None, "skipped (--no-lpips)"
    if request.use_lpips:
        from feltcli.eval.lpips import load_lpips_scorer
        from feltcli.model.inference import resolve_device

        lpips, lpips_status = load_lpips_scorer(
            request.lpips_weights,
            request.lpips_heads,
            size=request.lpips_size,
            device=str(resolve_device(request.device)),
        )
    align = cast(Align, request.align)  # checked above
    pair = open_store_pair(
        request.pred, request.gt, pred_key=request.pred_key, gt_key=request.gt_key, align=align
    )
    try:
        settings = run_settings(
            request.pred, request.gt, pair, align=align, config=request.config, lpips=lpips
        )
        report = score_store_pair(
            pair,
            config=request.config,
            lpips=lpips,
            lpips_status=lpips_status,
            sweep=request.sweep or request.report_dir is not None,
            events=request.events,
            progress=progress,
            allow_nonfinite=request.allow_nonfinite,
            settings=settings,
        )
        report.baseline_mae = baseline_maes(pair)
        run = MetricsRun(report)
        if request.json_path is not None:
            write_json_report(request.json_path, report.to_dict(), command="metrics")
            run.json_path = request.json_path
        if request.report_dir is not None:
            rows = choose_sample_rows(report, pair.gt.episode_ends, request.samples, request.sample_seed)
            shown = read_samples(pair, rows, rgb_key=request.rgb_key)
            run.report_index = write_report(request.report_dir, report, shown, overwrite=request.overwrite)
        return run
    finally:
        pair.close()
