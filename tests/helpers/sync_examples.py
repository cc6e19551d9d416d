"""The example raw set several sync test modules read (written once a session: tests/sync/conftest.py)."""

from __future__ import annotations

from feltcli.raw.demo import DemoConfig

EXAMPLE_RAW = DemoConfig(n_episodes=3, duration_s=2.0, width=320, height=240, dropout_episodes=(1,), seed=3)
"""Three 2 s episodes at 320 × 240, the second with a tactile dropout (rejected by the default gap)."""

BIMANUAL_RAW = DemoConfig(
    n_episodes=2, duration_s=2.5, width=320, height=240, with_mask=False, frame_code=True, cameras=2, seed=5
)
"""Two 2.5 s bimanual takes at 320 × 240: camera0 timed by rgb_timestamps.npy, camera1 (its own
gripper, pads and robot log) by a GoPro timecode whose clock runs 1.25 s behind the host (its
meta.json says by how much), its frames 0.3 of a period after camera0's; every frame carries its index."""
