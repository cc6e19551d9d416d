"""The example data's bimanual takes (``make_demo_raw.py --cameras 2``, :mod:`feltcli.raw.demo_cameras`):
camera1 in ``camera1/`` with its own gripper, clock and truth; camera0's files as a single-camera take's."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_clocks import timecode_tags

SMALL = ["--episodes", "1", "--duration", "1.5", "--width", "128", "--height", "96", "--no-mask"]


def _make_demo_raw(args: list[str]) -> int:
    path = Path(__file__).resolve().parents[2] / "examples" / "make_demo_raw.py"
    spec = importlib.util.spec_from_file_location("make_demo_raw", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(args)


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same take written with one camera and with two."""
    root = tmp_path_factory.mktemp("demo_cameras")
    assert _make_demo_raw([str(root / "one"), *SMALL]) == 0
    assert _make_demo_raw([str(root / "two"), *SMALL, "--cameras", "2"]) == 0
    return root / "one" / "episode_000", root / "two" / "episode_000"


def test_camera0s_files_are_the_single_camera_takes(takes: tuple[Path, Path]) -> None:
    one, two = takes
    for name in ("tactile.json", "robot.csv", "rgb_timestamps.npy", "meta.json"):
        assert (one / name).read_bytes() == (two / name).read_bytes(), name
    assert not (one / "camera1").exists()
    assert sorted(p.name for p in (two / "camera1").iterdir()) == [
        "meta.json", "rgb.mp4", "robot.csv", "tactile.json", "truth.npz"
    ]  # fmt: skip


def test_camera1_films_its_own_gripper_on_a_timecode_a_fixed_phase_after_camera0(
    takes: tuple[Path, Path],
) -> None:
    _, two = takes
    truth0, truth1 = np.load(two / "truth.npz"), np.load(two / "camera1" / "truth.npz")
    period = 1 / DemoConfig().fps
    phase = (truth1["rgb_time"][0] - truth0["rgb_time"][0]) / period
    assert phase % 1 == pytest.approx(DemoConfig().extra_camera_phase, abs=1e-4)  # µs: float64 epoch
    assert abs(truth1["rgb_time"][0] - truth0["rgb_time"][0]) < 0.5  # one host clock for the rig
    assert not np.allclose(truth0["eef_pos"], truth1["eef_pos"])  # another gripper's motion
    offset = json.loads((two / "camera1" / "meta.json").read_text())["camera_clock_offset_s"]
    assert offset == pytest.approx(DemoConfig().extra_camera_clock_offset_s, abs=period / 2)
    camera_first = truth1["rgb_time"][0] - offset  # the first frame lies on the camera's timecode grid
    assert timecode_tags(camera_first, DemoConfig().fps)[1] == pytest.approx(camera_first, abs=1e-6)


def test_the_camera_count_is_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cameras must be 1..4"):
        generate_raw_dataset(tmp_path / "raw", DemoConfig(cameras=5))
