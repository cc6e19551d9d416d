"""The replay-buffer store: layout, codecs, atomic episodes, added keys, refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.base.errors import StoreError
from feltcli.store.replay_buffer import (
    JOURNAL_FILE,
    KEY_STATE_ATTR,
    STAGING_GROUP,
    STORE_FORMAT,
    STORE_FORMAT_ATTR,
    ReplayBuffer,
    default_chunk_rows,
)


def _episode(n: int, seed: int = 0, size: int = 24) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    # smooth images compress like camera frames; exact equality still required for lossless codecs
    base = np.linspace(0, 200, size, dtype=np.float32)
    rgb = (base[None, :, None, None] + rng.integers(0, 50, (n, size, 1, 3))).clip(0, 255).astype(np.uint8)
    return {
        "camera0_rgb": np.ascontiguousarray(np.broadcast_to(rgb, (n, size, size, 3))),
        "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
        "timestamp": np.arange(n, dtype=np.float64) + 100.0 * seed,
    }


@pytest.fixture
def store_path(tmp_path: Path) -> Path:
    return tmp_path / "buf.zarr"


@pytest.mark.parametrize("codec", ["jpegxl", "blosc-zstd"])
def test_lossless_codecs_round_trip_exactly(store_path: Path, codec: str) -> None:
    episodes = [_episode(7, 0), _episode(5, 1)]
    with ReplayBuffer.create(store_path, image_codec=codec) as rb:
        for i, ep in enumerate(episodes):
            rb.add_episode(ep, name=f"ep{i}")
    rb = ReplayBuffer.open(store_path)
    assert rb.n_episodes == 2 and rb.n_steps == 12
    np.testing.assert_array_equal(rb.episode_ends, [7, 12])
    np.testing.assert_array_equal(rb.episode_lengths, [7, 5])
    assert rb.episode_names == ["ep0", "ep1"]
    for i, ep in enumerate(episodes):
        got = rb.get_episode(i)
        for key, value in ep.items():
            np.testing.assert_array_equal(got[key], value)
    assert rb.dtype("camera0_tactile") == np.float32


def test_lossy_jpegxl_is_close(store_path: Path) -> None:
    ep = _episode(4)
    with ReplayBuffer.create(store_path, image_codec="jpegxl-lossy") as rb:
        rb.add_episode(ep)
    got = ReplayBuffer.open(store_path).read("camera0_rgb").astype(int)
    assert np.abs(got - ep["camera0_rgb"]).mean() < 4.0


def test_store_is_zarr_format_2_on_disk_with_image_chunks_of_one_frame(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(6))
    assert (store_path / ".zgroup").is_file()
    assert not (store_path / "zarr.json").exists()
    meta = json.loads((store_path / "data" / "camera0_rgb" / ".zarray").read_text())
    assert meta["zarr_format"] == 2
    assert meta["chunks"][0] == 1
    assert meta["compressor"]["id"] == "imagecodecs_jpegxl"
    assert meta["compressor"]["lossless"] is True
    ends = json.loads((store_path / "meta" / "episode_ends" / ".zarray").read_text())
    assert ends["dtype"] == "<i8"
    low = json.loads((store_path / "data" / "timestamp" / ".zarray").read_text())
    assert low["compressor"]["id"] == "blosc" and low["compressor"]["cname"] == "lz4"  # LOW_DIM_CODEC


def test_default_chunk_rows_one_frame_for_images_about_a_mebibyte_otherwise() -> None:
    assert default_chunk_rows((224, 224, 3), np.dtype(np.uint8)) == 1
    assert default_chunk_rows((12, 64), np.dtype(np.float32)) == (1 << 20) // (12 * 64 * 4)
    assert default_chunk_rows((), np.dtype(np.float64)) == 65536


def test_create_refuses_existing_path_unless_overwrite(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(3))
    with pytest.raises(StoreError, match="already exists"):
        ReplayBuffer.create(store_path)
    assert ReplayBuffer.open(store_path).n_steps == 3  # untouched
    with ReplayBuffer.create(store_path, overwrite=True) as rb:
        assert rb.n_steps == 0


def test_failed_episode_leaves_store_as_before(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(5, 0), name="good")
        with pytest.raises(RuntimeError), rb.episode_writer("bad") as writer:
            writer.append(_episode(4, 1))
            raise RuntimeError("worker died mid-episode")
        assert rb.n_steps == 5 and rb.n_episodes == 1
        rb.add_episode(_episode(3, 2), name="next")
    rb = ReplayBuffer.open(store_path)
    assert rb.episode_names == ["good", "next"]
    np.testing.assert_array_equal(rb.read("timestamp"), np.r_[np.arange(5.0), np.arange(3.0) + 200])


def test_episodes_after_the_first_reuse_its_arrays_even_after_a_rollback(
    store_path: Path, monkeypatch
) -> None:
    opened: list[str] = []
    real_getitem = zarr.Group.__getitem__
    monkeypatch.setattr(zarr.Group, "__getitem__", lambda g, k: opened.append(k) or real_getitem(g, k))
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(5, 0), name="a")
        opened.clear()
        rb.add_episode(_episode(3, 1), name="b")
        assert not [k for k in opened if k in _episode(1)]  # no array metadata read again (≈ 40 ms)
        with pytest.raises(RuntimeError), rb.episode_writer("bad") as writer:
            writer.append(_episode(4, 2))
            raise RuntimeError("rejected mid-episode")
        opened.clear()
        rb.add_episode(_episode(2, 3), name="c")  # a rollback never changed the shapes: still reused
        assert not [k for k in opened if k in _episode(1)]
    back = ReplayBuffer.open(store_path)
    assert back.episode_ends.tolist() == [5, 8, 10] and back.read("camera0_rgb").shape[0] == 10
    np.testing.assert_array_equal(
        back.read("timestamp"), np.r_[np.arange(5.0), np.arange(3.0) + 100, np.arange(2.0) + 300]
    )


def _chunk_files(store: Path | ReplayBuffer, key: str) -> list[str]:
    folder = store.folder if isinstance(store, ReplayBuffer) else store  # where it is being written
    return sorted(p.name for p in (folder / "data" / key).iterdir() if not p.name.startswith("."))


def test_a_crashed_episode_never_shows_in_the_shapes_and_is_cleaned_on_append(store_path: Path) -> None:
    rb = ReplayBuffer.create(store_path)
    rb.add_episode(_episode(5, 0), name="good")
    writer = rb.episode_writer("crashed")
    writer.append(_episode(4, 1))  # image chunks on disk, never committed: the process "dies" here
    del writer, rb
    on_disk = zarr.open_group(store_path, mode="r")
    assert {on_disk[f"data/{k}"].shape[0] for k in _episode(1)} == {5}  # what any loader sees
    assert _chunk_files(store_path, "camera0_rgb") == [f"{i}.0.0.0" for i in range(9)]
    journal = json.loads((store_path / JOURNAL_FILE).read_text())
    assert (journal["op"], journal["rows_from"], journal["rows_high_water"]) == ("append", 5, 9)
    reader = ReplayBuffer.open(store_path)
    assert reader.n_steps == 5 and reader.episode_names == ["good"]
    assert reader.read("camera0_rgb").shape == (5, 24, 24, 3)
    assert (store_path / JOURNAL_FILE).exists()  # a reader changes nothing
    appender = ReplayBuffer.open(store_path, "a")
    assert _chunk_files(store_path, "camera0_rgb") == [f"{i}.0.0.0" for i in range(5)]
    assert not (store_path / JOURNAL_FILE).exists()
    appender.add_episode(_episode(2, 3), name="after")
    np.testing.assert_array_equal(ReplayBuffer.open(store_path).episode_ends, [5, 7])


def test_low_dim_rows_are_written_in_whole_chunks_and_the_rest_at_commit(store_path: Path) -> None:
    chunk = default_chunk_rows((12, 64), np.dtype(np.float32))  # 341 rows of 3 KiB
    episodes = [_episode(n, seed) for seed, n in enumerate((500, 130, 900))]
    with ReplayBuffer.create(store_path) as rb:
        for seed, episode in enumerate(episodes):
            writer = rb.episode_writer(f"e{seed}")
            start, counts = rb.n_steps, []
            for lo in range(0, len(episode["timestamp"]), 128):
                writer.append({k: v[lo : lo + 128] for k, v in episode.items()})
                assert rb._data()["camera0_tactile"].shape[0] == start  # nothing visible before the commit
                filled = (start + writer.rows_written) // chunk  # chunks wholly covered so far
                files = len(_chunk_files(rb, "camera0_tactile"))
                counts.append(files)
                # whole chunks only reach disk before the commit (and the chunk the last one filled
                # partly), so what is held stays below a chunk
                assert files == max(filled, -(-start // chunk))
            writer.commit()
            assert rb._data()["camera0_tactile"].shape[0] == rb.n_steps
            assert len(_chunk_files(rb, "camera0_tactile")) == -(-rb.n_steps // chunk)
            assert counts == sorted(counts)
    back = ReplayBuffer.open(store_path)
    assert back.episode_ends.tolist() == [500, 630, 1530]
    for key in episodes[0]:
        np.testing.assert_array_equal(back.read(key), np.concatenate([e[key] for e in episodes]))


def test_a_torn_episode_ends_append_of_feltcli_0_1_0_is_ignored_but_nothing_else(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(5))
    group = zarr.open_group(store_path, mode="r+")
    group["meta/episode_ends"].resize((2,))  # 0.1.0's crash between resize and write: reads as fill value 0
    with pytest.raises(StoreError, match=r"not strictly increasing \(entry 1 is 0 after 5\)"):
        ReplayBuffer.open(store_path)  # this version never leaves that: it is damage
    del group.attrs[STORE_FORMAT_ATTR]  # as 0.1.0 wrote it
    rb = ReplayBuffer.open(store_path)
    assert rb.n_episodes == 1 and rb.n_steps == 5
    assert zarr.open_group(store_path, mode="r")["meta/episode_ends"].shape == (2,)  # read-only: untouched
    ReplayBuffer.open(store_path, "a").close()
    assert zarr.open_group(store_path, mode="r")["meta/episode_ends"].shape == (1,)
    assert zarr.open_group(store_path, mode="r").attrs[STORE_FORMAT_ATTR] == STORE_FORMAT


def test_store_without_episode_ends_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "plain.zarr"
    group = zarr.open_group(path, mode="w", zarr_format=2)
    group.create_array("data/x", shape=(3,), dtype="f4")
    with pytest.raises(StoreError, match="no meta/episode_ends"):
        ReplayBuffer.open(path)
    with pytest.raises(StoreError, match="no such store"):
        ReplayBuffer.open(tmp_path / "missing.zarr")


def test_inconsistent_lengths_are_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.zarr"
    group = zarr.open_group(path, mode="w", zarr_format=2)
    group.create_array("data/x", shape=(3,), dtype="f4")
    ends = group.create_array("meta/episode_ends", shape=(1,), dtype="i8")
    ends[:] = [10]
    with pytest.raises(StoreError, match=r"data/x has 3 rows but meta/episode_ends says 10"):
        ReplayBuffer.open(path)


def test_non_increasing_episode_ends_are_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.zarr"
    group = zarr.open_group(path, mode="w", zarr_format=2)
    group.create_array("data/x", shape=(10,), dtype="f4")
    ends = group.create_array("meta/episode_ends", shape=(3,), dtype="i8")
    ends[:] = [6, 4, 10]
    with pytest.raises(StoreError, match="not strictly increasing"):
        ReplayBuffer.open(path)


def test_episode_arrays_must_agree_in_length_and_keys(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        with pytest.raises(StoreError, match="differ in length"):
            rb.add_episode({"a": np.zeros(3), "b": np.zeros(4)})
        rb.add_episode({"a": np.zeros(3), "b": np.zeros(3)})
        with pytest.raises(StoreError, match="differ from the store"):
            rb.add_episode({"a": np.zeros(3)})
        with pytest.raises(StoreError, match="do not match"):
            rb.add_episode({"a": np.zeros((3, 2)), "b": np.zeros(3)})
        assert rb.n_steps == 3


def test_format_3_stores_are_readable(tmp_path: Path) -> None:
    path = tmp_path / "v3.zarr"
    group = zarr.open_group(path, mode="w", zarr_format=3)
    x = group.create_array("data/x", shape=(6, 2), dtype="f4")
    x[:] = np.arange(12, dtype=np.float32).reshape(6, 2)
    ends = group.create_array("meta/episode_ends", shape=(2,), dtype="i8")
    ends[:] = [2, 6]
    rb = ReplayBuffer.open(path)
    np.testing.assert_array_equal(rb.get_episode(1)["x"], np.arange(4, 12, dtype=np.float32).reshape(4, 2))


def test_iter_blocks_covers_rows_in_bounded_blocks(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(10, 0))
        rb.add_episode(_episode(7, 1))
    rb = ReplayBuffer.open(store_path)
    blocks = list(rb.iter_blocks("camera0_rgb", block_rows=4))
    assert [start for start, _ in blocks] == [0, 4, 8, 12, 16]
    assert max(b.shape[0] for _, b in blocks) == 4
    np.testing.assert_array_equal(np.concatenate([b for _, b in blocks]), rb.read("camera0_rgb"))
    part = list(rb.iter_blocks("timestamp", start=3, stop=9))
    np.testing.assert_array_equal(np.concatenate([b for _, b in part]), rb.read("timestamp", 3, 9))


def test_add_key_resumes_and_is_hidden_until_finished(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(10, 0))
        rb.add_episode(_episode(6, 1))
    values = np.arange(16 * 4, dtype=np.float32).reshape(16, 4)
    rb = ReplayBuffer.open(store_path, "a")
    writer = rb.add_key("pred", row_shape=(4,), dtype="float32", chunk_rows=4, attrs={"mode": "test"})
    writer.append(values[:8])
    with pytest.raises(StoreError, match="whole number"):
        writer.append(values[8:11])
    assert "pred" not in rb.keys() and rb.incomplete_keys() == ["pred"]
    with pytest.raises(StoreError, match="partly written"):
        rb.read("pred")
    with pytest.raises(StoreError, match="partly written"):
        ReplayBuffer.open(store_path, "a").add_key("pred", row_shape=(4,), dtype="float32", chunk_rows=4)
    resumed = ReplayBuffer.open(store_path, "a").add_key(
        "pred", row_shape=(4,), dtype="float32", chunk_rows=4, resume=True
    )
    assert resumed.rows_done == 8
    with pytest.raises(StoreError, match="finish"):
        resumed.finish()
    resumed.append(values[8:])
    resumed.finish()
    final = ReplayBuffer.open(store_path)
    assert "pred" in final.keys()
    np.testing.assert_array_equal(final.read("pred"), values)
    assert final.key_attrs("pred")["mode"] == "test"
    assert final.key_attrs("pred")[KEY_STATE_ATTR] == {"complete": True, "rows_done": 16}


def test_a_key_cut_between_its_array_and_its_marker_is_started_again_not_taken_for_recorded_data(
    store_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """kill -9 right after the staged array's ``.zarray`` and before its ``complete: false`` marker
    (felt augment's first writes): the key holds no rows; reopening for writing drops it, and the
    command's --resume starts it again (it read as a recorded key, which augment never touches)."""
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(8))

    def killed(self: object, *args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt  # where kill -9 would stop the process

    with monkeypatch.context() as patch:
        patch.setattr(zarr.Array, "update_attributes", killed)
        with pytest.raises(KeyboardInterrupt):
            ReplayBuffer.open(store_path, "a").add_key("pred", row_shape=(4,), dtype="float32", chunk_rows=4)
    assert (store_path / STAGING_GROUP / "pred" / ".zarray").exists()
    rb = ReplayBuffer.open(store_path, "a")
    assert "pred" not in rb and not (store_path / STAGING_GROUP / "pred").exists()
    writer = rb.add_key("pred", row_shape=(4,), dtype="float32", chunk_rows=4, resume=True)
    assert writer.rows_done == 0
    writer.append(np.ones((8, 4), dtype=np.float32))
    writer.finish()
    final = ReplayBuffer.open(store_path)
    assert final.is_added_key("pred") and final.read("pred").sum() == 32


def test_added_keys_are_told_from_recorded_ones_and_their_own_attrs_drop_the_state(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(8))
    rb = ReplayBuffer.open(store_path, "a")
    writer = rb.add_key("pred", row_shape=(4,), dtype="float32", chunk_rows=4, attrs={"mode": "test"})
    writer.append(np.zeros((8, 4), dtype=np.float32))
    writer.finish()
    final = ReplayBuffer.open(store_path)
    assert [final.is_added_key(k) for k in ("camera0_rgb", "timestamp", "pred")] == [False, False, True]
    assert final.public_key_attrs("pred") == {"mode": "test"}
    assert final.key_attrs("pred") == {"mode": "test", KEY_STATE_ATTR: {"complete": True, "rows_done": 8}}


def test_add_key_refuses_existing_keys_and_mismatched_resume(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(8))
    rb = ReplayBuffer.open(store_path, "a")
    with pytest.raises(StoreError, match="written with the episodes"):
        rb.add_key("camera0_tactile", row_shape=(12, 64), dtype="float32", overwrite=True)
    with pytest.raises(StoreError, match="already exists"):
        rb.add_key("camera0_tactile", row_shape=(12, 64), dtype="float32")
    writer = rb.add_key("p", row_shape=(2,), dtype="float32", chunk_rows=4)
    writer.append(np.ones((4, 2)))
    with pytest.raises(StoreError, match="cannot resume"):
        rb.add_key("p", row_shape=(3,), dtype="float32", chunk_rows=4, resume=True)
    fresh = rb.add_key("p", row_shape=(3,), dtype="float32", chunk_rows=4, overwrite=True)
    assert fresh.rows_done == 0
    with pytest.raises(StoreError, match="open read-only"):
        ReplayBuffer.open(store_path).add_key("q", row_shape=(1,), dtype="float32")


def test_zip_store_is_written_via_a_staged_folder_and_read_in_place(tmp_path: Path) -> None:
    path = tmp_path / "buf.zarr.zip"
    ep = _episode(5)
    with ReplayBuffer.create(path) as rb:
        rb.add_episode(ep, name="only")
    assert path.is_file() and not (tmp_path / "buf.zarr.zip.partial").exists()
    rb = ReplayBuffer.open(path)
    np.testing.assert_array_equal(rb.read("camera0_rgb"), ep["camera0_rgb"])
    assert rb.episode_names == ["only"]
    with pytest.raises(StoreError, match="cannot be changed in place"):
        ReplayBuffer.open(path, "a")


def test_stores_open_in_a_plain_python_after_import_feltcli(store_path: Path) -> None:
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(3))
    code = (
        "import feltcli, zarr, sys; g = zarr.open_group(sys.argv[1], mode='r');"
        "print(int(g['data/camera0_rgb'][:].astype('int64').sum()))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(store_path)], capture_output=True, text=True, check=True
    )
    assert int(out.stdout) == int(_episode(3)["camera0_rgb"].astype(np.int64).sum())


