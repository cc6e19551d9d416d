"""The real LeRobot (0.4.4, in a side environment) loads felt's exports and a dataset felt augmented.

Skipped unless ``$FELT_LEROBOT_PYTHON`` names that environment's Python (about 6 GB: not in
``make test``; ``make test-lerobot`` builds it and runs this, docs/lerobot.md). Runs
``bench/lerobot_real_loader.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

LEROBOT_PYTHON = os.environ.get("FELT_LEROBOT_PYTHON")
SCRIPT = Path(__file__).parents[2] / "bench" / "lerobot_real_loader.py"


@pytest.mark.skipif(not LEROBOT_PYTHON, reason="FELT_LEROBOT_PYTHON is not set (a lerobot 0.4.4 environment)")
def test_real_lerobot_loads_what_felt_writes(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--keep", str(tmp_path)], capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "loaded 4 datasets felt wrote: 0 problems" in run.stdout
