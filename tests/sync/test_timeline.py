"""Timestamp alignment against hand-computed cases (paper supplement, "Timestamp Alignment")."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from feltcli.sync.timeline import (
    EpisodeRejected,
    align_frames,
    check_robot_holes,
    check_stream_times,
    common_span,
    corrected_times,
    nearest_samples,
    resample_robot,
    robot_hole_s,
)

NO_LATENCY = {"rgb_latency_s": 0.0, "tactile_latency_s": 0.0, "robot_latency_s": 0.0}


def test_corrected_time_is_received_time_minus_latency() -> None:
    np.testing.assert_allclose(corrected_times(np.array([10.0, 10.5]), 0.315), [9.685, 10.185])


def test_latencies_pair_samples_of_the_same_physical_instant() -> None:
    # Physical instants 0, 0.1, ... 1.0 s. The frame of instant 0.5 arrives 315 ms late, its tactile
    # sample 20 ms late: after correction they pair up although their received times differ by 295 ms.
    physical = np.round(np.arange(0.0, 1.01, 0.1), 10)
    al = align_frames(
        physical[3:8] + 0.315,
        physical + 0.020,
        physical + 0.020,
        physical + 0.001,
        rgb_latency_s=0.315,
        tactile_latency_s=0.020,
        robot_latency_s=0.001,
    )
    np.testing.assert_array_equal(al.left_index, [3, 4, 5, 6, 7])
    np.testing.assert_allclose(al.left_gap_s, 0.0, atol=1e-12)
    np.testing.assert_allclose(al.frame_times, physical[3:8], atol=1e-12)
    # Latency with the wrong sign (added instead of subtracted) would shift the match by 3 samples.
    wrong = align_frames(
        physical[3:8] + 0.315, physical + 0.020, physical + 0.020, physical + 0.001, **NO_LATENCY
    )
    assert wrong.frame_start == 0 and wrong.n_frames == 4  # frames at 0.615.. only partly inside [0.02, 1.02]
    assert wrong.left_index[0] == 6


def test_nearest_sample_not_latest_before() -> None:
    samples = np.array([0.0, 1.0, 2.0])
    index, gap = nearest_samples(samples, np.array([0.9, 1.1, 1.6, 0.4]))
    np.testing.assert_array_equal(index, [1, 1, 2, 0])  # latest-before would give [0, 1, 1, 0]
    np.testing.assert_allclose(gap, [0.1, 0.1, 0.4, 0.4])


def test_exact_tie_takes_the_earlier_sample() -> None:
    index, gap = nearest_samples(np.array([0.0, 0.5, 1.0]), np.array([0.25, 0.75, 0.5]))
    np.testing.assert_array_equal(index, [0, 1, 1])
    np.testing.assert_allclose(gap, [0.25, 0.25, 0.0])


def test_nearest_with_jittered_samples() -> None:
    samples = np.array([0.000, 0.047, 0.081, 0.139, 0.170])  # ~23 Hz with jitter
    frames = np.array([0.0167, 0.0333, 0.050, 0.0667, 0.0833, 0.100, 0.1167, 0.1333, 0.150, 0.1667])
    index, _ = nearest_samples(samples, frames)
    np.testing.assert_array_equal(index, [0, 1, 1, 2, 2, 2, 3, 3, 3, 4])


def test_frames_are_trimmed_to_the_span_all_streams_cover() -> None:
    frames = np.arange(11, dtype=np.float64)  # 0..10 s
    left = np.arange(2.5, 8.0, 0.05)  # 2.5 .. 7.95
    right = np.arange(2.0, 7.26, 0.05)  # 2.0 .. 7.25
    robot = np.arange(1.0, 9.0, 0.01)
    al = align_frames(frames, left, right, robot, **NO_LATENCY)
    assert (al.frame_start, al.frame_stop) == (3, 8)
    np.testing.assert_array_equal(al.frame_times, [3, 4, 5, 6, 7])
    assert al.span_s[0] == pytest.approx(2.5) and al.span_s[1] == pytest.approx(7.25)
    assert al.n_frames_total == 11


@pytest.mark.parametrize(("gap_s", "rejected"), [(0.099, False), (0.101, True)])
def test_tactile_gap_limit_is_100_ms(gap_s: float, rejected: bool) -> None:
    # One pad has a hole: samples at 0 and 2·gap; the frame in the middle is `gap` from both.
    steady = np.arange(0.0, 0.41, 0.01)
    holed = np.concatenate([[0.0], np.arange(2 * gap_s, 0.41, 0.01)])
    frames = np.array([gap_s, 0.3])
    if rejected:
        with pytest.raises(EpisodeRejected, match=r"tactile dropout: frame 0 .* 101\.0 ms .*right-pad"):
            align_frames(frames, steady, holed, steady, **NO_LATENCY)
    else:
        al = align_frames(frames, steady, holed, steady, **NO_LATENCY)
        assert al.max_tactile_gap_s == pytest.approx(0.099)


def test_gap_limit_is_a_setting() -> None:
    t = np.arange(0.0, 1.0, 0.04)
    frames = np.arange(0.1, 0.9, 1 / 60)
    assert align_frames(frames, t, t, t, max_tactile_gap_s=0.021, **NO_LATENCY).n_frames == len(frames)
    with pytest.raises(EpisodeRejected, match="tactile dropout"):
        align_frames(frames, t, t, t, max_tactile_gap_s=0.019, **NO_LATENCY)


def test_slerp_midpoint_and_linear_position_and_width() -> None:
    times = np.array([0.0, 1.0])
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -4.0]])
    rot = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]])  # identity → 90° about z
    width = np.array([0.08, 0.02])
    state = resample_robot(times, pos, rot, width, np.array([0.0, 0.25, 0.5, 1.0]))
    np.testing.assert_allclose(state.eef_pos[2], [0.5, 1.0, -2.0])
    np.testing.assert_allclose(state.gripper_width, [0.08, 0.065, 0.05, 0.02])
    np.testing.assert_allclose(state.eef_rot_axis_angle[2], [0.0, 0.0, np.pi / 4], atol=1e-12)
    np.testing.assert_allclose(state.eef_rot_axis_angle[1], [0.0, 0.0, np.pi / 8], atol=1e-12)


def test_slerp_takes_the_short_way_across_the_rotvec_sign_flip() -> None:
    # 170° and 190° about x (the latter stored as −170°): the midpoint is 180°, not 0°.
    a = np.deg2rad(170.0)
    state = resample_robot(
        np.array([0.0, 1.0]),
        np.zeros((2, 3)),
        np.array([[a, 0, 0], [-a, 0, 0]]),
        np.zeros(2),
        np.array([0.5]),
    )
    angle = Rotation.from_rotvec(state.eef_rot_axis_angle[0]).magnitude()
    assert np.rad2deg(angle) == pytest.approx(180.0)


def test_robot_state_is_never_extrapolated() -> None:
    with pytest.raises(EpisodeRejected, match="never extrapolated"):
        resample_robot(
            np.array([0.0, 1.0]), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), np.array([0.5, 1.01])
        )


@pytest.mark.parametrize(
    ("times", "message"),
    [
        (np.array([0.0, 0.1, 0.05, 0.2]), "go backwards at sample 2"),
        (np.array([0.0, np.nan, 0.2]), "NaN or infinite"),
        (np.array([0.0, 0.1, 0.1, 0.2]), "duplicated timestamp"),
        (np.array([]), "no samples"),
    ],
)
def test_malformed_stamps_are_a_rejection_reason(times: np.ndarray, message: str) -> None:
    with pytest.raises(EpisodeRejected, match=message):
        check_stream_times(times, "robot log")
    good = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(EpisodeRejected, match=f"tactile left pad: .*{message}"):
        align_frames(good, times, good, good, **NO_LATENCY)


def test_streams_that_do_not_overlap_are_rejected() -> None:
    with pytest.raises(EpisodeRejected, match="do not overlap"):
        common_span({"a": np.array([0.0, 1.0]), "b": np.array([2.0, 3.0])})
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(EpisodeRejected, match="no video frame falls in the span"):
        align_frames(t + 5.0, t, t, t, **NO_LATENCY)


@settings(max_examples=60, deadline=None)
@given(
    periods=st.lists(st.floats(0.02, 0.06), min_size=8, max_size=60),
    frame_period=st.floats(1 / 90, 1 / 20),
    offset=st.floats(-0.5, 0.5),
)
def test_alignment_properties(periods: list[float], frame_period: float, offset: float) -> None:
    tactile = np.concatenate([[0.0], np.cumsum(periods)])
    robot = np.linspace(tactile[0] - 0.1, tactile[-1] + 0.1, 50)
    frames = np.arange(-0.5, tactile[-1] + 0.5, frame_period) + offset
    try:
        al = align_frames(frames, tactile, tactile, robot, **NO_LATENCY)
    except EpisodeRejected as exc:
        assert "no video frame" in exc.problem  # only when no frame lands inside the span
        return
    assert np.all(np.diff(al.frame_times) > 0)
    assert np.all(np.diff(al.left_index) >= 0)
    assert al.frame_times[0] >= tactile[0] and al.frame_times[-1] <= tactile[-1]
    # With no dropout the matched gap is at most half the largest sample spacing.
    assert al.max_tactile_gap_s <= max(periods) / 2 + 1e-12
    state = resample_robot(robot, np.zeros((50, 3)), np.zeros((50, 3)), np.linspace(0, 1, 50), al.frame_times)
    assert np.all(np.diff(state.gripper_width) >= 0)


def test_a_hole_in_the_robot_log_inside_the_span_rejects_naming_its_length_and_place() -> None:
    # A 10 s take at 60 fps, tactile at 50 Hz, a 60 Hz robot log with no sample from 4 s to 7 s.
    frames = np.arange(600) / 60
    tactile = np.arange(0.0, 10.01, 0.02)
    log = np.arange(0.0, 10.01, 1 / 60)
    holed = log[(log <= 4.0 + 1e-9) | (log >= 7.0 - 1e-9)]
    with pytest.raises(EpisodeRejected) as caught:
        align_frames(frames, tactile, tactile, holed, **NO_LATENCY)
    assert caught.value.stream == "robot log"
    # frames 241..419 (4.017..6.983 s) lie strictly inside the 3 s hole; 240 and 420 sit on samples
    assert caught.value.problem == (
        "robot log hole: no robot pose / gripper width sample for 3.000 s (4.000..7.000 s into the "
        "video); frames 241..419 would be interpolated across it (limit 100 ms)"
    )
    assert align_frames(frames, tactile, tactile, log, **NO_LATENCY).n_frames == 600


def test_a_robot_hole_outside_the_common_span_is_trimmed_not_rejected() -> None:
    frames = np.arange(600) / 60
    tactile = np.arange(2.0, 10.01, 0.02)  # the pads start at 2 s
    log = np.concatenate([[0.0], np.arange(1.5, 10.01, 1 / 60)])  # a lone sample, then 1.5 s of nothing
    al = align_frames(frames, tactile, tactile, log, **NO_LATENCY)
    assert al.frame_start == 120 and al.frame_times[0] == pytest.approx(2.0)


@pytest.mark.parametrize(("hole_s", "rejected"), [(0.099, False), (0.1, False), (0.101, True)])
def test_robot_gap_limit_is_100_ms(hole_s: float, rejected: bool) -> None:
    t0 = 1.7e9  # Unix-time stamps: a 100 ms step must not read as 100.0000002 ms
    robot = t0 + np.array([0.0, 0.05, 0.05 + hole_s, 0.2 + hole_s])
    frames = t0 + np.array([0.05 + hole_s / 2])
    if rejected:
        with pytest.raises(EpisodeRejected, match=r"for 0\.101 s .*frame 7 would be .*limit 100 ms"):
            check_robot_holes(robot, frames, first_frame_s=t0, first_index=7)
    else:
        check_robot_holes(robot, frames)
        assert robot_hole_s(robot, frames)[0] == pytest.approx(hole_s, abs=1e-6)


def test_robot_gap_is_a_setting_and_a_frame_on_a_sample_spans_no_hole() -> None:
    robot = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(robot_hole_s(robot, np.array([0.0, 0.25, 0.5, 1.0])), [0.0, 0.5, 0.0, 0.0])
    check_robot_holes(robot, np.array([0.0, 0.5, 1.0]))  # every frame on a sample: nothing interpolated
    t = np.arange(0.0, 1.0, 0.04)
    frames = np.arange(0.1, 0.9, 1 / 60)
    assert align_frames(frames, t, t, t, max_robot_gap_s=0.041, **NO_LATENCY).n_frames == len(frames)
    with pytest.raises(EpisodeRejected, match=r"robot log hole: .*0\.040 s .*limit 39 ms"):
        align_frames(frames, t, t, t, max_robot_gap_s=0.039, **NO_LATENCY)
