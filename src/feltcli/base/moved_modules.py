"""The module paths of feltcli 0.1 and 0.2, kept importable for one release (deprecated).

feltcli 0.2 moved its 45 flat modules into stage packages (``feltcli.store.replay_buffer`` was
``feltcli.replay_buffer``); 0.3 moved a few modules to the package of their job
(``feltcli.view.content`` is ``feltcli.eval.content``; docs/layout.md has the whole map). Users'
scripts that import an old path keep working: :class:`MovedModuleFinder` (installed by ``import
feltcli``) answers an old name with the new module itself, so ``feltcli.replay_buffer.ReplayBuffer
is feltcli.store.replay_buffer.ReplayBuffer``, and warns once with a :class:`DeprecationWarning`
naming the new path and the release that drops the old one. Three old modules share
their name with a new package (``feltcli.sync``, ``feltcli.train``, ``feltcli.augment``): those
packages answer the old module's names through :func:`package_getattr`.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

MOVED_IN_0_2: dict[str, str] = {
    "feltcli.errors": "feltcli.base.errors",
    "feltcli.defaults": "feltcli.base.defaults",
    "feltcli.cores": "feltcli.base.cores",
    "feltcli.prefetch": "feltcli.base.prefetch",
    "feltcli.outputs": "feltcli.base.outputs",
    "feltcli.distributed": "feltcli.base.distributed",
    "feltcli.video": "feltcli.frames.video",
    "feltcli.visual": "feltcli.frames.cleanup",
    "feltcli.raw_episode": "feltcli.raw.episode",
    "feltcli.demo_raw": "feltcli.raw.demo",
    "feltcli.timeline": "feltcli.sync.timeline",
    "feltcli.episode_sync": "feltcli.sync.episode",
    "feltcli.sync": "feltcli.sync.dataset",
    "feltcli.sharding": "feltcli.sync.sharding",
    "feltcli.sharded_sync": "feltcli.sync.sharded",
    "feltcli.replay_buffer": "feltcli.store.replay_buffer",
    "feltcli.chunk_writer": "feltcli.store.chunk_writer",
    "feltcli.compressors": "feltcli.store.compressors",
    "feltcli.key_ranges": "feltcli.store.key_ranges",
    "feltcli.merge": "feltcli.store.merge",
    "feltcli.inspection": "feltcli.store.inspection",
    "feltcli.lerobot_format": "feltcli.lerobot.format",
    "feltcli.lerobot_stats": "feltcli.lerobot.stats",
    "feltcli.lerobot_store": "feltcli.lerobot.store",
    "feltcli.lerobot_export": "feltcli.lerobot.export",
    "feltcli.readers": "feltcli.lerobot.readers",
    "feltcli.encoder": "feltcli.model.encoder",
    "feltcli.generator": "feltcli.model.generator",
    "feltcli.losses": "feltcli.model.losses",
    "feltcli.checkpoint": "feltcli.model.checkpoint",
    "feltcli.inference": "feltcli.model.inference",
    "feltcli.train": "feltcli.train.loop",
    "feltcli.train_config": "feltcli.train.config",
    "feltcli.training_data": "feltcli.train.data",
    "feltcli.validation": "feltcli.train.validation",
    "feltcli.augment": "feltcli.augment.run",
    "feltcli.augment_zarr": "feltcli.augment.zarr_target",
    "feltcli.augment_lerobot": "feltcli.augment.lerobot_target",
    "feltcli.metrics": "feltcli.eval.metrics",
    "feltcli.report": "feltcli.eval.report",
    "feltcli.lpips": "feltcli.eval.lpips",
    "feltcli.baselines": "feltcli.eval.baselines",
}
MOVED_IN_0_3: dict[str, str] = {
    "feltcli.view.content": "feltcli.eval.content",
    "feltcli.view.select": "feltcli.store.select",
    "feltcli.view.outputs": "feltcli.view.writers",
    "feltcli.train.signals": "feltcli.base.stop_signals",
}
MOVED: dict[str, str] = {**MOVED_IN_0_2, **MOVED_IN_0_3}
"""Every old module path and the module that now holds its code."""


def _warn(old: str, new: str) -> None:
    moved_in, gone_in = ("0.3", "0.4") if old in MOVED_IN_0_3 else ("0.2", "0.3")
    warnings.warn(
        f"{old} moved to {new} in feltcli {moved_in}; the old path goes away in {gone_in}",
        DeprecationWarning,
        stacklevel=3,
    )


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        _warn(spec.name, self.new)
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        """The new module is already executed."""


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """Resolves an old module path (:data:`MOVED`) to the module that now holds its code."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None or new.startswith(fullname + "."):  # a package of that name exists now
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` once per process."""
    if not any(isinstance(finder, MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())


def package_getattr(package: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` for a package that took an old module's name: old names still resolve."""
    old_home = MOVED[package]

    def __getattr__(name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        module = importlib.import_module(old_home)
        try:
            value = getattr(module, name)
        except AttributeError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        _warn(f"{package}.{name}", f"{old_home}.{name}")
        setattr(sys.modules[package], name, value)  # warn once: `from P import N` looks N up twice
        return value

    return __getattr__
