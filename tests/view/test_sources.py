"""What `felt view` reads (feltcli.view.sources): a raw episode synced in memory is the episode a
`felt sync` with the same flags stores — same frame times, same pictures — and nothing is written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.sync.dataset import SyncSettings, sync_dataset
from feltcli.view.episode_video import EpisodeView, ViewSettings, view_episode
from feltcli.view.sources import RawEpisodeSource, StoreEpisode, frame_rate, open_source

RAW = DemoConfig(n_episodes=2, duration_s=1.5, width=160, height=120, seed=3)
SETTINGS = SyncSettings(size=64, rgb_latency_s=0.262)


@pytest.fixture(scope="module")
def synced(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("raw")
    generate_raw_dataset(root / "raw", RAW)
    sync_dataset(root / "raw", root / "out.zarr", SETTINGS)
    return root / "raw", root / "out.zarr"


def _pictures(view: EpisodeView, indices: list[int]) -> list[np.ndarray]:
    pictures, index = [], 0
    for block in view.source.blocks(view.read_keys, 16):
        for k in range(len(block["camera0_tactile"])):
            if index in indices:
                pictures.append(view.frame(index, {key: rows[k] for key, rows in block.items()}))
            index += 1
    return pictures


def test_a_raw_episode_has_the_frame_times_of_the_store_synced_with_the_same_flags(synced) -> None:
    raw, store = synced
    name = sorted(p.name for p in raw.iterdir())[1]
    source = open_source(raw / name, settings=SETTINGS)
    assert isinstance(source, RawEpisodeSource)
    stored = open_source(store, 1)
    assert isinstance(stored, StoreEpisode) and stored.name == name
    assert source.n_frames == stored.n_frames
    np.testing.assert_array_equal(source.frame_times, stored.frame_times)
    other = open_source(raw / name, settings=SyncSettings(size=64, rgb_latency_s=0.1))
    common = min(other.n_frames, source.n_frames)
    assert not np.array_equal(other.frame_times[:common], source.frame_times[:common])


def test_a_raw_episode_draws_the_same_pictures_as_its_synced_store(synced) -> None:
    raw, store = synced
    name = sorted(p.name for p in raw.iterdir())[1]
    settings = ViewSettings()
    from_raw = EpisodeView(open_source(raw / name, settings=SETTINGS), settings)
    from_store = EpisodeView(open_source(store, 1), settings)
    assert from_raw.fps == pytest.approx(from_store.fps)
    indices = [0, from_raw.source.n_frames // 2, from_raw.source.n_frames - 1]
    for a, b in zip(_pictures(from_raw, indices), _pictures(from_store, indices), strict=True):
        np.testing.assert_array_equal(a, b)


def test_viewing_a_raw_episode_writes_only_the_file(synced, tmp_path: Path) -> None:
    raw, _ = synced
    name = sorted(p.name for p in raw.iterdir())[0]
    before = sorted(str(p) for p in raw.rglob("*"))
    report = view_episode(raw / name, tmp_path / "raw.png", sync_settings=SETTINGS, contact_sheet=True)
    assert report.episode == name
    assert sorted(str(p) for p in raw.rglob("*")) == before
    assert [p.name for p in tmp_path.iterdir()] == ["raw.png"]


def test_a_folder_of_raw_episodes_is_refused_with_a_hint(synced) -> None:
    raw, _ = synced
    with pytest.raises(ConfigError, match="one episode"):
        open_source(raw)


def test_frame_rate_is_one_over_the_median_step() -> None:
    assert frame_rate(np.arange(10) / 59.94) == pytest.approx(59.94)
    assert frame_rate(np.zeros(1)) == 60.0
