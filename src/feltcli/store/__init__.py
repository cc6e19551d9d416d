"""The replay-buffer store (Diffusion Policy / UMI layout, Zarr format 2) and everything that writes it:
the ``ReplayBuffer`` itself, chunk files, codecs, keys written by several processes, merging stores,
and ``felt inspect``."""
