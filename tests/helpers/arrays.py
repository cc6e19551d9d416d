"""Exact array comparison at memory speed, and stores compared key by key.

``np.testing.assert_array_equal`` spends about half a second on a few hundred 224² RGB frames
(it builds NaN and infinity masks even for integers); :func:`assert_arrays_equal` gives the same
verdict, answering ``np.array_equal`` first and asking numpy's assertion only to word a failure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from feltcli import ReplayBuffer


def assert_arrays_equal(got: Any, want: Any, err_msg: str = "") -> None:
    """``np.testing.assert_array_equal(got, want, err_msg)``, fast when they are equal."""
    if (
        isinstance(got, np.ndarray)
        and isinstance(want, np.ndarray)
        and got.shape == want.shape
        and np.array_equal(got, want)
    ):
        return  # equal shapes, every element equal: numpy's assertion passes too
    np.testing.assert_array_equal(got, want, err_msg=err_msg)


def read_store(path: Path) -> dict[str, Any]:
    """Every key's rows, ``episode_ends`` and ``episode_names`` of the store at ``path``."""
    rb = ReplayBuffer.open(path)
    rows: dict[str, Any] = {key: rb.read(key) for key in rb.keys()}
    return rows | {"episode_ends": rb.episode_ends, "episode_names": rb.episode_names}


def assert_same_store(path: Path, want: dict[str, Any]) -> None:
    """The store at ``path`` holds exactly ``want`` (:func:`read_store` of the reference): the same
    keys, every row equal, the same episode ends and names."""
    got = read_store(path)
    assert sorted(got) == sorted(want)
    assert got["episode_names"] == want["episode_names"]
    for key in want:
        if key != "episode_names":
            assert_arrays_equal(got[key], want[key], err_msg=key)


def episode_rows(store: dict[str, Any], key: str, index: int) -> Any:
    """Episode ``index``'s rows of ``key`` in ``store`` (:func:`read_store`)."""
    ends = store["episode_ends"]
    return store[key][(ends[index - 1] if index else 0) : ends[index]]
