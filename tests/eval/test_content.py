"""`felt inspect --content`'s numbers and flags (feltcli.eval.content): each planted defect trips
its flag on exactly its episode, and clean episodes trip none."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.contact import pad_contact
from feltcli.base.errors import ConfigError
from feltcli.cli import main
from feltcli.eval.content import (
    THRESHOLD_RANGES,
    ContentReport,
    ContentThresholds,
    EpisodeScan,
    RunLength,
    content_report,
)
from helpers.content_stores import BLOB_COLS, BLOB_ROWS, N_FRAMES, clean_episode, defect_store, write_episodes


@pytest.fixture(scope="module")
def defects(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[str]]]:
    return defect_store(tmp_path_factory.mktemp("content") / "defects.zarr")


@pytest.fixture(scope="module")
def defects_report(defects) -> ContentReport:
    """``content_report`` of the defect store with the default thresholds, computed once (read only)."""
    return content_report(defects[0])


def test_each_planted_defect_flags_exactly_its_episode(defects, defects_report: ContentReport) -> None:
    expected = defects[1]
    report = defects_report
    assert {e.name: e.flags for e in report.episodes} == expected
    assert report.dead_cells == [] and report.store_flags == []


def test_contact_fraction_and_pressure_follow_the_papers_rule(defects_report: ContentReport) -> None:
    report = defects_report
    clean = report.episodes[0]
    times = np.arange(N_FRAMES) / 60.0
    sample_t = np.floor(times * 23.0) / 23.0  # the 23 Hz sample each frame repeats
    grasped = (sample_t >= 1.0) & (sample_t < 3.0)
    assert clean.contact_fraction == pytest.approx([grasped.mean()] * 2, abs=1e-6)
    assert 0.5 <= clean.peak_pressure[0] <= 0.7
    assert report.episodes[1].peak_pressure == [1.0, 1.0]  # the peak-normalised episode
    one_sided = next(e for e in report.episodes if e.name == "one-sided")
    assert one_sided.contact_fraction[1] == 0.0 and one_sided.contact_fraction[0] > 0.3
    summary = report.store_summary()
    assert summary["frames"] == sum(e.frames for e in report.episodes)


def test_dead_column_is_listed_with_its_cells_and_edges_never_touched_are_not(tmp_path: Path) -> None:
    episodes = []
    for k in range(3):
        episode = clean_episode(k)
        episode["camera0_tactile"][:, :, 14] = 0.0  # a broken wire: column 14 of the left pad
        episodes.append((f"ep{k}", episode))
    report = content_report(write_episodes(tmp_path / "dead.zarr", episodes))
    rows = range(BLOB_ROWS.start, BLOB_ROWS.stop)
    assert report.dead_cells == [[0, r, 14] for r in rows]
    assert report.store_flags == ["dead-cells"]
    assert all(e.flags == [] for e in report.episodes)
    assert report.to_dict()["dead_cells"] == [[0, r, 14] for r in rows]


def test_a_blob_edge_and_the_pad_edge_are_not_dead(tmp_path: Path) -> None:
    episode = clean_episode(3)
    tactile = episode["camera0_tactile"]
    tactile[:, :, :] = np.minimum(tactile, 0.04)
    tactile[60:180, 0:6, 32:40] = 0.6  # a blob against the right pad's top-left corner
    tactile[:, 6:, 32:40] = 0.0  # the cells under it read exactly 0
    report = content_report(write_episodes(tmp_path / "edge.zarr", [("ep", episode)]))
    assert report.dead_cells == []
    assert BLOB_COLS.start > 0


def test_thresholds_change_the_verdict(defects) -> None:
    path, _ = defects
    lenient = ContentThresholds(frozen_s=2.0, drift=0.2)
    flags = {e.name: e.flags for e in content_report(path, lenient).episodes}
    assert flags["frozen-tactile"] == [] and flags["drift"] == []
    assert flags["hot-cells"] == ["hot-cells"]


def test_thresholds_from_flag_values_refuse_unknown_names() -> None:
    assert ContentThresholds.from_values({"frozen_s": "1", "dead_min_frames": "5"}).frozen_s == 1.0
    with pytest.raises(ConfigError, match="unknown content thresholds: frozn_s"):
        ContentThresholds.from_values({"frozn_s": "1"})
    with pytest.raises(ConfigError, match="must be a number"):
        ContentThresholds.from_values({"frozen_s": "long"})


def test_report_json_has_the_issues_shape_and_strict_exit_code(defects_report: ContentReport) -> None:
    report = defects_report
    data = report.to_dict()
    assert set(data) >= {"episodes", "store_flags", "dead_cells"}
    first = data["episodes"][0]
    assert set(first) >= {"index", "name", "frames", "contact_fraction", "flags"}
    assert first["index"] == 0 and first["frames"] == N_FRAMES
    assert report.exit_code(strict=True) == 1 and report.exit_code(strict=False) == 0
    assert report.episodes_with(["no-contact", "no-grasp"]) == [7, 8]
    with pytest.raises(ConfigError, match="store-level flag"):
        report.episodes_with(["dead-cells"])


def test_small_blocks_give_the_same_report_as_one_block(defects, defects_report: ContentReport) -> None:
    path, _ = defects
    # the default blocks hold a whole episode: the module's report is the one-block report
    assert defects_report.thresholds.block_rows >= N_FRAMES
    whole = defects_report.to_dict()
    small = content_report(path, ContentThresholds(block_rows=7)).to_dict()
    for report in (whole, small):
        report.pop("thresholds")
    assert small == whole


def test_run_length_follows_a_run_across_blocks() -> None:
    run = RunLength()
    times = np.arange(10) / 10.0
    same = np.array([False, True, True, True, False, True, True, True, True, True])
    run.update(same[:3], np.ones(3, bool), times[:3])
    run.update(same[3:], np.ones(7, bool), times[3:])
    assert run.longest_s == pytest.approx(0.5)  # frames 4..9
    quiet = RunLength()
    quiet.update(same, np.zeros(10, bool), times)
    assert quiet.longest_s == 0.0


def test_pad_contact_needs_twelve_cells_above_020() -> None:
    frame = np.zeros((2, 12, 64), np.float32)
    frame[0, 0, :12] = 0.21
    frame[1, 0, 32:43] = 0.9
    assert pad_contact(frame, 0.20, 12).tolist() == [[True, False], [False, False]]


def test_an_episode_scan_without_gripper_never_flags_no_grasp() -> None:
    scan = EpisodeScan(0, "ep", N_FRAMES, ContentThresholds())
    episode = clean_episode(4)
    scan.tactile(episode["camera0_tactile"], episode["timestamp"])
    assert scan.finish().flags == []


def test_cli_inspect_content_prints_the_table_json_and_strict_exit_code(
    defects, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from feltcli.cli import main

    path, expected = defects
    with pytest.raises(SystemExit) as done:
        main(["inspect", str(path), "--loader", "diffusion_policy"])
    capsys.readouterr()
    assert done.value.code == 0
    with pytest.raises(SystemExit) as done:
        main(["inspect", str(path), "--content", "--json", "-", "--loader", "diffusion_policy"])
    data = json.loads(capsys.readouterr().out)
    assert {e["name"]: e["flags"] for e in data["content"]["episodes"]} == expected
    assert done.value.code == 0  # flags alone do not fail without --strict
    with pytest.raises(SystemExit) as done:
        main(["inspect", str(path), "--content", "--strict"])
    out = capsys.readouterr().out
    assert done.value.code == 1
    assert "frozen-tactile" in out and "left pad unchanged for" in out
    assert max(len(line) for line in out.splitlines()) <= 80
    with pytest.raises(SystemExit) as done:
        main(["inspect", str(path), "--content", "--strict", "--threshold", "frozn=1"])
    assert done.value.code == 2 and "unknown content thresholds: frozn" in capsys.readouterr().err


def test_content_of_a_lerobot_dataset_equals_that_of_the_store_it_was_exported_from(tmp_path: Path) -> None:
    from feltcli.lerobot.export import export_lerobot
    from feltcli.raw.demo import DemoConfig, generate_raw_dataset
    from feltcli.sync.dataset import SyncSettings, sync_dataset

    generate_raw_dataset(tmp_path / "raw", DemoConfig(n_episodes=2, duration_s=1.5, width=160, height=120))
    sync_dataset(tmp_path / "raw", tmp_path / "s.zarr", SyncSettings(size=64))
    export_lerobot(tmp_path / "s.zarr", tmp_path / "lerobot")
    from_store = content_report(tmp_path / "s.zarr", rgb_key=None).to_dict()
    from_lerobot = content_report(tmp_path / "lerobot", rgb_key=None).to_dict()
    names = [e.pop("name") for d in (from_store, from_lerobot) for e in d["episodes"]]
    # the export keeps the store's episode names (meta/feltcli.json), so the reports name them alike
    assert names[:2] == names[2:] == ["episode_000", "episode_001"]
    assert from_lerobot["episodes"] == from_store["episodes"]
    assert from_lerobot["dead_cells"] == from_store["dead_cells"] == []


def test_per_frame_peak_normalised_tactile_is_flagged_with_what_it_spoils(
    defects_report: ContentReport,
) -> None:
    normalised = next(
        e for e in defects_report.episodes if e.name == "clean_1"
    )  # every contact frame / its peak
    assert normalised.flags == ["normalised-tactile"]
    assert normalised.notes["normalised-tactile"] == (
        "every contact frame peaks at 1.000 (both pads scaled together): scaled frame by frame "
        "(Touch-in-the-Wild's driver), so energy ratio and pressure figures mean nothing"
    )
    assert "normalised-tactile" not in defects_report.episodes[0].flags  # the same data, not scaled


def test_example_data_are_flagged_normalised_only_when_generated_so(tmp_path: Path) -> None:
    """Two syncs of two 2 s example episodes (32 px frames: the flags read only the tactile): the
    default generator's pads keep their pressure (contact frames peak anywhere from 0.2 to 1),
    ``normalised_tactile`` ones are Touch-in-the-Wild's."""
    from feltcli.raw.demo import DemoConfig, generate_raw_dataset
    from feltcli.sync.dataset import SyncSettings, sync_dataset

    flags = {}
    for name, normalised in (("default", False), ("normalised", True)):
        config = DemoConfig(
            n_episodes=2, duration_s=2.0, width=160, height=120, normalised_tactile=normalised
        )
        generate_raw_dataset(tmp_path / name, config)
        sync_dataset(tmp_path / name, tmp_path / f"{name}.zarr", SyncSettings(size=32))
        flags[name] = [e.flags for e in content_report(tmp_path / f"{name}.zarr", rgb_key=None).episodes]
    assert flags == {"default": [[], []], "normalised": [["normalised-tactile"]] * 2}


