"""Counts in messages (feltcli.base.plurals): the noun agrees with the count."""

from __future__ import annotations

from feltcli.base.plurals import counted


def test_one_is_singular_every_other_count_plural() -> None:
    assert counted(1, "episode") == "1 episode"
    assert [counted(n, "episode") for n in (0, 2)] == ["0 episodes", "2 episodes"]
    assert counted(2400, "frame") == "2,400 frames"
    assert counted(3, "index", "indices") == "3 indices" and counted(1, "index", "indices") == "1 index"
