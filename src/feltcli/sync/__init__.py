"""`felt sync`: raw demonstrations into a synchronized replay buffer.

``timeline`` (the time alignment of one episode, pure numpy), ``episode`` (one episode from raw
files to blocks of rows), ``dataset`` (a whole raw folder) run ``in_process`` (writer thread) or by
``workers`` (worker processes, ``spill``) through ``store_writer``, into the store ``output`` picks
(new, resumed, replaced), told in ``report``; ``sharding`` and ``sharded`` (torchrun ranks and
``--shard I/N``).
"""

from feltcli.base.moved_modules import package_getattr

__getattr__ = package_getattr(__name__)  # feltcli 0.1's `feltcli.sync` module names, deprecated
