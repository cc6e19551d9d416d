"""`felt sync`: raw demonstrations into a synchronized replay buffer.

``timeline`` (the time alignment of one episode, pure numpy), ``episode`` (one episode from raw
files to blocks of rows), ``dataset`` (a whole raw folder: writer thread, worker processes,
resume, the report), ``sharding`` and ``sharded`` (torchrun ranks and ``--shard I/N``).
"""

from feltcli.base.moved_modules import package_getattr

__getattr__ = package_getattr(__name__)  # feltcli 0.1's `feltcli.sync` module names, deprecated
