"""The visual report: sampled frames, sweep curves, per-episode bars, index.html; headless."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from feltcli.base.errors import StoreError
from feltcli.cli import main
from feltcli.eval.metrics import MetricsConfig, evaluate_stores
from feltcli.eval.report import (
    ReportSample,
    choose_sample_rows,
    collect_samples,
    samples_figure,
    write_report,
)
from helpers.tactile_stores import noisy_prediction, synthetic_tactile, write_store

LENGTHS = [30, 20, 25]


@pytest.fixture()
def stores(tmp_path: Path) -> tuple[Path, Path, list[np.ndarray]]:
    rng = np.random.default_rng(0)
    gt = [synthetic_tactile(n, rng) for n in LENGTHS]
    # RGB frames encode their global row in the red channel, so the test can tell which frame was shown.
    rows = np.split(np.arange(sum(LENGTHS)), np.cumsum(LENGTHS)[:-1])
    rgb = [np.broadcast_to(r[:, None, None, None].astype(np.uint8), (len(r), 32, 32, 3)).copy() for r in rows]
    gt_path = write_store(tmp_path / "gt.zarr", gt, rgb_episodes=rgb)
    pred_path = write_store(tmp_path / "pred.zarr", [noisy_prediction(g, rng) for g in gt])
    return pred_path, gt_path, gt


def test_sample_rows_are_peak_pressure_frames_then_random_ones(
    stores: tuple[Path, Path, list[np.ndarray]],
) -> None:
    pred_path, gt_path, gt = stores
    report = evaluate_stores(pred_path, gt_path, config=MetricsConfig(bootstrap_resamples=0))
    ends = np.cumsum(LENGTHS)
    peaks = [
        int(np.argmax(g.sum(axis=(1, 2)))) + start for g, start in zip(gt, np.r_[0, ends[:-1]], strict=True)
    ]
    assert report.peak_gt_rows.tolist() == peaks
    rows = choose_sample_rows(report, ends, 6, seed=1)
    assert len(rows) == 6 and len(set(rows.tolist())) == 6 and np.all(np.diff(rows) > 0)
    assert set(peaks) <= set(rows.tolist())
    assert choose_sample_rows(report, ends, 6, seed=1).tolist() == rows.tolist()  # seeded
    assert len(choose_sample_rows(report, ends, 1000)) == sum(LENGTHS)


def test_collected_samples_pair_the_rgb_frame_with_its_gt_and_prediction(
    stores: tuple[Path, Path, list[np.ndarray]],
) -> None:
    pred_path, gt_path, gt = stores
    samples = collect_samples(
        pred_path, gt_path, np.array([3, 31, 74]), pred_key="camera0_tactile", gt_key="camera0_tactile"
    )
    assert [(s.episode, s.frame) for s in samples] == [("demo_0", 3), ("demo_1", 1), ("demo_2", 24)]
    assert [int(s.rgb[0, 0, 0]) for s in samples] == [3, 31, 74]
    np.testing.assert_array_equal(samples[1].gt, gt[1][1])


def test_gt_and_prediction_heat_maps_share_one_colour_scale() -> None:
    gt = np.zeros((12, 64), np.float32)
    gt[0, 0] = 0.4
    pred = np.zeros((12, 64), np.float32)
    pred[3, 40] = 0.9
    pred[4, 40] = -0.2
    fig = samples_figure([ReportSample(0, "demo_0", 0, None, gt, pred)])
    images = [im for ax in fig.axes for im in ax.get_images()]
    assert len(images) == 2  # no RGB column when no store has RGB
    assert [im.get_clim() for im in images] == [(0.0, 1.0)] * 2  # the fixed 0–1 scale (issue 27)
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels == ["left pad", "right pad"]


def test_write_report_makes_pngs_and_an_index_and_refuses_to_overwrite(
    tmp_path: Path, stores: tuple[Path, Path, list[np.ndarray]]
) -> None:
    pred_path, gt_path, _ = stores
    report = evaluate_stores(pred_path, gt_path, sweep=True, config=MetricsConfig(bootstrap_resamples=50))
    rows = choose_sample_rows(report, np.cumsum(LENGTHS), 4)
    samples = collect_samples(pred_path, gt_path, rows, pred_key="camera0_tactile", gt_key="camera0_tactile")
    out = tmp_path / "report"
    index = write_report(out, report, samples)
    assert index == out / "index.html"
    page = index.read_text()
    for name in ("samples.png", "sweep.png", "per_episode.png"):
        image = matplotlib.image.imread(out / name)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 400
        assert f'src="{name}"' in page
    assert "Frame accuracy" in page and "LPIPS unavailable" in page
    assert f"{report.overall['frame_accuracy'].value:.4g}" in page
    with pytest.raises(StoreError, match="already exists"):
        write_report(out, report, samples)
    write_report(out, report, samples[:1], overwrite=True)
    assert not (tmp_path / "report.partial").exists()


def test_felt_metrics_report_flag_writes_the_report(
    tmp_path: Path, stores: tuple[Path, Path, list[np.ndarray]], capsys: pytest.CaptureFixture[str]
) -> None:
    pred_path, gt_path, _ = stores
    out = tmp_path / "rep"
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "metrics",
                str(pred_path),
                str(gt_path),
                "--report",
                str(out),
                "--samples",
                "3",
                "--bootstrap",
                "20",
            ]
        )
    _, err = capsys.readouterr()
    assert exit_info.value.code in (0, None), err
    assert {p.name for p in out.iterdir()} == {
        "index.html", "samples.png", "sweep.png", "per_episode.png", "felt_report.json"
    }


def test_events_are_drawn_dark_over_the_light_contact_frames_as_the_legend_says() -> None:
    """GT left: a 6-frame run (an event at min_contact 3) and a lone frame (contact, no event)."""
    from types import SimpleNamespace

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_rgb

    from feltcli.eval.report import EVENT_COLOURS, events_figure

    times = np.arange(40) / 10.0
    gt = np.zeros((40, 2), bool)
    gt[5:11, 0] = True  # 0.5 .. 1.1 s: an event
    gt[30, 0] = True  # 3.0 s: one frame
    timeline = SimpleNamespace(episode_timeline=lambda index: (times, gt, np.zeros((40, 2), bool)))
    report = SimpleNamespace(events=timeline, per_episode=[SimpleNamespace(name="ep")])
    fig = events_figure(report, [0], min_contact=3, join_gap=1)  # type: ignore[arg-type]
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    pixels = np.asarray(canvas.buffer_rgba())[..., :3].astype(float) / 255
    ax = fig.axes[0]

    def colour_at(t: float, lane_y: float) -> np.ndarray:
        x, y = ax.transData.transform((t, lane_y))
        return pixels[int(round(pixels.shape[0] - y)), int(round(x))]

    light, dark = (np.array(to_rgb(c)) for c in EVENT_COLOURS["gt"])
    assert np.abs(colour_at(0.8, 3) - dark).max() < 0.02  # the event: dark (GT left is the top lane)
    assert np.abs(colour_at(3.05, 3) - light).max() < 0.02  # the lone frame: light
    assert dark.mean() < light.mean() - 0.3  # and dark is visibly darker
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "GT contact frame" in labels and "GT event (≥ 3 frames, gaps ≤ 1 closed)" in labels
    assert "light: contact frames, dark: contact events" in fig.get_suptitle()
