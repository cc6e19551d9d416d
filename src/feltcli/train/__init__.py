"""`felt train`: the resumable training loop (``loop``), its configuration and presets (``config``),
the training data (``data``) and validation (``validation``)."""

from feltcli.base.moved_modules import package_getattr

__getattr__ = package_getattr(__name__)  # feltcli 0.1's `feltcli.train` module names, deprecated
