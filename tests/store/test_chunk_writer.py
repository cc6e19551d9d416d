"""One-row chunks written from a thread pool: the bytes zarr writes, refusals, the store path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.base.errors import StoreError
from feltcli.store.chunk_writer import EncodedRows, RowChunkWriter, encode_row, supports
from feltcli.store.replay_buffer import ReplayBuffer, make_compressor

ROW = (24, 24, 3)


def image_rows(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    smooth = np.repeat(np.repeat(rng.integers(0, 255, (n, 6, 6, 3), dtype=np.uint8), 4, 1), 4, 2)
    return smooth + rng.integers(0, 3, smooth.shape, dtype=np.uint8)


def two_arrays(tmp_path: Path, codec: str) -> tuple[Path, zarr.Array, zarr.Array]:
    folder = tmp_path / "s.zarr"
    data = zarr.open_group(zarr.storage.LocalStore(folder), mode="w", zarr_format=2).require_group("data")
    arrays = [
        data.create_array(
            name, shape=(0, 24, 24, 3), chunks=(1, 24, 24, 3), dtype="u1",
            compressors=make_compressor(codec), fill_value=0,
        )
        for name in ("pooled", "by_zarr")
    ]
    return folder, arrays[0], arrays[1]


@pytest.mark.parametrize("codec", ["jpegxl", "blosc-zstd"])
def test_chunk_files_are_byte_identical_to_zarrs_own_writes(tmp_path: Path, codec: str) -> None:
    folder, pooled, by_zarr = two_arrays(tmp_path, codec)
    rows = image_rows(9)
    writer = RowChunkWriter(threads=3)
    for array in (pooled, by_zarr):
        array.resize((12, 24, 24, 3))
    writer.write(pooled, 3, rows)
    by_zarr[3:12] = rows
    writer.close()
    names = [f"{i}.0.0.0" for i in range(3, 12)]
    stored = {p.name for p in (folder / "data" / "by_zarr").iterdir() if not p.name.startswith(".")}
    assert stored == set(names)
    for name in names:
        pooled_bytes = (folder / "data" / "pooled" / name).read_bytes()
        assert pooled_bytes == (folder / "data" / "by_zarr" / name).read_bytes()
    np.testing.assert_array_equal(zarr.open_group(folder, mode="r")["data/pooled"][3:], rows)
    assert not zarr.open_group(folder, mode="r")["data/pooled"][:3].any()  # untouched rows: fill value


def test_arrays_it_cannot_serve_are_refused_and_bad_rows_too(tmp_path: Path) -> None:
    folder, pooled, _ = two_arrays(tmp_path, "jpegxl")
    data = zarr.open_group(folder, mode="a")["data"]
    lowdim = data.create_array("pos", shape=(10, 3), chunks=(5, 3), dtype="f4")
    v3_store = zarr.storage.LocalStore(tmp_path / "v3.zarr")
    v3 = zarr.create_array(v3_store, shape=(4, 2), chunks=(1, 2), dtype="f4")
    assert supports(pooled) and not supports(lowdim) and not supports(v3)
    writer = RowChunkWriter(threads=2)
    with pytest.raises(ValueError, match="one-row chunks"):
        writer.write(lowdim, 0, np.zeros((5, 3), np.float32))
    with pytest.raises(ValueError, match="start at -1"):
        writer.write(pooled, -1, image_rows(3))
    with pytest.raises(ValueError, match="do not fit"):
        writer.write(pooled, 0, np.zeros((2, 24, 25, 3), np.uint8))


def test_episode_images_go_through_the_pool_and_read_back_exactly(tmp_path: Path) -> None:
    rows = image_rows(7)
    with ReplayBuffer.create(tmp_path / "rb.zarr") as rb:
        with rb.episode_writer("a") as writer:
            writer.append({"camera0_rgb": rows[:4], "t": np.arange(4.0)})
            writer.append({"camera0_rgb": rows[4:], "t": np.arange(4.0, 7.0)})
        assert rb._chunk_writer is not None  # the image key took the pooled path
    back = ReplayBuffer.open(tmp_path / "rb.zarr")
    np.testing.assert_array_equal(back.read("camera0_rgb"), rows)
    np.testing.assert_array_equal(back.read("t"), np.arange(7.0))


def test_a_local_store_gets_whole_chunk_files_and_no_temporaries(tmp_path: Path) -> None:
    folder, pooled, _ = two_arrays(tmp_path, "jpegxl")
    pooled.resize((40, 24, 24, 3))
    writer = RowChunkWriter(threads=2)
    writer.write(pooled, 0, image_rows(40, seed=1))
    writer.write(pooled, 5, image_rows(3, seed=2))  # rewriting rows replaces their chunk files
    writer.close()
    files = sorted(p.name for p in (folder / "data" / "pooled").iterdir() if not p.name.startswith("."))
    assert files == sorted(f"{i}.0.0.0" for i in range(40))  # nothing .partial left behind
    back = zarr.open_group(folder, mode="r")["data/pooled"][:]
    want = image_rows(40, seed=1)
    want[5:8] = image_rows(3, seed=2)
    np.testing.assert_array_equal(back, want)


def test_a_store_that_is_not_a_folder_gets_the_same_rows_through_zarr(tmp_path: Path) -> None:
    store = zarr.storage.MemoryStore()
    array = zarr.create_array(
        store, shape=(6, 24, 24, 3), chunks=(1, 24, 24, 3), dtype="u1",
        compressors=make_compressor("jpegxl"), fill_value=0, zarr_format=2,
    )
    rows = image_rows(6, seed=3)
    RowChunkWriter(threads=2).write(array, 0, rows)
    np.testing.assert_array_equal(zarr.open_array(store, mode="r")[:], rows)


def test_pre_encoded_chunks_are_stored_as_they_are_when_the_codec_matches(tmp_path: Path) -> None:
    rows, other = image_rows(5, seed=4), image_rows(5, seed=5)
    jpegxl, blosc = make_compressor("jpegxl"), make_compressor("blosc-zstd")
    as_jpegxl = tuple(encode_row(jpegxl, row) for row in rows)
    as_blosc = tuple(encode_row(blosc, row) for row in other)
    with ReplayBuffer.create(tmp_path / "rb.zarr") as rb, rb.episode_writer("a") as writer:
        writer.append({"camera0_rgb": EncodedRows.of(as_jpegxl, jpegxl, ROW, "u1"), "t": np.arange(5.0)})
        # Chunks under another codec than the store's: decoded, then encoded with the store's codec.
        writer.append({"camera0_rgb": EncodedRows.of(as_blosc, blosc, ROW, "u1"), "t": np.arange(5.0)})
    folder = tmp_path / "rb.zarr" / "data" / "camera0_rgb"
    assert tuple((folder / f"{i}.0.0.0").read_bytes() for i in range(5)) == as_jpegxl  # verbatim
    assert tuple((folder / f"{i}.0.0.0").read_bytes() for i in range(5, 10)) == tuple(
        encode_row(jpegxl, row) for row in other
    )
    back = ReplayBuffer.open(tmp_path / "rb.zarr").read("camera0_rgb")
    np.testing.assert_array_equal(back, np.concatenate([rows, other]))


def test_encoded_rows_carry_no_pixels_and_decode_to_the_rows() -> None:
    import pickle

    rows = image_rows(128, seed=6)
    jpegxl = make_compressor("jpegxl")
    chunks = tuple(encode_row(jpegxl, row) for row in rows)
    encoded = EncodedRows.of(chunks, jpegxl, rows.shape[1:], rows.dtype)
    assert encoded.shape == rows.shape and encoded.dtype == np.uint8 and len(encoded) == 128
    sent = pickle.dumps(encoded, protocol=pickle.HIGHEST_PROTOCOL)  # what a worker sends the writer
    assert len(sent) < sum(map(len, chunks)) + 4096  # the chunks and a little metadata, no pixels
    np.testing.assert_array_equal(pickle.loads(sent).decode(), rows)


def test_encoded_rows_of_another_row_shape_are_refused(tmp_path: Path) -> None:
    jpegxl = make_compressor("jpegxl")
    small = image_rows(2, seed=7)[:, :16, :16]
    encoded = EncodedRows.of(tuple(encode_row(jpegxl, r) for r in small), jpegxl, (16, 16, 3), "u1")
    with ReplayBuffer.create(tmp_path / "rb.zarr") as rb:
        rb.add_episode({"camera0_rgb": image_rows(2), "t": np.arange(2.0)})
        with pytest.raises(StoreError, match="do not match the store"), rb.episode_writer("b") as writer:
            writer.append({"camera0_rgb": encoded, "t": np.arange(2.0)})
