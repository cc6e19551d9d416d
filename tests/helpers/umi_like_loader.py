"""What UMI / Diffusion Policy / Touch-in-the-Wild training code does to open a replay buffer.

Run with the zarr-python 2.x interpreter of ``make test`` (``FELT_ZARR2_PYTHON``); it imports
nothing of feltcli. Written from their loaders' code (``diffusion_policy/common/replay_buffer.py``,
``common/sampler.py``, ``codecs/imagecodecs_numcodecs.py`` and ``dataset/umi_dataset.py`` of
real-stanford/universal_manipulation_interface and real-stanford/diffusion_policy, and the tactile
sampler of Touch-in-the-Wild) to behave as they do:

- the JPEG-XL codec they register under ``imagecodecs_jpegxl`` *before anything else*: a class
  whose constructor takes exactly their parameters (an unknown key in a stored config is a
  ``TypeError``), decoding with ``imagecodecs.jpegxl_decode``;
- ``ReplayBuffer.copy_from_path`` (``zarr.open(path, 'r')``, every ``meta/`` entry and every
  ``data/`` array copied into a ``zarr.MemoryStore`` without recompression), the same from a
  ``zarr.ZipStore`` for a ``.zarr.zip`` (``UmiDataset``), and ``create_from_path(path, 'r')``;
  then their constructor's check that every ``data/`` array has ``episode_ends[-1]`` rows;
- Diffusion Policy's ``SequenceSampler`` (sequences of 16 with 1 step of padding before and 7
  after, which never cross an episode boundary) and the Touch-in-the-Wild sampler's strided
  tactile windows (horizon 2, every 3rd frame, the first frame repeated before the start).

Usage: ``python umi_like_loader.py [--no-samplers] [--dump DIR] OUT.json STORE [STORE ...]``; for
each store the JSON holds ``ok`` (or ``error``: the exception a user of those loaders would see),
per key shape / dtype / sha256 of every episode's rows, the number of sequences, and any sampler
check that failed. With ``--dump DIR`` each store's arrays are also saved as ``DIR/<i>.npz``.
"""

from __future__ import annotations

import hashlib
import json
import sys
import traceback
from pathlib import Path

import imagecodecs
import numcodecs
import numpy as np
import zarr
from numcodecs.abc import Codec
from numcodecs.compat import ndarray_copy

HORIZON, PAD_BEFORE, PAD_AFTER = 16, 1, 7
TACTILE_HORIZON, TACTILE_STEP = 2, 3


class JpegXl(Codec):
    """The JPEG-XL codec class the loaders register (their constructor, their decode call)."""

    codec_id = "imagecodecs_jpegxl"

    def __init__(
        self,
        level=None,
        effort=None,
        distance=None,
        lossless=None,
        decodingspeed=None,
        photometric=None,
        planar=None,
        usecontainer=None,
        index=None,
        keeporientation=None,
        numthreads=None,
    ):
        self.level, self.effort, self.distance = level, effort, distance
        self.lossless = bool(lossless)
        self.decodingspeed, self.photometric, self.planar = decodingspeed, photometric, planar
        self.usecontainer, self.index = usecontainer, index
        self.keeporientation, self.numthreads = keeporientation, numthreads

    def encode(self, buf):
        return imagecodecs.jpegxl_encode(
            np.squeeze(np.asarray(buf)), level=self.level, effort=self.effort, lossless=self.lossless
        )

    def decode(self, buf, out=None):
        # a chunk's bytes decode to the same pixels every time: each distinct chunk is decoded once
        # (a store is read at every moment of a write, and by every sample, with the frames unchanged)
        key = (bytes(buf), self.index, self.keeporientation)
        pixels = _DECODED.get(key)
        if pixels is None:
            pixels = imagecodecs.jpegxl_decode(
                buf, index=self.index, keeporientation=self.keeporientation, numthreads=self.numthreads
            )
            if len(_DECODED) >= _DECODED_MAX:
                _DECODED.clear()
            _DECODED[key] = pixels
        return ndarray_copy(pixels, out) if out is not None else pixels.copy()


_DECODED: dict[tuple, np.ndarray] = {}
_DECODED_MAX = 4096


numcodecs.register_codec(JpegXl)


