"""`felt latency` compares each pooled estimate with what `felt sync` applied to the episodes it
pools: meta.json's latency where an episode sets one, not the command's setting it overrides."""

from __future__ import annotations

from feltcli.cli.latency import _pooled_lines
from feltcli.latency.report import EpisodeLatency, LatencyReport, RgbClock
from feltcli.latency.search import LagFit

CONFIGURED = {"rgb": 0.315, "tactile": 0.02, "robot": 0.001}


def _fit(latency_s: float) -> LagFit:
    return LagFit(status="ok", latency_s=latency_s, standard_error_s=0.002, confidence=0.9)


def _episode(name: str, rgb_applied_s: float, tactile_applied_s: float, *, in_meta: bool) -> EpisodeLatency:
    clock = RgbClock("timestamps", rgb_applied_s, rgb_applied_s, in_meta)
    return EpisodeLatency(
        name, _fit(0.250), _fit(0.027), clock=clock,
        tactile_applied_s=tactile_applied_s, tactile_set_in_meta=in_meta,
    )  # fmt: skip


def test_every_episode_setting_its_latency_in_meta_json_is_compared_with_that() -> None:
    episodes = [_episode(f"ep{i}", 0.250, 0.030, in_meta=True) for i in range(4)]
    lines = _pooled_lines(LatencyReport.pool(CONFIGURED, episodes))
    assert lines[0].endswith("over 4 episodes (+0 ms vs 0.250)"), lines[0]
    assert lines[1] == "  (4 of 4 episodes set rgb_latency_s in meta.json; vs what they applied)"
    assert lines[2].endswith("over 4 episodes (-3 ms vs 0.030)"), lines[2]
    assert lines[3] == "  (4 of 4 episodes set tactile_latency_s in meta.json; vs what they applied)"
    assert max(len(line) for line in lines) <= 80


def test_a_mix_is_compared_with_the_mean_applied_and_the_configured_alone_as_before() -> None:
    mixed = [_episode("ep0", 0.240, 0.020, in_meta=True), _episode("ep1", 0.320, 0.020, in_meta=False)]
    lines = _pooled_lines(LatencyReport.pool(CONFIGURED, mixed))
    assert lines[0].endswith("(-30 ms vs 0.280)"), lines[0]  # 0.250 − (0.240 + 0.320) / 2
    assert lines[1] == "  (1 of 2 episodes set rgb_latency_s in meta.json; vs the mean applied)"
    configured = [_episode(f"ep{i}", 0.315, 0.020, in_meta=False) for i in range(2)]
    lines = _pooled_lines(LatencyReport.pool(CONFIGURED, configured))
    assert lines[0].endswith("over 2 episodes (-65 ms vs 0.315)"), lines[0]  # the line as it always was
    assert lines[1].startswith("tactile ") and lines[1].endswith("(+7 ms vs 0.020)"), lines[1]
