"""Ctrl-C during training: the first one finishes the step, saves ``last.pt`` and stops (resumably);
a second one interrupts at once."""

from __future__ import annotations

import signal
import threading
from typing import Any


class StopRequest:
    """Turns the first Ctrl-C into "finish this step, save, stop"; a second one interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, self._previous or signal.default_int_handler)

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
