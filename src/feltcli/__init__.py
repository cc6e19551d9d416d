"""feltcli: the `felt` tool for the FELT visuo-tactile pipeline (sync, train, augment, metrics).

``import feltcli`` imports nothing heavy, so that ``felt --help`` starts at once; the names below
(and ``__version__``) are imported on first use:

- ``feltcli.ReplayBuffer`` (:mod:`feltcli.replay_buffer`, zarr) also registers the image codecs
  (JPEG-XL via imagecodecs) with numcodecs;
- ``feltcli.TactileGenerator`` (the online prediction API, :mod:`feltcli.inference`) imports torch.

Installing feltcli also declares the JPEG-XL codec as a ``numcodecs.codecs`` entry point, so every
store the tool writes opens with plain zarr in that environment, whether or not feltcli is imported.
"""

from typing import Any

__all__ = ["ReplayBuffer", "TactileGenerator", "__version__"]


def __getattr__(name: str) -> Any:
    if name == "__version__":  # importlib.metadata alone takes ~30 ms: only `felt --version` pays it
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("feltcli")
        except PackageNotFoundError:  # running from a source tree without installation
            value = "0.0.0+source"
        globals()["__version__"] = value
        return value
    if name == "ReplayBuffer":
        from feltcli.replay_buffer import ReplayBuffer  # registers the codecs

        return ReplayBuffer
    if name == "TactileGenerator":
        from feltcli.inference import TactileGenerator

        return TactileGenerator
    raise AttributeError(f"module 'feltcli' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
