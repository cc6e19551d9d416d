"""Where a one-process sync meets a stop signal: at the writer, between two episodes."""

from __future__ import annotations

import signal
import threading
from typing import Any

import numpy as np
import pytest

from feltcli.base.stop_signals import StopRequest
from feltcli.sync.episode import EpisodeReport
from feltcli.sync.in_process import WriterStopped, WriterThread

BLOCK = {"timestamp": np.zeros(2)}
"""A block of two rows (what the writer counts of it)."""


class _Episode:
    def __init__(self, log: list[str], name: str):
        self.log, self.name = log, name

    def append(self, block: dict[str, Any]) -> None:
        self.log.append(f"append {self.name}")

    def abort(self) -> None:
        self.log.append(f"abort {self.name}")


class _Store:
    """What :class:`WriterThread` writes to, logging each call; ``on_plan`` runs as an episode begins."""

    def __init__(self, on_plan: Any = None):
        self.log: list[str] = []
        self.rb = self
        self.on_plan = on_plan or (lambda name: None)
        self.committed = threading.Event()

    def planned(self, name: str, kept: int) -> None:
        self.log.append(f"plan {name}")
        self.on_plan(name)

    def episode_writer(self, name: str) -> _Episode:
        return _Episode(self.log, name)

    def frames(self, name: str, n: int) -> None:
        pass

    def commit(self, writer: _Episode, report: EpisodeReport) -> None:
        self.log.append(f"commit {report.name}")
        self.committed.set()

    def reject(self, report: EpisodeReport) -> None:
        self.log.append(f"reject {report.name}")


def _hand_over_three(writer: WriterThread) -> list[str]:
    """episode_000 and episode_002 kept (two blocks each), episode_001 rejected between them, as the
    decoding thread hands them over; returns the episodes it handed over in full."""
    handed: list[str] = []
    try:
        for name in ("episode_000", "episode_001", "episode_002"):
            if name == "episode_001":
                writer.rejected(EpisodeReport(name=name, status="rejected", reason="no tactile"))
            else:
                writer.plan(name, 2)
                for _ in range(2):
                    writer.block(name, BLOCK)
                writer.done(EpisodeReport(name=name, status="kept"))
            handed.append(name)
    except WriterStopped:
        pass
    return handed


def _requested(stop: StopRequest) -> None:
    stop.requested, stop.signum = True, signal.SIGTERM


def test_a_stop_while_an_episode_is_written_finishes_it_and_begins_no_other_the_decoder_being_ahead() -> None:
    """The signal comes while the writer is on episode_000 and the decoding thread has handed over
    everything (it runs ahead by whole episodes: a commit takes no slot). The old check, on the
    decoding thread after each episode, met the stop only after episode_002 and ended the run as if
    no signal had come."""
    stop = StopRequest()
    begun = threading.Event()
    handed_over = threading.Event()

    def signal_then_wait(name: str) -> None:
        if name == "episode_000":
            _requested(stop)
            begun.set()
            assert handed_over.wait(10)  # the decoder is ahead while this episode is written

    store = _Store(signal_then_wait)
    writer = WriterThread(store, stop)  # type: ignore[arg-type]
    decoder = threading.Thread(target=lambda: handed.extend(_hand_over_three(writer)))
    handed: list[str] = []
    decoder.start()
    assert begun.wait(10)
    # the decoder hands over episode_000's second block and everything after it while the writer
    # is held: it waits on the block slot at most once, then runs on
    decoder.join(0.5)
    handed_over.set()
    decoder.join(10)
    writer.close()
    assert store.log == ["plan episode_000", "append episode_000", "append episode_000", "commit episode_000"]
    assert writer.stopped
    assert "episode_000" in handed


def test_a_stop_between_two_episodes_begins_none_and_an_episode_rejected_after_it_is_not_recorded() -> None:
    stop = StopRequest()
    store = _Store()
    writer = WriterThread(store, stop)  # type: ignore[arg-type]
    writer.plan("episode_000", 1)
    writer.block("episode_000", BLOCK)
    writer.done(EpisodeReport(name="episode_000", status="kept"))
    assert store.committed.wait(10)
    _requested(stop)
    writer.rejected(EpisodeReport(name="episode_001", status="rejected", reason="no tactile"))
    writer.close()
    assert store.log == ["plan episode_000", "append episode_000", "commit episode_000"]
    assert writer.stopped
    with pytest.raises(WriterStopped):
        writer.plan("episode_002", 1)


def test_a_stop_during_the_last_episode_lets_it_finish_with_nothing_left() -> None:
    stop = StopRequest()
    store = _Store(lambda name: _requested(stop))
    writer = WriterThread(store, stop)  # type: ignore[arg-type]
    writer.plan("episode_000", 1)
    writer.block("episode_000", BLOCK)
    writer.done(EpisodeReport(name="episode_000", status="kept"))
    writer.close()
    assert store.log == ["plan episode_000", "append episode_000", "commit episode_000"]
    assert not writer.stopped  # nothing was dropped: the run ends as finished


def test_without_a_stop_every_hand_over_is_written_in_order() -> None:
    store = _Store()
    writer = WriterThread(store)  # type: ignore[arg-type]
    assert _hand_over_three(writer) == ["episode_000", "episode_001", "episode_002"]
    writer.close()
    assert store.log == [
        *["plan episode_000", "append episode_000", "append episode_000", "commit episode_000"],
        "reject episode_001",
        *["plan episode_002", "append episode_002", "append episode_002", "commit episode_002"],
    ]
