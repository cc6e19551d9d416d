"""A store is untrusted input: a symlink in it that leads outside is read through, never written through."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import InputError, StoreError
from feltcli.store.replay_buffer import ReplayBuffer
from helpers.micro_models import frames


def small_store(path: Path) -> Path:
    with ReplayBuffer.create(path) as rb:
        rb.add_episode({"camera0_rgb": frames(3, 16, seed=0), "timestamp": np.arange(3.0)}, name="a")
    return path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_an_array_folder_linked_out_of_the_store_is_read_but_not_written(tmp_path: Path) -> None:
    store, outside = small_store(tmp_path / "s.zarr"), tmp_path / "outside" / "camera0_rgb"
    outside.parent.mkdir()
    shutil.move(store / "data" / "camera0_rgb", outside)
    (store / "data" / "camera0_rgb").symlink_to(outside, target_is_directory=True)
    before = {p.name: digest(p) for p in outside.iterdir()}
    with ReplayBuffer.open(store) as rb:
        np.testing.assert_array_equal(rb.read("camera0_rgb", 0, 3), frames(3, 16, seed=0))
    with pytest.raises(InputError) as info:
        ReplayBuffer.open(store, "a")
    assert info.value.path == str(store)
    assert info.value.problem.startswith("folder data/camera0_rgb is a symlink leading outside the store")
    assert {p.name: digest(p) for p in outside.iterdir()} == before


def test_a_chunk_file_planted_as_a_symlink_is_not_written_through(tmp_path: Path) -> None:
    store, outside = small_store(tmp_path / "s.zarr"), tmp_path / "outside.bin"
    outside.write_bytes(b"not the store's")
    (store / "data" / "camera0_rgb" / "3.0.0.0").symlink_to(outside)  # where the next frame goes
    with (
        ReplayBuffer.open(store, "a") as rb,
        pytest.raises(StoreError, match="is a symlink where felt writes"),
    ):
        rb.add_episode({"camera0_rgb": frames(2, 16, seed=1), "timestamp": np.arange(2.0)}, name="b")
    assert outside.read_bytes() == b"not the store's"
    with ReplayBuffer.open(store) as rb:
        assert rb.n_episodes == 1
