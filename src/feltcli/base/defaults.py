"""Defaults and names that both the core modules and the `felt` help use, in one module that imports
nothing: ``felt COMMAND --help`` shows them without importing torch, zarr or OpenCV.

The core modules take these values from here (``feltcli.sync.timeline.RGB_LATENCY_S`` is this
``RGB_LATENCY_S``), so each has one source. The last block copies names that
:mod:`feltcli.train.loop` and :mod:`feltcli.model.generator` define themselves; ``tests/test_cli.py`` checks
that the copies agree.
"""

from __future__ import annotations

# Replay-buffer keys (the Diffusion Policy / UMI layout).
DEFAULT_RGB_KEY = "camera0_rgb"
DEFAULT_TACTILE_KEY = "camera0_tactile"
"""The key Touch-in-the-Wild-style visuo-tactile policies read, so they train on generated data unchanged."""
PAD_SHAPE: tuple[int, int] = (12, 32)
"""One FlexiTac pad: 12×32 cells (paper supplement, "Collection Hardware")."""
TACTILE_SHAPE: tuple[int, int] = (PAD_SHAPE[0], 2 * PAD_SHAPE[1])
"""One tactile image: two 12×32 FlexiTac pads side by side, left | right (paper supplement, "sensors")."""
GRIPPER_KEY = "robot0_gripper_width"
"""The gripper width (m) `felt sync` writes (``no-grasp``, felt view's chart)."""
TIMESTAMP_KEY = "timestamp"
"""Each frame's time (s) `felt sync` writes."""

# felt sync: the paper's supplement, "Timestamp Alignment".
RGB_LATENCY_S = 0.315
"""GoPro→HDMI capture latency (paper supplement, "Timestamp Alignment"), QR-code calibrated."""
TACTILE_LATENCY_S = 0.020
"""FlexiTac tactile latency (paper supplement, "Timestamp Alignment")."""
ROBOT_LATENCY_S = 0.001
"""xArm7 robot-state latency (paper supplement, "Timestamp Alignment")."""
QR_LATENCY_S = 0.09
"""QR clock: the phone shows a time this long before the camera captures it (Touch-in-the-Wild's default)."""
QR_SEARCH_S = 10.0
"""QR clock: how far into a video to look for the code (Touch-in-the-Wild films it at the start)."""
FRAME_CLOCKS: tuple[str, ...] = ("auto", "timestamps", "meta", "timecode", "qr")
"""felt sync --clock: where frame times come from; ``auto`` takes the first that exists, in this order."""
MAX_TACTILE_GAP_S = 0.100
"""Episodes whose largest RGB-to-tactile matching gap exceeds this are excluded (paper supplement)."""
MAX_ROBOT_GAP_S = 0.100
"""Robot pose and gripper width are interpolated only between samples at most this far apart: the
paper's 100 ms tactile rule applied to the robot log; a frame inside a wider hole rejects its episode."""
MAX_CAMERA_MISS_SHARE = 0.05
"""camera1..: an episode is rejected when, for more than this share of camera0's frames, the camera
has no frame within half a frame period (dropped frames, or a clock that is wrong)."""
OUTPUT_SIZE = 224
"""Stored frame side (paper supplement, "Timestamp Alignment": centre-cropped and resized to 224×224)."""
ARUCO_DICT = "DICT_4X4_50"
ARUCO_DETECT_WIDTH = 720
"""Tags are detected on the luma reduced by a whole factor to at most this width (2704 → 676,
1920 → 640): far cheaper than detecting at full resolution, with 100 % recall against it on the
example dataset (``bench/sync_bench.py`` prints the recall and the time)."""
INPAINT_METHOD = "fill"
IMAGE_CODEC = "jpegxl"
BLOCK_FRAMES = 128
"""Rows per block: a 224² RGB block is 19 MB; bigger blocks amortize the per-block low-dim writes."""

# felt augment
AUGMENT_MODES: tuple[str, ...] = ("tactile", "latent")
LATENT_POOLS: tuple[str, ...] = ("none", "mean")
AUGMENT_BATCH_SIZE = 32

# felt metrics
LPIPS_SIZE: tuple[int, int] = (48, 256)

# felt baseline: the prediction key each baseline writes by default.
BASELINE_KEYS = {
    "nn": "camera0_tactile_pred_nn",
    "zeros": "camera0_tactile_pred_zeros",
    "mean-train-frame": "camera0_tactile_pred_mean",
}

# felt train: copies of feltcli.train.config.PRESETS, feltcli.model.inference.PRECISIONS and ABLATIONS.
TRAIN_PRESETS: tuple[str, ...] = ("tiny", "paper")
TRAIN_PRESET_DEFAULTS: dict[str, dict[str, float]] = {
    "tiny": {"epochs": 7, "batch_size": 16, "lr": 2e-3},
    "paper": {"epochs": 40, "batch_size": 128, "lr": 2e-4},
}
"""What each preset sets for the flags ``felt train --help`` shows (copies of feltcli.train.config's)."""


def preset_defaults_help(setting: str) -> str:
    """``[default: 7 (tiny), 40 (paper)]`` for a setting of :data:`TRAIN_PRESET_DEFAULTS`."""
    shown = ", ".join(f"{values[setting]:g} ({name})" for name, values in TRAIN_PRESET_DEFAULTS.items())
    return f"\\[default: {shown}]"


TRAIN_PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "fp16")
ABLATIONS: tuple[str, ...] = ("none", "no-panel-exchange", "single-decoder", "no-conv-head")
