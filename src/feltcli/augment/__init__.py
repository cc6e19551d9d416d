"""`felt augment`: generated tactile images or latents written into a dataset (``run``), with one
source/target implementation per format (``zarr_target``, ``lerobot_target``)."""

from feltcli.base.moved_modules import package_getattr

__getattr__ = package_getattr(__name__)  # feltcli 0.1's `feltcli.augment` module names, deprecated
