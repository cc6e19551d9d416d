"""The latency report's JSON (the issue-25 schema) and reading it back for `felt sync --latencies`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from feltcli.base.errors import InputError
from feltcli.base.outputs import write_json_report
from feltcli.latency.estimate import Pooled
from feltcli.latency.report import EpisodeLatency, LatencyReport, RgbClock, read_latencies
from feltcli.latency.search import LagFit


def _report(tactile_ok: bool = True) -> LatencyReport:
    rgb = LagFit(status="ok", latency_s=0.262, standard_error_s=0.002, confidence=0.9)
    tactile = (
        LagFit(status="ok", latency_s=0.047, standard_error_s=0.003, confidence=0.8)
        if tactile_ok
        else LagFit.undetermined("no contact on the pads")
    )
    pooled_tactile = Pooled(0.047, (0.041, 0.052), 1) if tactile_ok else Pooled(None, None, 0)
    return LatencyReport(
        configured={"rgb": 0.315, "tactile": 0.02, "robot": 0.001},
        episodes=[EpisodeLatency("ep0", rgb, tactile)],
        pooled={"rgb": Pooled(0.262, (0.258, 0.266), 1), "tactile": pooled_tactile},
    )


def test_to_dict_is_exactly_the_issue_schema_plus_one_detail_key() -> None:
    data = _report().to_dict()
    assert list(data)[-1] == "detail"
    del data["detail"]
    assert data == {
        "reference": "robot",
        "rgb_latency_s": {"estimate": 0.262, "ci95": [0.258, 0.266], "episodes_used": 1},
        "tactile_latency_s": {"estimate": 0.047, "ci95": [0.041, 0.052], "episodes_used": 1},
        "configured": {"rgb": 0.315, "tactile": 0.02, "robot": 0.001},
        "episodes": [
            {"name": "ep0", "status": "ok", "reason": "", "rgb_latency_s": 0.262,
             "tactile_latency_s": 0.047, "confidence": 0.8},
        ],
    }  # fmt: skip


def test_an_episode_with_one_stream_determined_is_ok_and_names_the_other_ones_reason() -> None:
    report = _report(tactile_ok=False)
    (episode,) = report.to_dict()["episodes"]
    assert episode["status"] == "ok" and episode["tactile_latency_s"] is None
    assert episode["reason"] == "tactile: no contact on the pads"
    assert report.sync_flags() == "--rgb-latency 0.262"


def test_the_sync_flags_round_to_milliseconds() -> None:
    assert _report().sync_flags() == "--rgb-latency 0.262 --tactile-latency 0.047"


def test_read_latencies_takes_the_pooled_estimates_of_a_written_report(tmp_path: Path) -> None:
    path = tmp_path / "latency.json"
    write_json_report(path, _report().to_dict(), command="latency")
    assert read_latencies(path) == {"rgb_latency_s": 0.262, "tactile_latency_s": 0.047}


def test_read_latencies_leaves_out_a_stream_no_episode_determined(tmp_path: Path) -> None:
    path = tmp_path / "latency.json"
    path.write_text(json.dumps(_report(tactile_ok=False).to_dict()))
    assert read_latencies(path) == {"rgb_latency_s": 0.262}


def _with(**changes: object) -> dict:
    data = _report().to_dict()
    data.update(changes)
    return data


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "bad JSON"),
        (json.dumps([1, 2]), "not a latency report"),
        (json.dumps(_with(reference="camera")), "not a latency report"),
        (json.dumps(_with(rgb_latency_s=0.26)), 'missing "rgb_latency_s"'),
        (json.dumps(_with(rgb_latency_s={"estimate": -0.1})), "finite number of seconds >= 0"),
        (json.dumps(_with(rgb_latency_s={"estimate": "0.26"})), "finite number of seconds >= 0"),
        (json.dumps(_with(rgb_latency_s={"estimate": True})), "finite number of seconds >= 0"),
        (
            json.dumps(_with(rgb_latency_s={"estimate": None}, tactile_latency_s={"estimate": None})),
            "determined no latency",
        ),
    ],
)
def test_read_latencies_refuses_what_is_not_a_usable_report(
    tmp_path: Path, content: str, message: str
) -> None:
    path = tmp_path / "latency.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as info:
        read_latencies(path)
    assert info.value.path == str(path)


def test_read_latencies_names_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        read_latencies(tmp_path / "nope.json")


def _with_clock_detail(family: str, value: object) -> dict:
    data = _report().to_dict()
    data["detail"]["rgb_by_clock"][family] = {"flag": "x", "value": {"estimate": value}}
    return data


def test_read_latencies_takes_the_capture_clock_corrections_from_the_detail(tmp_path: Path) -> None:
    path = tmp_path / "latency.json"
    data = _with_clock_detail("timecode", -0.2)
    data["detail"]["rgb_by_clock"]["qr"] = {"value": {"estimate": 0.15}}
    path.write_text(json.dumps(data))
    assert read_latencies(path) == {
        "rgb_latency_s": 0.262,
        "tactile_latency_s": 0.047,
        "camera_clock_offset_s": -0.2,  # an offset may be negative
        "qr_latency_s": 0.15,
    }


@pytest.mark.parametrize(
    ("family", "value", "message"),
    [
        ("qr", -0.01, "must be >= 0"),
        ("timecode", "0.2", "finite number"),
        ("timecode", True, "finite number"),
    ],
)
def test_read_latencies_refuses_a_bad_clock_correction(
    tmp_path: Path, family: str, value: object, message: str
) -> None:
    path = tmp_path / "latency.json"
    path.write_text(json.dumps(_with_clock_detail(family, value)))
    with pytest.raises(InputError, match=message):
        read_latencies(path)


def test_the_detail_of_a_receive_clock_episode_suggests_its_rgb_latency() -> None:
    rgb = LagFit(status="ok", latency_s=0.262, standard_error_s=0.002, confidence=0.9)
    tactile = LagFit(status="ok", latency_s=0.047, standard_error_s=0.003, confidence=0.8)
    clock = RgbClock("timestamps", applied_rgb_s=0.315, setting_s=0.315, set_in_meta=False)
    timecode = RgbClock("timecode", applied_rgb_s=0.0, setting_s=0.5, set_in_meta=False)
    shifted = LagFit(status="ok", latency_s=-0.2, standard_error_s=0.002, confidence=0.9)
    report = LatencyReport.pool(
        {"rgb": 0.315, "tactile": 0.02, "robot": 0.001},
        [
            EpisodeLatency("a", rgb, tactile, clock=clock),
            EpisodeLatency("b", shifted, tactile, clock=timecode),
        ],
    )
    assert report.episodes[0].rgb_correction_s == 0.262
    assert report.episodes[1].rgb_correction_s == pytest.approx(0.7)  # 0.5 − (−0.2 − 0)
    assert report.pooled["rgb"].estimate_s == 0.262 and report.pooled["rgb"].episodes_used == 1
    assert report.pooled["tactile"].episodes_used == 2
    assert report.sync_flags() == "--rgb-latency 0.262 --tactile-latency 0.047 --camera-clock-offset 0.700"