def check_replay_buffer(root) -> np.ndarray:
    """Their ``ReplayBuffer.__init__``: the groups, and every data array's length."""
    assert "data" in root
    assert "meta" in root
    assert "episode_ends" in root["meta"]
    episode_ends = root["meta"]["episode_ends"][:]
    for key, value in root["data"].items():
        assert value.shape[0] == root["meta"]["episode_ends"][-1], (
            f"data/{key} has {value.shape[0]} rows, episode_ends[-1] is {episode_ends[-1]}"
        )
    return episode_ends


def copy_from_store(src_store) -> zarr.Group:
    """``ReplayBuffer.copy_from_store(src_store, store=zarr.MemoryStore())``."""
    src_root = zarr.group(src_store)
    store = zarr.MemoryStore()
    root = zarr.group(store=store)
    zarr.copy_store(source=src_store, dest=store, source_path="/meta", dest_path="/meta", if_exists="replace")
    root.create_group("data", overwrite=True)
    for key in src_root["data"].keys():
        value = src_root["data"][key]  # builds the compressor from its stored config: their TypeError
        if value.compressor is not None:  # same chunks and compressor: copied without recompression
            numcodecs.get_codec(value.compressor.get_config())
        path = "/data/" + key
        zarr.copy_store(source=src_store, dest=store, source_path=path, dest_path=path, if_exists="replace")
    check_replay_buffer(root)
    return root


def open_like_the_loaders(path: Path) -> list[tuple[str, zarr.Group]]:
    """Every way their training code opens ``path``: one root per way."""
    roots = []
    if path.name.endswith(".zip"):
        with zarr.ZipStore(str(path), mode="r") as zip_store:  # UmiDataset, cache_dir=None
            roots.append(("ZipStore -> copy_from_store", copy_from_store(zip_store)))
    group = zarr.open(str(path), "r")  # ReplayBuffer.copy_from_path
    roots.append(("copy_from_path", copy_from_store(group.store)))
    group = zarr.open(str(path), "r")  # ReplayBuffer.create_from_path(mode='r')
    check_replay_buffer(group)
    roots.append(("create_from_path", group))
    return roots


def create_indices(episode_ends: np.ndarray) -> np.ndarray:
    """Diffusion Policy's ``create_indices``: (buffer_start, buffer_end, sample_start, sample_end)."""
    pad_before = min(max(PAD_BEFORE, 0), HORIZON - 1)
    pad_after = min(max(PAD_AFTER, 0), HORIZON - 1)
    indices = []
    for i in range(len(episode_ends)):
        start_idx = 0 if i == 0 else int(episode_ends[i - 1])
        episode_length = int(episode_ends[i]) - start_idx
        for idx in range(-pad_before, episode_length - HORIZON + pad_after + 1):
            buffer_start = max(idx, 0) + start_idx
            buffer_end = min(idx + HORIZON, episode_length) + start_idx
            start_offset = buffer_start - (idx + start_idx)
            end_offset = (idx + HORIZON + start_idx) - buffer_end
            indices.append([buffer_start, buffer_end, start_offset, HORIZON - end_offset])
    return np.array(indices, dtype=np.int64).reshape(-1, 4)


def sample_sequence(array, index: np.ndarray) -> np.ndarray:
    """Diffusion Policy's ``SequenceSampler.sample_sequence`` for one key."""
    buffer_start, buffer_end, sample_start, sample_end = (int(v) for v in index)
    sample = array[buffer_start:buffer_end]
    if sample_start > 0 or sample_end < HORIZON:
        data = np.zeros((HORIZON, *array.shape[1:]), dtype=array.dtype)
        if sample_start > 0:
            data[:sample_start] = sample[0]
        if sample_end < HORIZON:
            data[sample_end:] = sample[-1]
        data[sample_start:sample_end] = sample
        return data
    return sample


