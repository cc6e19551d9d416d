"""The example raw set several sync test modules read (written once a session: tests/sync/conftest.py)."""

from __future__ import annotations

from feltcli.raw.demo import DemoConfig

EXAMPLE_RAW = DemoConfig(n_episodes=3, duration_s=2.0, width=320, height=240, dropout_episodes=(1,), seed=3)
"""Three 2 s episodes at 320 × 240, the second with a tactile dropout (rejected by the default gap)."""
