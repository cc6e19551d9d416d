"""Raw-layout readers: hand-written tiny files, each broken input an InputError naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from feltcli.base.errors import InputError
from feltcli.raw.episode import (
    RawEpisode,
    find_episodes,
    read_mask,
    read_meta,
    read_rgb_timestamps,
    read_robot,
    read_tactile,
)

HEADER = "timestamp,x,y,z,rx,ry,rz,gripper_width"


def pad(value: float) -> list[float]:
    return [value] * (12 * 32)


def write_tactile_json(path: Path, left_rows: list, right_rows: list | None = None) -> Path:
    right_rows = left_rows if right_rows is None else right_rows
    doc = {
        "topic:/tactile_input_left": {
            "times": [1.0 + 0.05 * i for i in range(len(left_rows))],
            "values": left_rows,
        },
        "topic:/tactile_input_right": {
            "times": [1.01 + 0.05 * i for i in range(len(right_rows))],
            "values": right_rows,
        },
    }
    path.write_text(json.dumps(doc))
    return path


def test_tactile_json_rows_become_12x32_pads_in_row_major_order(tmp_path: Path) -> None:
    row = list(np.arange(384, dtype=float) / 1000)
    tac = read_tactile(write_tactile_json(tmp_path / "tactile.json", [row, pad(0.5)], [pad(0.25)]))
    assert tac.left.values.shape == (2, 12, 32) and tac.left.values.dtype == np.float32
    assert tac.left.values[0, 1, 0] == pytest.approx(0.032)  # row 1, column 0 is element 32
    assert tac.left.values[0, 11, 31] == pytest.approx(0.383)
    np.testing.assert_allclose(tac.left.times, [1.0, 1.05])
    assert tac.right.values.shape == (1, 12, 32) and tac.right.values[0, 3, 4] == 0.25
    np.testing.assert_allclose(tac.right.times, [1.01])


def test_tactile_npz_equals_json(tmp_path: Path) -> None:
    rows = [pad(0.1), pad(0.2), pad(0.3)]
    from_json = read_tactile(write_tactile_json(tmp_path / "tactile.json", rows))
    np.savez(
        tmp_path / "tactile.npz",
        left_times=from_json.left.times,
        left=from_json.left.values,
        right_times=from_json.right.times,
        right=from_json.right.values,
    )
    from_npz = read_tactile(tmp_path / "tactile.npz")
    for side in ("left", "right"):
        np.testing.assert_array_equal(getattr(from_npz, side).values, getattr(from_json, side).values)
        np.testing.assert_array_equal(getattr(from_npz, side).times, getattr(from_json, side).times)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "bad JSON"),
        ("[1, 2]", "JSON object"),
        ('{"topic:/tactile_input_left": {"times": [], "values": []}}', "tactile_input_right"),
    ],
)
def test_broken_tactile_json_names_the_file(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "tactile.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as info:
        read_tactile(path)
    assert info.value.path == str(path)


def test_wrong_pad_shape_is_reported_with_the_row(tmp_path: Path) -> None:
    path = write_tactile_json(tmp_path / "tactile.json", [pad(0.1), [0.0] * 380])
    with pytest.raises(InputError, match=r"row 1 has 380 values, expected 384 .*wrong pad shape"):
        read_tactile(path)
    transposed = {"left": np.zeros((2, 32, 12)), "right": np.zeros((2, 12, 32))}
    np.savez(tmp_path / "tactile.npz", left_times=np.zeros(2), right_times=np.zeros(2), **transposed)
    with pytest.raises(InputError, match="wrong pad shape"):
        read_tactile(tmp_path / "tactile.npz")


def test_tactile_times_must_match_the_rows(tmp_path: Path) -> None:
    doc = {
        "topic:/tactile_input_left": {"times": [0.0], "values": [pad(0), pad(0)]},
        "topic:/tactile_input_right": {"times": [0.0, 1.0], "values": [pad(0), pad(0)]},
    }
    (tmp_path / "tactile.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="1 times for 2 samples"):
        read_tactile(tmp_path / "tactile.json")


def test_tactile_npz_missing_array_and_nan_values(tmp_path: Path) -> None:
    np.savez(tmp_path / "tactile.npz", left_times=np.zeros(1), left=np.zeros((1, 12, 32)))
    with pytest.raises(InputError, match=r"missing arrays \['right_times', 'right'\]"):
        read_tactile(tmp_path / "tactile.npz")
    values = np.zeros((2, 12, 32))
    values[1, 2, 3] = np.nan
    np.savez(
        tmp_path / "tactile.npz",
        left_times=np.arange(2.0),
        left=values,
        right_times=np.arange(2.0),
        right=values,
    )
    with pytest.raises(InputError, match="1 NaN"):
        read_tactile(tmp_path / "tactile.npz")
    (tmp_path / "tactile.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(InputError, match="not a readable .npz"):
        read_tactile(tmp_path / "tactile.npz")


def test_robot_csv_columns(tmp_path: Path) -> None:
    path = tmp_path / "robot.csv"
    path.write_text(f"{HEADER}\n1.0,0.1,0.2,0.3,0,0,1.5,0.08\n1.5,0.2,0.3,0.4,0,0,1.6,0.07\n")
    log = read_robot(path)
    np.testing.assert_array_equal(log.times, [1.0, 1.5])
    np.testing.assert_array_equal(log.eef_pos[1], [0.2, 0.3, 0.4])
    np.testing.assert_array_equal(log.eef_rot_axis_angle[:, 2], [1.5, 1.6])
    np.testing.assert_array_equal(log.gripper_width, [0.08, 0.07])


def test_robot_npz_equals_csv(tmp_path: Path) -> None:
    (tmp_path / "robot.csv").write_text(
        f"{HEADER}\n1.0,0.1,0.2,0.3,0,0,1.5,0.08\n1.5,0.2,0.3,0.4,0,0,1.6,0.07\n"
    )
    csv_log = read_robot(tmp_path / "robot.csv")
    np.savez(
        tmp_path / "robot.npz",
        timestamp=csv_log.times,
        eef_pos=csv_log.eef_pos,
        eef_rot_axis_angle=csv_log.eef_rot_axis_angle,
        gripper_width=csv_log.gripper_width[:, None],  # (R, 1) is accepted too
    )
    npz_log = read_robot(tmp_path / "robot.npz")
    for name in ("times", "eef_pos", "eef_rot_axis_angle", "gripper_width"):
        np.testing.assert_array_equal(getattr(npz_log, name), getattr(csv_log, name))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("t,x,y,z\n1,2,3,4\n", "header is t,x,y,z"),
        (f"{HEADER}\n1,2,3\n", "line 2 has 3 fields"),
        (f"{HEADER}\n1,0,0,0,0,0,0,0.08\n2,0,0,abc,0,0,0,0.08\n", "line 3: could not convert"),
        (f"{HEADER}\n1,0,0,nan,0,0,0,0.08\n", "eef_pos has 1 NaN"),
        (f"{HEADER}\n", "no samples"),
        ("\n", "header is \\(empty\\)"),
        ("", "empty \\(0 bytes\\)"),  # a 0-byte file is named as such
    ],
)
def test_broken_robot_csv_names_the_file_and_line(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "robot.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as info:
        read_robot(path)
    assert info.value.path == str(path)


def test_robot_npz_shape_mismatch(tmp_path: Path) -> None:
    arrays = {
        "eef_pos": np.zeros((3, 3)),
        "eef_rot_axis_angle": np.zeros((2, 3)),
        "gripper_width": np.zeros(3),
    }
    np.savez(tmp_path / "robot.npz", timestamp=np.arange(3.0), **arrays)
    with pytest.raises(InputError, match="have 3, 2, 3 rows"):
        read_robot(tmp_path / "robot.npz")


def test_meta_overrides_and_bad_values(tmp_path: Path) -> None:
    path = tmp_path / "meta.json"
    assert read_meta(path).rgb_latency_s is None  # no file: no overrides
    path.write_text(json.dumps({"video_start_time": 1700000000.0, "rgb_latency_s": 0.3, "mask": "mask.png"}))
    meta = read_meta(path)
    assert (meta.video_start_time, meta.rgb_latency_s, meta.tactile_latency_s, meta.mask) == (
        1700000000.0,
        0.3,
        None,
        "mask.png",
    )
    path.write_text(json.dumps({"rgb_latency": 0.3}))
    known = r"unknown keys: rgb_latency \(known: camera_clock_offset_s, clock, mask, "
    with pytest.raises(InputError, match=known):
        read_meta(path)
    path.write_text(json.dumps({"rgb_latency_s": "0.3"}))
    with pytest.raises(InputError, match="must be a finite number"):
        read_meta(path)


def test_episodes_are_sorted_and_hidden_folders_skipped(tmp_path: Path) -> None:
    for name in ("ep_b", "ep_a", ".cache", "ep_c"):
        (tmp_path / name).mkdir()
    (tmp_path / "notes.txt").write_text("x")
    assert [e.name for e in find_episodes(tmp_path)] == ["ep_a", "ep_b", "ep_c"]
    with pytest.raises(InputError, match="no such raw-data folder"):
        find_episodes(tmp_path / "missing")
    with pytest.raises(InputError, match="holds no episode folders"):
        find_episodes(tmp_path / "ep_a")


def test_an_episode_needs_exactly_one_tactile_and_one_robot_file(tmp_path: Path) -> None:
    ep = RawEpisode("ep", tmp_path)
    with pytest.raises(InputError, match="missing tactile.json or tactile.npz"):
        ep.tactile()
    (tmp_path / "tactile.json").write_text("{}")
    (tmp_path / "tactile.npz").write_bytes(b"")
    with pytest.raises(InputError, match="has both tactile.json and tactile.npz"):
        ep.tactile()
    (tmp_path / "robot.npz").write_bytes(b"")
    assert ep.robot() == tmp_path / "robot.npz"


def test_rgb_timestamps(tmp_path: Path) -> None:
    np.save(tmp_path / "rgb_timestamps.npy", np.array([1.0, 2.0]))
    np.testing.assert_array_equal(read_rgb_timestamps(tmp_path / "rgb_timestamps.npy"), [1.0, 2.0])
    np.save(tmp_path / "rgb_timestamps.npy", np.zeros((2, 2)))
    with pytest.raises(InputError, match="expected float64 \\(n_frames,\\)"):
        read_rgb_timestamps(tmp_path / "rgb_timestamps.npy")


def test_mask_is_a_keep_map_of_the_frame_size(tmp_path: Path) -> None:
    image = np.full((6, 8), 255, dtype=np.uint8)
    image[1:3, 2:4] = 0
    cv2.imwrite(str(tmp_path / "mask.png"), image)
    keep = read_mask(tmp_path / "mask.png", (8, 6))
    assert keep.dtype == bool and keep.shape == (6, 8) and (~keep).sum() == 4 and not keep[1, 2]
    with pytest.raises(InputError, match="mask is 8×6 but the video frames are 16×12"):
        read_mask(tmp_path / "mask.png", (16, 12))
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable image"):
        read_mask(tmp_path / "bad.png", (8, 6))


def test_a_truncated_tactile_json_says_truncated_and_a_broken_one_does_not(tmp_path: Path) -> None:
    path = write_tactile_json(tmp_path / "tactile.json", [pad(0.1), pad(0.2), pad(0.3)])
    text = path.read_text()
    path.write_text(text[: len(text) // 2])  # cut off mid-value, as by a full disk or a killed copy
    with pytest.raises(InputError, match=r"bad JSON: .* the end of the file: truncated\?$"):
        read_tactile(path)
    path.write_text(text[: len(text) // 2] + "\n")  # a trailing newline: still the end
    with pytest.raises(InputError, match=r"truncated\?"):
        read_tactile(path)
    path.write_text("{not json" + text)  # broken near the start: no guess
    with pytest.raises(InputError, match="bad JSON") as info:
        read_tactile(path)
    assert "truncated" not in info.value.problem and info.value.problem.endswith("column 2")


@pytest.mark.parametrize("name", ["tactile.json", "tactile.npz", "robot.csv", "robot.npz"])
def test_a_0_byte_stream_file_is_called_empty(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.write_bytes(b"")
    read = read_tactile if name.startswith("tactile") else read_robot
    with pytest.raises(InputError, match=r"empty \(0 bytes\)") as info:
        read(path)
    assert info.value.path == str(path)


@pytest.mark.parametrize("mask", ["../../etc/x.png", "../mask.png", "/etc/x.png", "masks/../../x.png"])
def test_a_meta_json_mask_outside_the_episode_folder_is_refused_by_name(tmp_path: Path, mask: str) -> None:
    path = tmp_path / "meta.json"
    path.write_text(json.dumps({"mask": mask}))
    with pytest.raises(InputError) as info:
        read_meta(path)
    assert info.value.problem == f"meta.json mask leads outside the episode folder: {mask!r}"
    assert info.value.path == str(tmp_path) and "--mask FILE" in str(info.value)


def test_a_meta_json_mask_in_a_subfolder_of_the_episode_is_its_own(tmp_path: Path) -> None:
    path = tmp_path / "meta.json"
    path.write_text(json.dumps({"mask": "masks/../masks/m.png"}))
    assert read_meta(path).mask == "masks/../masks/m.png"
