"""`felt latency` fits only the frames `felt sync` stores: a QR clock's lead-in (the filmed clock,
then the covered lens) shows no gripper and is left out of the RGB fit."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import feltcli.latency.run as latency_run
from feltcli.latency.features import frame_features
from feltcli.latency.run import LatencySettings, measure_episode
from feltcli.latency.search import LagFit
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_clocks import qr_lead_in_frames
from feltcli.raw.episode import RawEpisode, find_episodes
from feltcli.sync.episode import SyncSettings, read_episode

QR_TAKE = DemoConfig(
    n_episodes=1,
    duration_s=4.0,
    width=160,
    height=120,
    with_mask=False,
    robot_format="npz",
    clock="qr",
    seed=3,
)


@pytest.fixture(scope="module")
def qr_episode(tmp_path_factory: pytest.TempPathFactory) -> RawEpisode:
    raw = tmp_path_factory.mktemp("qr") / "raw"
    generate_raw_dataset(raw, QR_TAKE)
    (episode,) = find_episodes(raw)
    return episode


def test_the_rgb_fit_sees_the_frames_sync_stores_and_no_lead_in(
    qr_episode: RawEpisode, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: dict[str, Any] = {}

    def spy(features: np.ndarray, received: np.ndarray, *args: Any) -> LagFit:
        seen["features"], seen["received"] = features, received
        return LagFit.undetermined("not fitted here: the test checks which frames go in")

    monkeypatch.setattr(latency_run, "rgb_latency", spy)
    measure_episode(qr_episode, LatencySettings())
    inputs = read_episode(qr_episode, SyncSettings())  # the episode as felt sync reads it
    clock = inputs.clock
    lead_in = clock.lead_in_frames
    assert clock.name == "qr" and lead_in == sum(qr_lead_in_frames(QR_TAKE))  # the take's QR + black frames
    np.testing.assert_array_equal(seen["received"], clock.times[lead_in:])
    decoded = frame_features(inputs.video, lead_in + len(seen["features"]))
    np.testing.assert_array_equal(seen["features"], decoded[lead_in:])  # frame k of the fit: stored frame k
