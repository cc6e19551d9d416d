"""Which RGB latency each episode had subtracted is said: a capture clock (MP4 timecode, QR) gives
capture times, so `--rgb-latency` does not apply to it — once silently (issue 34)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.cli import run_felt

SMALL = DemoConfig(n_episodes=1, duration_s=2.0, width=96, height=72, fps=30, with_mask=False)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One episode timed at reception (rgb_timestamps.npy), one by its MP4 timecode; meta.json
    without latencies, so the run's flags decide."""
    root = tmp_path_factory.mktemp("applied")
    raw = root / "raw"
    raw.mkdir()
    for prefix, config in {
        "rx": SMALL,
        "tc": DemoConfig(**{**SMALL.__dict__, "clock": "timecode", "seed": 5}),
    }.items():
        for folder in generate_raw_dataset(root / f".gen-{prefix}", config):
            shutil.move(folder, raw / f"{prefix}_{folder.name}")
    for meta_path in raw.glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        for key in ("rgb_latency_s", "tactile_latency_s", "robot_latency_s", "camera_clock_offset_s"):
            meta.pop(key, None)
        meta_path.write_text(json.dumps(meta))
    return raw


def test_a_given_rgb_latency_that_a_capture_clock_ignores_is_said_once(
    mixed: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, report_path = tmp_path / "o.zarr", tmp_path / "r.json"
    code, stdout, _ = run_felt(
        ["sync", str(mixed), str(out), "-w", "1", "-q", "--rgb-latency", "0.3", "--json", str(report_path)],
        capsys,
    )
    assert code == 0
    text = " ".join(stdout.split())
    assert text.count("--rgb-latency 0.3 was not applied") == 1
    assert "1 of 2 episodes (timecode clock: tc_episode_000)" in text
    report = json.loads(report_path.read_text())
    applied = {e["name"]: e["latencies_s"]["rgb"] for e in report["episodes"]}
    assert applied == {"rx_episode_000": 0.3, "tc_episode_000": 0.0}
    assert len(report["notes"]) == 1 and "tc_episode_000" in report["notes"][0]
    # felt inspect lists what each episode got, not only the run's setting
    code, inspected, _ = run_felt(["inspect", str(out), "--json", str(tmp_path / "i.json")], capsys)
    assert "rgb latency applied" in inspected
    provenance = json.loads((tmp_path / "i.json").read_text())["provenance"]
    assert provenance["applied_rgb_latency"] == {
        "0.3": {"episodes": 1, "clocks": ["timestamps"]},
        "0": {"episodes": 1, "clocks": ["timecode"]},
    }
    assert (
        provenance["rgb_latency_note"]
        == "0.3 s to 1 episode (timestamps clock); 0 s to 1 episode (timecode clock)"
    )


def test_the_default_latency_or_one_every_episode_got_says_nothing(
    mixed: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    only_rx = tmp_path / "raw"
    only_rx.mkdir()
    shutil.copytree(mixed / "rx_episode_000", only_rx / "rx_episode_000")
    code, stdout, _ = run_felt(["sync", str(only_rx), str(tmp_path / "o.zarr"), "-w", "1", "-q",
                                "--rgb-latency", "0.3"], capsys)  # fmt: skip
    assert code == 0 and "was not applied" not in stdout
    code, inspected, _ = run_felt(["inspect", str(tmp_path / "o.zarr")], capsys)
    assert "rgb latency applied" not in inspected


def test_felt_view_of_a_timecode_take_says_its_rgb_latency_flag_does_not_apply(
    mixed: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # before: `felt view raw_ep --rgb-latency 0` and `--rgb-latency 0.3` gave byte-identical videos
    # on a GoPro take, without a word
    take = mixed / "tc_episode_000"
    code, _, err = run_felt(
        ["view", str(take), "--out", str(tmp_path / "v.mp4"), "--rgb-latency", "0.3"], capsys
    )
    assert code == 0
    assert (
        "--rgb-latency 0.3 was not applied to 1 of 1 episodes (timecode clock: tc_episode_000)"
        in " ".join(err.split())
    )
    code, _, err = run_felt(
        ["view", str(mixed / "rx_episode_000"), "--out", str(tmp_path / "w.mp4"), "--rgb-latency", "0.3"],
        capsys,
    )
    assert code == 0 and "was not applied" not in err
