"""A count and its noun in a message: "1 episode", "2 episodes", "1,024 frames"."""

from __future__ import annotations


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` (thousands separated) and ``noun``, in the plural (``plural``, or ``noun`` + "s")
    unless ``n`` is 1."""
    return f"{n:,} {noun if n == 1 else plural or noun + 's'}"


__all__ = ["counted"]
