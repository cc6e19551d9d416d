"""The one unknown-settings check and the atomic small-file write (feltcli.base)."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from feltcli.base.atomic_file import temporary_beside, write_json_atomically, write_text_atomically
from feltcli.base.errors import ConfigError, InputError
from feltcli.base.settings import field_names, reject_unknown


@dataclasses.dataclass
class _Settings:
    lr: float = 1e-3
    epochs: int = 3


def test_known_settings_pass_and_field_names_are_the_dataclass_fields() -> None:
    assert field_names(_Settings) == {"lr", "epochs"}
    reject_unknown({"lr": 2e-3}, field_names(_Settings), what="train settings")


def test_unknown_settings_are_named_with_the_known_ones_and_the_file() -> None:
    with pytest.raises(InputError) as caught:
        reject_unknown(
            {"lr": 1, "epochz": 2, "batch": 3},
            {"lr", "epochs"},
            what="keys",
            path="meta.json",
            error=InputError,
        )
    assert caught.value.one_line() == "meta.json: unknown keys: batch, epochz (known: epochs, lr)"
    with pytest.raises(ConfigError, match="unknown loss settings: x"):
        reject_unknown({"x": 1}, set(), what="loss settings")


def test_atomic_write_replaces_the_content_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "marker.json"
    target.write_text("old")
    write_json_atomically(target, {"b": 1, "a": [1, 2]}, indent=2)
    assert json.loads(target.read_text()) == {"b": 1, "a": [1, 2]}
    assert target.read_text() == json.dumps({"b": 1, "a": [1, 2]}, indent=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["marker.json"]


def test_a_failed_atomic_write_keeps_the_old_content(tmp_path: Path) -> None:
    target = tmp_path / "a.json"
    target.write_text("old")
    with pytest.raises(TypeError):
        write_json_atomically(target, {"not json": object()})
    assert target.read_text() == "old"
    write_text_atomically(target, "new")
    assert target.read_text() == "new"
    assert not temporary_beside(target).exists()
    assert str(os.getpid()) in temporary_beside(target).name
