"""feltcli 0.2's *panel* names still import for one release: the new *pad* object itself, with a warning."""

from __future__ import annotations

import importlib

import pytest

RENAMED = [
    ("feltcli.base.contact", "panel_view", "pad_view"),
    ("feltcli.base.contact", "panel_active_cells", "pad_active_cells"),
    ("feltcli.base.contact", "panel_contact", "pad_contact"),
    ("feltcli.eval.frame_metrics", "frame_panel_matches", "frame_pad_matches"),
    ("feltcli.eval.frame_metrics", "panel_pressure_sums", "pad_pressure_sums"),
    ("feltcli.eval.frame_metrics", "panel_mean_pressure", "pad_mean_pressure"),
    ("feltcli.eval.frame_metrics", "panel_contact", "pad_contact"),
    ("feltcli.eval.metrics", "frame_panel_matches", "frame_pad_matches"),
    ("feltcli.eval.metrics", "panel_contact", "pad_contact"),
    ("feltcli.eval.metrics", "panel_view", "pad_view"),
    ("feltcli.model.generator", "PANEL_ROWS", "PAD_ROWS"),
    ("feltcli.model.generator", "PANEL_COLS", "PAD_COLS"),
    ("feltcli.model.generator", "N_PANELS", "N_PADS"),
    ("feltcli.model.generator", "panels_to_image", "pads_to_image"),
    ("feltcli.model.losses", "PANEL_COLS", "PAD_COLS"),
    ("feltcli.model.losses", "dilate_panels", "dilate_pads"),
]


@pytest.mark.parametrize(("module", "old", "new"), RENAMED)
def test_an_old_name_is_the_new_object_and_warns_naming_it(module: str, old: str, new: str) -> None:
    mod = importlib.import_module(module)
    mod.__dict__.pop(old, None)  # a name already looked up in this session warns no more
    with pytest.warns(DeprecationWarning, match=rf"{module}\.{old} is {module}\.{new} since feltcli 0\.3"):
        value = getattr(mod, old)
    assert value is getattr(mod, new)


def test_a_name_never_defined_is_still_an_attribute_error() -> None:
    contact = importlib.import_module("feltcli.base.contact")
    with pytest.raises(AttributeError, match="has no attribute 'pad_views'"):
        _ = contact.pad_views