def test_stores_open_with_plain_zarr_without_import_feltcli(store_path: Path) -> None:
    # the numcodecs.codecs entry point of the installed package finds the JPEG-XL codec
    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(3))
    code = (
        "import sys, zarr; g = zarr.open_group(sys.argv[1], mode='r');"
        "print(int(g['data/camera0_rgb'][:].astype('int64').sum()),"
        " 'feltcli.store.replay_buffer' in sys.modules,"
        " type(g['data/camera0_rgb'].metadata.compressor).__module__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(store_path)], capture_output=True, text=True, check=True
    )
    # the entry point loads only the codec's module (feltcli.store.compressors), not the replay buffer
    total = str(int(_episode(3)["camera0_rgb"].astype(np.int64).sum()))
    assert out.stdout.split() == [total, "False", "feltcli.store.compressors"]


def test_importing_the_replay_buffer_prints_nothing() -> None:
    out = subprocess.run(
        [sys.executable, "-c", "import feltcli.store.replay_buffer"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert (out.stdout, out.stderr) == ("", "")


def test_feltcli_replay_buffer_registers_the_codecs_on_first_use() -> None:
    code = (
        "import feltcli, numcodecs.registry as r; before = 'imagecodecs_jpegxl' in r.codec_registry;"
        "feltcli.ReplayBuffer; print(before, 'imagecodecs_jpegxl' in r.codec_registry)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


def test_zarr_2_reads_the_store_unchanged(store_path: Path) -> None:
    python = os.environ.get("FELT_ZARR2_PYTHON")
    if not python:
        pytest.skip("FELT_ZARR2_PYTHON is not set (make test sets it to a zarr-python 2.x environment)")
    eps = [_episode(4, 0), _episode(3, 1)]
    with ReplayBuffer.create(store_path) as rb:
        for ep in eps:
            rb.add_episode(ep)
    code = (
        "import sys, json, numpy as np, imagecodecs.numcodecs as c; c.register_codecs();"
        "import zarr; assert zarr.__version__.startswith('2.'), zarr.__version__;"
        "g = zarr.open_group(sys.argv[1], mode='r');"
        "print(json.dumps({'ends': g['meta/episode_ends'][:].tolist(),"
        " 'rgb': int(g['data/camera0_rgb'][:].astype('int64').sum()),"
        " 'tac': float(g['data/camera0_tactile'][:].astype('float64').sum()),"
        " 'shape': list(g['data/camera0_rgb'].shape)}))"
    )
    out = subprocess.run([python, "-c", code, str(store_path)], capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    assert got["ends"] == [4, 7]
    assert got["shape"] == [7, 24, 24, 3]
    assert got["rgb"] == sum(int(e["camera0_rgb"].astype(np.int64).sum()) for e in eps)
    assert got["tac"] == pytest.approx(sum(float(e["camera0_tactile"].astype(np.float64).sum()) for e in eps))


def test_copy_to_keeps_episodes_names_and_chosen_keys(store_path: Path, tmp_path: Path) -> None:
    eps = [_episode(6, 0), _episode(4, 1)]
    with ReplayBuffer.create(store_path, attrs={"sync_settings": {"size": 24}}) as rb:
        for i, ep in enumerate(eps):
            rb.add_episode(ep, name=f"ep{i}")
    copy = ReplayBuffer.open(store_path).copy_to(
        tmp_path / "vision.zarr", keys=["camera0_rgb", "timestamp"], block_rows=3
    )
    copy.close()
    got = ReplayBuffer.open(tmp_path / "vision.zarr")
    assert got.keys() == ["camera0_rgb", "timestamp"]
    assert got.episode_names == ["ep0", "ep1"] and got.attrs["sync_settings"] == {"size": 24}
    np.testing.assert_array_equal(got.episode_ends, [6, 10])
    np.testing.assert_array_equal(got.read("camera0_rgb"), np.concatenate([e["camera0_rgb"] for e in eps]))
    with pytest.raises(StoreError, match="already exists"):
        ReplayBuffer.open(store_path).copy_to(tmp_path / "vision.zarr")


def test_open_for_append_removes_temporaries_of_a_killed_write(store_path: Path) -> None:
    with ReplayBuffer.create(store_path, image_codec="blosc-zstd") as rb:
        rb.add_episode(_episode(3))
    leftover = store_path / "data" / "timestamp" / "0.0123456789abcdef0123456789abcdef.partial"
    leftover.write_bytes(b"half a chunk")
    assert ReplayBuffer.open(store_path).image_codec == "blosc-zstd"
    assert leftover.exists()  # read-only opens change nothing
    ReplayBuffer.open(store_path, "a")
    assert not leftover.exists()


def test_copy_of_a_lossy_store_is_lossless_and_keeps_key_attributes(tmp_path: Path) -> None:
    source = tmp_path / "lossy.zarr"
    with ReplayBuffer.create(source, image_codec="jpegxl-lossy") as rb:
        rb.add_episode(_episode(4))
        writer = rb.add_key("pred", row_shape=(2,), dtype="float32", attrs={"checkpoint": "x.pt"})
        writer.append(np.ones((4, 2)))
        writer.finish()
    src = ReplayBuffer.open(source)
    copy = src.copy_to(tmp_path / "copy.zarr")
    copy.close()
    got = ReplayBuffer.open(tmp_path / "copy.zarr")
    assert got.image_codec == "jpegxl"
    np.testing.assert_array_equal(got.read("camera0_rgb"), src.read("camera0_rgb"))
    assert got.key_attrs("pred")["checkpoint"] == "x.pt"


def test_a_rollback_deletes_only_the_chunks_past_the_new_end(store_path: Path, monkeypatch) -> None:
    from zarr.core.chunk_grids import RegularChunkGrid

    def no_listing(*args: object, **kwargs: object) -> None:
        raise AssertionError("listed every chunk of the array")  # O(all frames) for image keys

    with ReplayBuffer.create(store_path) as rb:
        rb.add_episode(_episode(5, 0), name="kept")
        writer = rb.episode_writer("dropped")
        writer.append(_episode(4, 1))
        monkeypatch.setattr(RegularChunkGrid, "all_chunk_coords", no_listing)
        writer.abort()
        monkeypatch.undo()
        images = sorted(p.name for p in (store_path / "data" / "camera0_rgb").iterdir() if p.name[0] != ".")
        assert images == [f"{i}.0.0.0" for i in range(5)]
        rb.add_episode(_episode(3, 2), name="next")
    back = ReplayBuffer.open(store_path)
    assert back.episode_names == ["kept", "next"]
    for key in ("camera0_rgb", "timestamp"):
        np.testing.assert_array_equal(
            back.read(key), np.concatenate([_episode(5, 0)[key], _episode(3, 2)[key]])
        )


def test_cleaning_a_crashed_episode_keeps_the_partial_low_dim_chunk(store_path: Path) -> None:
    chunk = default_chunk_rows((12, 64), np.dtype(np.float32))
    first = _episode(chunk + 7, 0)
    rb = ReplayBuffer.create(store_path)
    rb.add_episode(first, name="a")
    writer = rb.episode_writer("crashed")
    writer.append(_episode(2 * chunk, 1))  # two whole tactile chunks reach disk, then the process dies
    del writer, rb
    assert _chunk_files(store_path, "camera0_tactile") == ["0.0.0", "1.0.0", "2.0.0"]
    assert zarr.open_group(store_path, mode="r")["data/camera0_tactile"].shape[0] == chunk + 7
    ReplayBuffer.open(store_path, "a").close()
    assert _chunk_files(store_path, "camera0_tactile") == ["0.0.0", "1.0.0"]
    np.testing.assert_array_equal(
        ReplayBuffer.open(store_path).read("camera0_tactile"), first["camera0_tactile"]
    )