def tactile_window(array, current: int, start: int) -> np.ndarray:
    """Touch-in-the-Wild's tactile (and RGB) observation: strided, the first frame repeated before."""
    num_valid = min(TACTILE_HORIZON, (current - start) // TACTILE_STEP + 1)
    slice_start = current - (num_valid - 1) * TACTILE_STEP
    output = array[slice_start : current + 1 : TACTILE_STEP]
    assert output.shape[0] == num_valid
    if output.shape[0] < TACTILE_HORIZON:
        padding = np.repeat(output[:1], TACTILE_HORIZON - output.shape[0], axis=0)
        output = np.concatenate([padding, output], axis=0)
    return output


def check_samplers(root, episode_ends: np.ndarray, full: dict[str, np.ndarray]) -> list[str]:
    """Run both samplers over every sequence; each must hold only its own episode's rows."""
    problems: list[str] = []
    indices = create_indices(episode_ends)
    episode_of = np.searchsorted(episode_ends, np.arange(int(episode_ends[-1])), side="right")
    for key, array in root["data"].items():
        rows = full[key]
        for index in indices:
            buffer_start, buffer_end, sample_start, sample_end = (int(v) for v in index)
            got = sample_sequence(array, index)
            episode = episode_of[buffer_start]
            lo = 0 if episode == 0 else int(episode_ends[episode - 1])
            hi = int(episode_ends[episode])
            if not lo <= buffer_start < buffer_end <= hi:
                problems.append(f"{key}: sequence {buffer_start}:{buffer_end} crosses an episode end")
                break
            want = np.concatenate(
                [
                    np.repeat(rows[buffer_start : buffer_start + 1], sample_start, axis=0),
                    rows[buffer_start:buffer_end],
                    np.repeat(rows[buffer_end - 1 : buffer_end], HORIZON - sample_end, axis=0),
                ]
            )
            if got.shape != (HORIZON, *array.shape[1:]) or not np.array_equal(got, want):
                problems.append(f"{key}: sequence at {buffer_start} differs from the episode's rows")
                break
        if key in ("camera0_tactile", "camera0_rgb"):
            for current in range(int(episode_ends[-1])):
                episode = episode_of[current]
                start = 0 if episode == 0 else int(episode_ends[episode - 1])
                got = tactile_window(array, current, start)
                first = max(start, current - (TACTILE_HORIZON - 1) * TACTILE_STEP)
                first = current - (current - first) // TACTILE_STEP * TACTILE_STEP
                picked = rows[first : current + 1 : TACTILE_STEP]
                want = np.concatenate([np.repeat(picked[:1], TACTILE_HORIZON - len(picked), axis=0), picked])
                if not np.array_equal(got, want):
                    problems.append(f"{key}: tactile window at {current} differs")
                    break
    return problems


def load(path: Path, dump: Path | None, samplers: bool) -> dict:
    result: dict = {"path": str(path)}
    try:
        roots = open_like_the_loaders(path)
        name, root = roots[0]
        episode_ends = root["meta"]["episode_ends"][:]
        full = {key: value[:] for key, value in root["data"].items()}
        for other_name, other in roots[1:]:
            for key, rows in full.items():
                if not np.array_equal(other["data"][key][:], rows):
                    raise AssertionError(f"{other_name} and {name} read different data/{key}")
        result["episode_ends"] = [int(e) for e in episode_ends]
        result["episode_ends_dtype"] = str(root["meta"]["episode_ends"].dtype)
        result["keys"] = {
            key: {
                "shape": list(rows.shape),
                "dtype": str(rows.dtype),
                "episode_sha256": [
                    hashlib.sha256(np.ascontiguousarray(rows[lo:hi]).tobytes()).hexdigest()
                    for lo, hi in zip(np.r_[0, episode_ends[:-1]], episode_ends, strict=True)
                ],
            }
            for key, rows in full.items()
        }
        result["sequences"] = len(create_indices(episode_ends)) if len(episode_ends) else 0
        result["sampler_problems"] = (
            check_samplers(root, episode_ends, full) if samplers and len(episode_ends) else []
        )
        if dump is not None:
            np.savez(dump, episode_ends=episode_ends, **{f"data/{k}": v for k, v in full.items()})
        result["ok"] = True
    except Exception as exc:  # what a user of those loaders would see
        result["ok"] = False
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc(limit=4)
    return result


def main(argv: list[str]) -> None:
    dump_dir, samplers = None, True
    while argv[0].startswith("--"):
        if argv[0] == "--no-samplers":
            samplers, argv = False, argv[1:]
        elif argv[0] == "--dump":
            dump_dir, argv = Path(argv[1]), argv[2:]
            dump_dir.mkdir(parents=True, exist_ok=True)
        else:
            raise SystemExit(f"unknown option {argv[0]}")
    out, stores = Path(argv[0]), [Path(p) for p in argv[1:]]
    results = [
        load(p, None if dump_dir is None else dump_dir / f"{i}.npz", samplers) for i, p in enumerate(stores)
    ]
    out.write_text(json.dumps(results))


if __name__ == "__main__":
    main(sys.argv[1:])
