"""feltcli: the `felt` tool for the FELT visuo-tactile pipeline (sync, train, augment, metrics).

Importing :mod:`feltcli` registers the image codecs (JPEG-XL via imagecodecs) with numcodecs, so
every store the tool writes opens in a plain Python session after ``import feltcli``.

``feltcli.TactileGenerator`` (the online prediction API, :mod:`feltcli.inference`) is imported on
first use, so that the CLI and store readers do not pay for importing torch.
"""

from importlib.metadata import PackageNotFoundError, version
from typing import Any

try:
    __version__ = version("feltcli")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"

from feltcli.replay_buffer import ReplayBuffer  # noqa: E402  (registers codecs)

__all__ = ["ReplayBuffer", "TactileGenerator", "__version__"]


def __getattr__(name: str) -> Any:
    if name == "TactileGenerator":
        from feltcli.inference import TactileGenerator

        return TactileGenerator
    raise AttributeError(f"module 'feltcli' has no attribute {name!r}")
