"""Which episodes each shard of a sharded `felt sync` takes: balanced by frames, stable as episodes arrive.

A collection at UMI's scale is synced as N independent tasks (a SLURM array, or the ranks of a
``torchrun`` job), each writing its own part store, then merged (``felt merge``). The plan must be
the same in every task without them talking to each other, so it is a pure function of the episode
list: episodes are taken in sync's order (sorted by name) and each goes to the shard with the fewest
frames so far (the lowest index on a tie) — greedy list scheduling, whose busiest shard exceeds the
average by at most one episode.

Stable: an episode's shard depends only on the episodes before it in name order, so episodes
recorded later (whose names sort after the existing ones: dates, counters, GoPro file numbers) never
move an episode already synced; a re-run with ``--resume`` finds each episode in the part store
where it was put. A name that sorts among the existing ones can move the episodes after it.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from feltcli.base.errors import ConfigError

_SHARD = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` → ``(I, N)`` with ``0 <= I < N`` (``--shard $SLURM_ARRAY_TASK_ID/$N``)."""
    match = _SHARD.match(text)
    if not match:
        raise ConfigError(f"--shard {text!r} is not I/N (e.g. --shard 0/4)")
    index, count = int(match.group(1)), int(match.group(2))
    if count < 1 or not 0 <= index < count:
        raise ConfigError(f"--shard {text}: I must lie in 0..N-1 and N be at least 1")
    return index, count


def assign_shards(frames: Sequence[int], n_shards: int) -> list[int]:
    """The shard of each episode (in name order) given each one's frame count."""
    if n_shards < 1:
        raise ConfigError(f"the number of shards must be at least 1, got {n_shards}")
    load = [0] * n_shards
    shards = []
    for count in frames:
        shard = min(range(n_shards), key=lambda s: (load[s], s))
        load[shard] += max(int(count), 1)  # an unreadable video (0 frames) still takes a turn
        shards.append(shard)
    return shards


__all__ = ["assign_shards", "parse_shard"]
