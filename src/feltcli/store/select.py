"""`felt select STORE OUT`: chosen episodes of one store into a new store, frames copied byte for byte.

The episodes are given as a list (``0-9,12``) and/or dropped for a reason the caller decides
(``drop``: `felt select --drop-flagged` passes :func:`feltcli.eval.content.flag_filter`, the
episodes each content flag marks); they are written in the store's order, each under its own name,
by `felt merge` of that one store with an ``episodes`` subset (:func:`feltcli.store.merge.merge_stores`:
the same key checks, image chunks copied as they are, low-dim rows re-chunked, several short
episodes per commit). STORE is only read. The output follows felt's store rules (a new store appears
with its first episodes, ``.zarr.zip`` too; ``overwrite`` replaces only a felt store, and only once
the new one is complete); ``resume`` continues after ``kill -9``: the output's episodes are always a
prefix of the selection, and a resume with another selection is refused.

Provenance: the output's ``feltcli_select`` attribute records the store, the chosen episode
indices and what was dropped for which reason (flag); ``episode_sources`` names each episode's store,
source episode and index there, as after a merge of a subset.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from feltcli.base.errors import ConfigError
from feltcli.base.outputs import check_no_overlap
from feltcli.base.stop_signals import StopRequest
from feltcli.base.write_lock import WriteLock
from feltcli.store.merge import ProgressCallback, merge_stores, refuse_existing_output
from feltcli.store.replay_buffer import ReplayBuffer

SELECT_ATTR = "feltcli_select"
EpisodeDrop = Callable[[ReplayBuffer], Mapping[str, Sequence[int]]]
"""For the opened store: reason (e.g. a content flag) → the episode indices it drops."""
_RANGE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_episode_list(text: str, n_episodes: int) -> list[int]:
    """``"0-9,12"`` → ``[0, …, 9, 12]`` (sorted, each once); refuses an index outside the store."""
    chosen: set[int] = set()
    for part in text.split(","):
        if not part.strip():
            continue
        match = _RANGE.match(part)
        if match is None:
            raise ConfigError(f"--episodes {text!r}: {part.strip()!r} is not an index or a range A-B")
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) is not None else first
        if last < first:
            raise ConfigError(f"--episodes {text!r}: the range {first}-{last} runs backwards")
        if last >= n_episodes:
            raise ConfigError(
                f"--episodes {text!r}: episode {last} is out of range (the store has {n_episodes})",
                hint=f"indices run 0..{n_episodes - 1}" if n_episodes else "the store is empty",
            )
        chosen.update(range(first, last + 1))
    return sorted(chosen)


@dataclass
class SelectReport:
    output: str
    store: str
    episodes: list[int]  # indices in STORE, in the output's order
    dropped: dict[str, list[int]] = field(default_factory=dict)  # reason (flag) -> indices it dropped
    keys: list[str] = field(default_factory=list)
    episodes_written: int = 0
    episodes_skipped: int = 0  # already there (resume)
    frames_written: int = 0
    bytes_copied: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _choose(
    rb: ReplayBuffer, episodes: str | Sequence[int] | None, drop: EpisodeDrop | None
) -> tuple[list[int], dict[str, list[int]]]:
    """The selected indices and, per reason, the episodes it removed; refuses an empty selection."""
    n = rb.n_episodes
    if isinstance(episodes, str):
        chosen = parse_episode_list(episodes, n)
    elif episodes is not None:
        bad = [i for i in episodes if not 0 <= i < n]
        if bad:
            raise ConfigError(f"episode {bad[0]} is out of range (the store has {n})", path=rb.path)
        chosen = sorted(set(episodes))
    else:
        chosen = list(range(n))
    dropped: dict[str, list[int]] = {}
    if drop is not None:
        for reason, indices in drop(rb).items():
            dropped[reason] = [i for i in indices if i in chosen]
        gone = {i for indices in dropped.values() for i in indices}
        chosen = [i for i in chosen if i not in gone]
    if not chosen:
        why = f" after dropping the episodes flagged {', '.join(dropped)}" if dropped else ""
        raise ConfigError(f"the selection is empty{why}; nothing to write", path=rb.path)
    return chosen, dropped


def _without(keys: list[str], drop_keys: Sequence[str], path: Path) -> list[str]:
    unknown = sorted(set(drop_keys) - set(keys))
    if unknown:
        raise ConfigError(
            f"--drop-keys {', '.join(unknown)}: not among the keys copied ({', '.join(keys)})", path=path
        )
    kept = [k for k in keys if k not in drop_keys]
    if not kept:
        raise ConfigError("--drop-keys leaves no key to copy", path=path)
    return kept


def select_episodes(
    store: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    episodes: str | Sequence[int] | None = None,
    drop: EpisodeDrop | None = None,
    keys: Sequence[str] | None = None,
    drop_keys: Sequence[str] = (),
    resume: bool = False,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
    stop: StopRequest | None = None,
) -> SelectReport:
    """Write the chosen episodes of ``store`` into ``output`` (see the module docstring).

    ``drop``: called once with the opened store, after ``episodes`` is checked; the episodes it
    names for each reason are left out (and recorded under that reason).
    ``drop_keys``: keys left out of the copy (``camera0_tactile`` makes the vision-only store
    `felt augment` is for); each must be in the store.
    ``stop``: a stop asked for (a signal) ends the copy after the episode in progress, as in
    :func:`~feltcli.store.merge.merge_stores`; ``resume`` continues it.
    """
    started = time.perf_counter()
    if resume and overwrite:  # refused before `drop` (a content check may take a while)
        raise ConfigError("--resume and --overwrite exclude each other", hint="pick one")
    output = Path(output)
    check_no_overlap(output, [store], what="output store")
    if not (resume or overwrite):  # before `drop`, and named as select's
        refuse_existing_output(output, command="select")
    with WriteLock(output, "felt select"):  # one writer per output, before the (long) content check
        with ReplayBuffer.open(store, "r") as rb:
            chosen, dropped = _choose(rb, episodes, drop)
            wanted = _without(sorted(rb.keys()) if keys is None else list(keys), drop_keys, rb.path)
            name = str(rb.path)
        provenance = {"store": name, "episodes": chosen, "dropped": dropped}
        merged = merge_stores(
            [store],
            output,
            keys=wanted,
            episodes=[chosen],
            attrs={SELECT_ATTR: provenance},
            resume=resume,
            overwrite=overwrite,
            progress=progress,
            stop=stop,
        )
        report = SelectReport(str(output), name, chosen, dropped, wanted)
        report.episodes_written, report.episodes_skipped = merged.episodes_written, merged.episodes_skipped
        report.frames_written, report.bytes_copied = merged.frames_written, merged.bytes_copied
        report.seconds = time.perf_counter() - started
    return report


__all__ = ["SELECT_ATTR", "EpisodeDrop", "SelectReport", "parse_episode_list", "select_episodes"]
