"""Ordered look-ahead over a thread pool: results in input order, a bounded number in flight.

Decoding frames in `felt sync`, reading RGB blocks ahead of the model in `felt augment` and reading
store blocks ahead of the video encoder in `felt export` all work the same way: up to ``depth``
calls run (or wait) in ``workers`` threads while the caller consumes the earliest result, so the
slow part (an FFmpeg filter, a JPEG-XL decode; both release the GIL) overlaps the caller's work and
memory stays bounded by ``depth`` results. Leaving the loop early cancels what has not started and
waits for what has.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Prefetch(Generic[T, R]):
    """``fn(item)`` for every item, in order, computed ahead; ``wait_seconds`` is how long the
    consumer waited for results (the look-ahead not keeping up)."""

    def __init__(
        self,
        fn: Callable[[T], R],
        items: Iterable[T],
        *,
        workers: int,
        depth: int,
        name: str = "felt-prefetch",
    ):
        self._fn, self._items = fn, items
        self._workers, self._depth, self._name = max(1, workers), max(1, depth), name
        self.wait_seconds = 0.0

    def __iter__(self) -> Iterator[R]:
        items = iter(self._items)
        pending: deque[Future[R]] = deque()
        pool = ThreadPoolExecutor(self._workers, thread_name_prefix=self._name)
        try:
            for item in items:
                pending.append(pool.submit(self._fn, item))
                if len(pending) >= self._depth:
                    break
            while pending:
                # the next item first (producing it may be the caller's own work, e.g. decoding a
                # frame), then the earliest result: the look-ahead stays full meanwhile
                for item in items:
                    pending.append(pool.submit(self._fn, item))
                    break
                future = pending.popleft()
                started = time.perf_counter()
                result = future.result()
                self.wait_seconds += time.perf_counter() - started
                yield result
        finally:
            for future in pending:
                future.cancel()
            pool.shutdown(wait=True, cancel_futures=True)


__all__ = ["Prefetch"]
