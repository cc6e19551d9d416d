"""Shared pytest configuration: keep torch to one thread so the 2-core CI machine is not oversubscribed."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

try:  # torch is a runtime dependency, but keep conftest importable without it
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass
