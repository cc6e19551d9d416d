"""feltcli: the `felt` tool for the FELT visuo-tactile pipeline (sync, train, augment, metrics).

The code is laid out as one package per pipeline stage (docs/layout.md): ``base`` under everything,
then ``frames`` and ``raw`` (reading recordings), ``store`` and ``lerobot`` (the two on-disk formats),
``sync``, ``model``, ``eval``, ``train``, ``augment``, and ``cli`` over all.

``import feltcli`` imports nothing heavy, so that ``felt --help`` starts at once; the names below
(and ``__version__``) are imported on first use:

- ``feltcli.ReplayBuffer`` (:mod:`feltcli.store.replay_buffer`, zarr) also registers the image
  codecs (JPEG-XL via imagecodecs) with numcodecs;
- ``feltcli.TactileGenerator`` (the online prediction API, :mod:`feltcli.model.inference`) imports torch.

Installing feltcli also declares the JPEG-XL codec as a ``numcodecs.codecs`` entry point, so every
store the tool writes opens with plain zarr in that environment, whether or not feltcli is imported.
The module paths of feltcli 0.1 and 0.2 (``feltcli.replay_buffer``, ``feltcli.view.content`` …) still
import, with a deprecation warning (:mod:`feltcli.base.moved_modules`).
"""

from typing import Any

from feltcli.base import moved_modules

__all__ = ["ReplayBuffer", "TactileGenerator", "__version__"]

moved_modules.install()


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from feltcli.base import version

        return version.__version__
    if name == "ReplayBuffer":
        from feltcli.store.replay_buffer import ReplayBuffer  # registers the codecs

        return ReplayBuffer
    if name == "TactileGenerator":
        from feltcli.model.inference import TactileGenerator

        return TactileGenerator
    raise AttributeError(f"module 'feltcli' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
