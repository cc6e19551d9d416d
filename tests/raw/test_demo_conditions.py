"""The example generator's tactile conditions (raw.demo_scene): each changes what it says and
nothing else, and the default streams do not depend on them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from feltcli.base.errors import ConfigError
from feltcli.raw.demo import DemoConfig
from feltcli.raw.demo_config import check_config
from feltcli.raw.demo_scene import PAD_ROWS, plan_episode, sample_episode, scene_state

BASE = DemoConfig(n_episodes=2, duration_s=5.0, width=160, height=120, seed=4)


def _episode(index: int = 0, **condition: object):
    return sample_episode(dataclasses.replace(BASE, **condition), index)


def test_the_defaults_give_the_streams_of_a_config_that_names_them() -> None:
    named = _episode(pressure="width", normalised_tactile=False, start_grasping=False, off_centre_touch=False)
    plain = _episode()
    for stream in ("left", "right", "left_t", "robot_width", "robot_pos"):
        assert np.array_equal(getattr(named, stream), getattr(plain, stream))


def test_normalised_tactile_scales_each_contact_frame_to_peak_one_and_leaves_the_rest() -> None:
    plain, scaled = _episode(), _episode(normalised_tactile=True)
    for pad in ("left", "right"):
        peaks = getattr(plain, pad).reshape(len(getattr(plain, pad)), -1).max(axis=1)
        contact = peaks > 0.05
        assert (
            contact.sum() > 10 and len(np.unique(peaks[contact])) > 10
        )  # the plain pads keep their pressure
        scaled_peaks = getattr(scaled, pad).reshape(len(peaks), -1).max(axis=1)
        assert np.all(scaled_peaks[contact] == 1.0)
        assert np.array_equal(getattr(scaled, pad)[~contact], getattr(plain, pad)[~contact])
        ratio = getattr(scaled, pad)[contact] / np.maximum(getattr(plain, pad)[contact], 1e-9)
        big = getattr(plain, pad)[contact] > 0.05
        assert np.allclose(
            ratio[big], np.repeat(1 / peaks[contact], 384).reshape(ratio.shape)[big], rtol=2e-3
        )


def _pressure_at_width(plan, pad: str = "left_pressure"):
    """Pressure while closing and while opening at the same widths, for the first grasp."""
    g = plan.grasps[0]
    closing = np.linspace(g.touch_s, g.squeezed_s, 200)
    opening = np.linspace(g.release_s, g.open_s, 400)
    close_state, open_state = scene_state(plan, closing), scene_state(plan, opening)
    order = np.argsort(close_state["gripper_width"])
    widths = open_state["gripper_width"]
    inside = (widths > close_state["gripper_width"].min()) & (widths < g.size_m) & open_state["left_contact"]
    at_close = np.interp(widths[inside], close_state["gripper_width"][order], close_state[pad][order])
    return at_close, open_state[pad][inside]


def test_hysteresis_presses_harder_opening_than_closing_at_the_same_width() -> None:
    plain = plan_episode(BASE, 0)
    at_close, at_open = _pressure_at_width(plain)
    assert np.allclose(at_open, at_close, rtol=0.065)  # a function of the width, the ±3 % wobble aside
    at_close, at_open = _pressure_at_width(plan_episode(dataclasses.replace(BASE, pressure="hysteresis"), 0))
    partly = at_close < 0.8 * at_close.max()  # not yet fully squeezed (there the branches meet)
    assert partly.sum() > 20 and np.all(at_open[partly] > 1.065 * at_close[partly])


def test_a_compliant_object_keeps_pressing_harder_while_the_width_holds() -> None:
    for pressure, rises in (("width", False), ("compliant", True)):
        plan = plan_episode(dataclasses.replace(BASE, pressure=pressure), 0)
        g = plan.grasps[0]
        hold = scene_state(plan, np.array([g.squeezed_s + 0.01, g.release_s - 0.01]))
        assert np.ptp(hold["gripper_width"]) < 1e-9
        # the ±3 % wobble aside, only the compliant object's pressure climbs (by > 15 %)
        assert (hold["left_pressure"][1] > 1.15 * hold["left_pressure"][0]) == rises


def test_a_take_already_grasping_starts_in_contact_and_releases() -> None:
    plan = plan_episode(dataclasses.replace(BASE, start_grasping=True), 0)
    state = scene_state(plan, np.array([0.0, plan.grasps[0].release_s, plan.duration_s - 0.01]))
    assert state["left_contact"][0] and state["right_contact"][0]
    assert state["squeeze"][0] == pytest.approx(1.0)
    assert plan.grasps[0].touch_s < 0 < plan.grasps[0].release_s
    assert not state["left_contact"][-1]
    # the same episode, a later start: the default plan's hold, shifted
    plain = plan_episode(BASE, 0)
    shift = plain.grasps[0].release_s - plan.grasps[0].release_s
    assert np.allclose(scene_state(plan, np.array([0.5]))["gripper_width"],
                       scene_state(plain, np.array([0.5 + shift]))["gripper_width"])  # fmt: skip


def test_an_off_centre_touch_starts_on_one_pad_at_an_edge_row() -> None:
    config = dataclasses.replace(BASE, off_centre_touch=True)
    plan = plan_episode(config, 0)  # an even episode: centred by default
    t = np.linspace(0.0, plan.duration_s, 4000)
    state = scene_state(plan, t)
    first = {pad: t[np.argmax(state[f"{pad}_contact"])] for pad in ("left", "right")}
    assert abs(first["left"] - first["right"]) > 0.1  # one pad touches (and pushes) long before the other
    plain = scene_state(plan_episode(BASE, 0), t)
    plain_first = [t[np.argmax(plain[f"{pad}_contact"])] for pad in ("left", "right")]
    assert abs(plain_first[0] - plain_first[1]) < abs(first["left"] - first["right"])
    episode = sample_episode(config, 0)
    near = "left" if first["left"] < first["right"] else "right"
    pad = getattr(episode, near)
    rows = pad.sum(axis=2)  # (T, 12) pressure per row across the pad
    pressed = rows.sum(axis=1) > 0.5 * rows.sum(axis=1).max()
    centre_row = (rows[pressed] * (np.arange(PAD_ROWS) + 0.5)).sum(axis=1) / rows[pressed].sum(axis=1)
    assert np.all(centre_row < PAD_ROWS / 2 - 1.5)  # off-centre, towards the pad's top edge


def test_an_unknown_pressure_model_is_refused() -> None:
    with pytest.raises(ConfigError, match="pressure must be one of width, hysteresis, compliant"):
        check_config(dataclasses.replace(BASE, pressure="elastic"))