def test_the_hot_cells_note_names_every_hot_cell(defects_report: ContentReport) -> None:
    hot = next(e for e in defects_report.episodes if e.name == "hot-cells")
    assert hot.notes["hot-cells"] == (  # the 4 shorted cells of helpers.content_stores.hot_patch
        "4 cells: pad 1 row 1 col 25, pad 1 row 1 col 26, pad 1 row 2 col 25, pad 1 row 2 col 26"
    )


@pytest.mark.parametrize(
    ("values", "refusal"),
    [
        ({"hot_fraction": "2"}, "hot_fraction must be in [0, 1], got 2.0"),
        ({"one_sided_fraction": "-0.1"}, "one_sided_fraction must be in [0, 1], got -0.1"),
        ({"contact_min_cells": "0"}, "contact_min_cells must be 1..384"),
        ({"contact_min_cells": "500"}, "contact_min_cells must be 1..384"),
        ({"contact_tau": "-1"}, "contact_tau must be ≥ 0"),
        ({"drift": "nan"}, "drift must be ≥ 0, got nan"),
        ({"frozen_s": "0"}, "frozen_s must be > 0"),
        ({"hot_min_frames": "0"}, "hot_min_frames must be ≥ 1"),
    ],
)
def test_thresholds_out_of_their_range_are_refused_by_name(values: dict[str, str], refusal: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(refusal)):
        ContentThresholds.from_values(values)


def test_every_threshold_has_a_range_and_all_bad_ones_are_named_at_once() -> None:
    assert set(THRESHOLD_RANGES) == {f.name for f in dataclasses.fields(ContentThresholds)}
    with pytest.raises(ConfigError, match="hot_fraction must be .*; drift_part must be"):
        ContentThresholds(hot_fraction=2.0, drift_part=0.9).validate()
    assert ContentThresholds(hot_fraction=1.0, contact_tau=0.0).validate().hot_fraction == 1.0  # ends valid


def test_cli_refuses_a_threshold_out_of_range(defects, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["inspect", str(defects[0]), "--content", "--threshold", "hot_fraction=2"])
    assert done.value.code == 2 and "hot_fraction must be in [0, 1]" in capsys.readouterr().err
