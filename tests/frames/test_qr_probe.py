"""The QR clock's probe (one frame in 0.2 s, then the exact frame) and the lead-in it finds: the
frames up to the last readable code and the black stretch right after it (Touch-in-the-Wild's cut
marker)."""

from __future__ import annotations

from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from feltcli.frames.video import probe_video
from feltcli.frames.video_clock import QR_PROBE_INTERVAL_S, ClockError, read_qr

T0 = 1_700_000_000.0
RATE = 30


def _video(path: Path, kinds: str) -> Path:
    """One frame per letter: ``q`` shows a QR of its host time (T0 + index / RATE), ``b`` is black
    (a covered lens with a little noise), ``.`` is a grey scene with a moving bar."""
    rng = np.random.default_rng(0)
    encoder = cv2.QRCodeEncoder.create()
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=RATE)
        stream.width, stream.height, stream.pix_fmt = 320, 240, "yuv420p"
        stream.options = {"crf": "10"}
        for i, kind in enumerate(kinds):
            image = np.full((240, 320, 3), 90, np.uint8)
            image[:, (i * 5) % 300 : (i * 5) % 300 + 20] = 200
            if kind == "q":
                code = encoder.encode(f"{T0 + i / RATE:.6f}")
                big = cv2.resize(code, None, fx=6, fy=6, interpolation=cv2.INTER_NEAREST)
                big = np.pad(big, 12, constant_values=255)
                image[: big.shape[0], : big.shape[1]] = big[..., None]
            elif kind == "b":
                image = rng.integers(0, 8, size=image.shape, dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


@pytest.mark.parametrize("interval", [0.0, QR_PROBE_INTERVAL_S])
def test_the_probe_finds_the_first_readable_frame_and_the_lead_in_ends_after_the_black(
    tmp_path: Path, interval: float
) -> None:
    kinds = "." * 7 + "q" * 20 + "." * 2 + "b" * 9 + "." * 20  # a code first at frame 7
    info = probe_video(_video(tmp_path / "titw.mp4", kinds))
    reading = read_qr(info, latency_s=0.0, probe_interval_s=interval)
    assert reading is not None and reading.lead_in is not None
    # frame 7 shows T0 + 7/30: every frame's time follows from it
    assert reading.clock.frame_times(info)[0] == pytest.approx(T0, abs=1e-6)
    assert "at 0.23 s" in reading.clock.detail
    lead_in = reading.lead_in
    assert (lead_in.last_code_frame, lead_in.black_frames, lead_in.frames) == (26, 9, 38)


def test_without_a_black_stretch_the_lead_in_ends_at_the_last_code(tmp_path: Path) -> None:
    kinds = "q" * 14 + "." * 60 + "b" * 5 + "." * 5  # the later dark frames are the demonstration's
    info = probe_video(_video(tmp_path / "qr.mp4", kinds))
    reading = read_qr(info, latency_s=0.0, probe_interval_s=QR_PROBE_INTERVAL_S)
    assert reading is not None and reading.lead_in is not None
    assert (reading.lead_in.frames, reading.lead_in.last_code_frame, reading.lead_in.black_frames) == (
        14,
        13,
        0,
    )


def test_black_to_the_end_is_a_named_error_and_no_code_is_none(tmp_path: Path) -> None:
    info = probe_video(_video(tmp_path / "black.mp4", "q" * 10 + "b" * 20))
    with pytest.raises(
        ClockError, match=r"the QR lead-in never ends: .* from 0\.33 s \(frame 10\) to its end"
    ):
        read_qr(info, probe_interval_s=QR_PROBE_INTERVAL_S)
    assert read_qr(info, lead_in=False) is not None  # the clock alone is fine (--keep-lead-in)
    plain = probe_video(_video(tmp_path / "plain.mp4", "." * 40))
    assert read_qr(plain, probe_interval_s=QR_PROBE_INTERVAL_S) is None


def test_the_probe_tries_one_frame_in_a_fifth_of_a_second(tmp_path: Path) -> None:
    # a code on one frame only, between two probes (frames 0, 6, 12, ... at 30 fps): the probe skips
    # it, the every-frame search (the QR as the only clock) finds it
    info = probe_video(_video(tmp_path / "flash.mp4", "." * 10 + "q" + "." * 19))
    assert read_qr(info, probe_interval_s=QR_PROBE_INTERVAL_S, lead_in=False) is None
    found = read_qr(info, lead_in=False)
    assert found is not None and found.clock.anchor_pts == info.pts[10]
