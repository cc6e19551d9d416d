"""A session's shared tactile bag and robot log, parsed once and cut per episode by time."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import InputError
from feltcli.raw.session import SharedStreams, shared_files

T0 = 1.7e9


def _write_bag(path: Path, left_times: np.ndarray, right_times: np.ndarray) -> None:
    def pad(times: np.ndarray, base: float) -> dict[str, list]:
        values = [[float(base + i % 7) / 10] * 384 for i in range(len(times))]
        return {"times": [float(t) for t in times], "values": values}

    bag = {"topic:/tactile_input_left": pad(left_times, 0), "topic:/tactile_input_right": pad(right_times, 1)}
    path.write_text(json.dumps(bag))


def _write_robot(path: Path, times: np.ndarray) -> None:
    lines = ["timestamp,x,y,z,rx,ry,rz,gripper_width"]
    lines += [f"{t:.6f},{i},0,0,0,0,0.1,0.05" for i, t in enumerate(times)]
    path.write_text("\n".join(lines) + "\n")


def test_no_shared_files_means_no_session_streams(tmp_path: Path) -> None:
    assert shared_files(tmp_path) == (None, None)
    assert SharedStreams.prepare(tmp_path, tmp_path / "cache") is None


def test_shared_streams_are_parsed_once_and_cut_to_each_episodes_span(tmp_path: Path) -> None:
    left = T0 + np.arange(0, 100, 1 / 23)
    right = T0 + 0.01 + np.arange(0, 100, 1 / 23)
    _write_bag(tmp_path / "tactile.json", left, right)
    _write_robot(tmp_path / "robot.csv", T0 + np.arange(0, 100, 1 / 60))
    shared = SharedStreams.prepare(tmp_path, tmp_path / "cache")
    assert shared is not None and shared.tactile_source == tmp_path / "tactile.json"
    (tmp_path / "tactile.json").unlink()  # episodes read the parsed arrays, never the bag again
    tactile = shared.cut_tactile(T0 + 10.0, T0 + 20.0)
    inside = (left >= T0 + 10.0) & (left <= T0 + 20.0)
    np.testing.assert_array_equal(tactile.left.times, left[inside])
    assert tactile.left.values.shape == (inside.sum(), 12, 32)
    np.testing.assert_allclose(tactile.left.values[:, 0, 0], (np.flatnonzero(inside) % 7) / 10, rtol=1e-6)
    robot = shared.cut_robot(T0 + 10.0, T0 + 20.0, margin_s=0.5)
    log = np.array([float(f"{t:.6f}") for t in T0 + np.arange(0, 100, 1 / 60)])  # as the CSV holds them
    # the margins' samples and no other: none beyond them is added "to interpolate"
    np.testing.assert_array_equal(robot.times, log[(log >= T0 + 9.5) & (log <= T0 + 20.5)])
    np.testing.assert_array_equal(robot.eef_pos[:, 0], np.round((robot.times - T0) * 60))
    assert shared.cut_robot(T0 + 10.0, T0 + 20.0).times[0] >= T0 + 10.0


def test_an_episode_outside_the_shared_streams_is_rejected_naming_the_file(tmp_path: Path) -> None:
    _write_bag(tmp_path / "tactile.json", T0 + np.arange(0, 10, 0.05), T0 + np.arange(0, 10, 0.05))
    _write_robot(tmp_path / "robot.csv", T0 + np.arange(0, 10, 1 / 60))
    shared = SharedStreams.prepare(tmp_path, tmp_path / "cache")
    assert shared is not None
    with pytest.raises(InputError, match="does not cover this episode") as caught:
        shared.cut_tactile(T0 + 50, T0 + 60)
    assert caught.value.path == str(tmp_path / "tactile.json")
    assert (
        "the session tactile bag has no left-pad sample between 1700000050.000 and 1700000060.000 s"
        in str(caught.value)
    )
    with pytest.raises(InputError, match="the session robot log has no sample between 1700000050.000 and"):
        shared.cut_robot(T0 + 50, T0 + 60)


def test_lone_samples_far_outside_an_episode_do_not_cover_it(tmp_path: Path) -> None:
    """Issue 34: two lone samples 1000 s before and after a take, the take has none of its own;
    before, one sample beyond each edge of the cut was kept and the two "covered" the take."""
    take = (T0 + 1000.0, T0 + 1010.0)
    before, after = T0 + np.arange(0, 10, 1 / 60), T0 + 2010 + np.arange(0, 10, 1 / 60)
    _write_robot(tmp_path / "robot.csv", np.concatenate([before, after]))
    _write_bag(tmp_path / "tactile.json", np.concatenate([before, after]), np.concatenate([before, after]))
    shared = SharedStreams.prepare(tmp_path, tmp_path / "cache")
    assert shared is not None
    with pytest.raises(InputError) as caught:
        shared.cut_robot(*take, margin_s=1.0)
    assert caught.value.path == str(tmp_path / "robot.csv")
    assert caught.value.problem.startswith(
        "the session robot log has no sample between 1700001000.000 and 1700001010.000 s"
    )
    gap_before = take[0] - before[-1]
    assert (
        f"its nearest samples are {gap_before:.3f} s before and 1000.000 s after them" in caught.value.problem
    )
    with pytest.raises(
        InputError, match="the session tactile bag has no left-pad sample between 1700001000.000"
    ):
        shared.cut_tactile(*take, margin_s=1.0)
    # a sample within the margin is a neighbour, never coverage: the take itself must hold one
    with pytest.raises(InputError, match="the session robot log has no sample between"):
        shared.cut_robot(before[-1] + 0.5, before[-1] + 5.0, margin_s=1.0)
    assert len(shared.cut_robot(before[-1] - 0.01, before[-1] + 5.0, margin_s=1.0).times) == 61


def test_a_shared_stream_out_of_time_order_or_twice_present_fails_before_any_episode(tmp_path: Path) -> None:
    times = T0 + np.arange(0, 10, 0.05)
    times[40] = times[38]
    _write_bag(tmp_path / "tactile.json", times, T0 + np.arange(0, 10, 0.05))
    with pytest.raises(InputError, match="do not increase at sample 40"):
        SharedStreams.prepare(tmp_path, tmp_path / "cache")
    np.savez(tmp_path / "tactile.npz", left=np.zeros((1, 12, 32)))
    with pytest.raises(InputError, match="has both tactile.json and tactile.npz"):
        shared_files(tmp_path)
