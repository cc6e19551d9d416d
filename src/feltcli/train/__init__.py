"""`felt train`: the resumable training loop (``loop``), its configuration and presets (``config``),
the training data (``data``, ``image_augment``, ``feature_cache``), validation (``validation``), the
run folder and resume (``run_folder``, ``resume``), several ranks (``ddp``), and the command's core
(``launch``)."""

from feltcli.base.moved_modules import package_getattr

__getattr__ = package_getattr(__name__)  # feltcli 0.1's `feltcli.train` module names, deprecated
