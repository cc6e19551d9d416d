"""The ordered look-ahead: results in order, and a worker's failure reaches the consumer as itself."""

from __future__ import annotations

import errno
import threading

import pytest

from feltcli.base.prefetch import Prefetch


def test_results_come_in_input_order() -> None:
    assert list(Prefetch(lambda x: x * x, range(20), workers=3, depth=4)) == [x * x for x in range(20)]


def test_a_workers_os_error_reaches_the_consumer_as_itself_and_no_thread_is_left() -> None:
    failure = PermissionError(errno.EACCES, "Permission denied", "/data/chunk")
    seen: list[int] = []

    def read(item: int) -> int:
        if item == 3:
            raise failure
        return item

    with pytest.raises(PermissionError) as info:
        for value in Prefetch(read, range(10), workers=2, depth=3, name="felt-test-read"):
            seen.append(value)
    assert info.value is failure and info.value.filename == "/data/chunk"  # not a pool's shutdown error
    assert seen == [0, 1, 2]
    assert not [t for t in threading.enumerate() if t.name.startswith("felt-test-read")]


def test_a_consumer_that_fails_mid_way_gets_its_own_error() -> None:
    def consume() -> None:
        for value in Prefetch(lambda x: x, range(100), workers=2, depth=4):
            if value == 5:
                raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError) as info:
        consume()
    assert info.value.errno == errno.ENOSPC and info.value.__context__ is None
