"""feltcli: the `felt` tool for the FELT visuo-tactile pipeline (sync, train, augment, metrics).

Importing :mod:`feltcli` registers the image codecs (JPEG-XL via imagecodecs) with numcodecs, so
every store the tool writes opens in a plain Python session after ``import feltcli``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("feltcli")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"

from feltcli.replay_buffer import ReplayBuffer  # noqa: E402  (registers codecs)

__all__ = ["ReplayBuffer", "__version__"]
