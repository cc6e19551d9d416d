"""Where a key's array is in a store: ``data/<key>``, else the one being added in
``feltcli_staging/<key>``; the arrays of a store opened only for reading are looked up once.

Another process may move a staged key into ``data/`` (and drop the staging group with its last key)
at any moment; every lookup here expects that.
"""

from __future__ import annotations

from pathlib import Path

import zarr

from feltcli.base.errors import StoreError
from feltcli.store import key_staging
from feltcli.store.key_staging import KeyState, is_complete
from feltcli.store.layout import STAGING_GROUP


class KeyArrays:
    """The arrays of one store's keys, as :class:`~feltcli.store.replay_buffer.ReplayBuffer` reads them.

    ``read_only``: nothing changes the store while it is open, so each complete key's array (and the
    list of keys) is opened once and kept.
    """

    def __init__(self, root: zarr.Group, path: Path, *, read_only: bool):
        self.root = root
        self.path = path  # for errors
        self.read_only = read_only
        self._data_group: zarr.Group | None = None
        self._read_arrays: dict[str, zarr.Array] = {}  # read-only stores: each key's array, opened once
        self._read_keys: list[str] | None = None  # and their list

    def data(self) -> zarr.Group:
        if self._data_group is None:  # opening a group reads its metadata: done once
            try:
                self._data_group = self.root["data"]
            except KeyError:
                raise StoreError("not a replay buffer: it has no data group", path=self.path) from None
        return self._data_group

    def array_keys(self) -> list[str]:
        """The keys in ``data/``, complete or not (0.1.0 left partly written keys there)."""
        if self.read_only and self._read_keys is not None:
            return list(self._read_keys)
        keys = sorted(self.data().array_keys())  # lists the group: a metadata read per array
        if self.read_only:
            self._read_keys = keys
        return list(keys)

    def staging(self) -> zarr.Group | None:
        # Another process may move the last staged key into data/ (and drop the group) at any time.
        try:
            return self.root[STAGING_GROUP]
        except KeyError:
            return None

    def ensure_staging(self) -> zarr.Group:
        staging = self.staging()
        return staging if staging is not None else self.root.require_group(STAGING_GROUP)

    def staged_keys(self) -> list[str]:
        staging = self.staging()
        try:
            return [] if staging is None else sorted(k for k in staging.array_keys() if not k.startswith("."))
        except FileNotFoundError:  # the group went while it was listed
            return []

    def staged_array(self, key: str) -> zarr.Array | None:
        try:
            return self.root[f"{STAGING_GROUP}/{key}"]
        except KeyError:
            return None

    def episode_key_arrays(self) -> dict[str, zarr.Array]:
        """The arrays written with the episodes (keys added later carry the key state attribute)."""
        data = self.data()
        arrays = {key: data[key] for key in self.array_keys()}
        return {key: arr for key, arr in arrays.items() if not key_staging.is_added(arr.attrs)}

    def array(self, key: str) -> zarr.Array:
        """The key's array: the one in ``data/``, else the one being added.

        Looked up twice when needed: a key that another process moves from ``feltcli_staging/``
        into ``data/`` between the two lookups is found in ``data/`` the second time.
        """
        if key in self._read_arrays:
            return self._read_arrays[key]
        for _ in range(2):
            try:
                arr = self.data()[key]
            except KeyError:
                pass
            else:
                if self.read_only and is_complete(arr.attrs):
                    self._read_arrays[key] = arr  # a complete key of a store only read: it stays as it is
                return arr
            staged = self.staged_array(key)
            if staged is not None:
                return staged
        raise StoreError(f"has no key {key!r}", path=self.path, hint=f"keys: {', '.join(self.array_keys())}")

    def key_state(self, key: str, n_steps: int) -> KeyState:
        """How far the key is written: a key being added (staged) first, else the one in ``data/``."""
        staged = self.staged_array(key)
        arr = self.array(key) if staged is None else staged
        return key_staging.key_state(arr.attrs, n_steps)

    def readable(self, key: str, n_steps: int) -> zarr.Array:
        """The array of a complete key in ``data/``; a key still being added is refused."""
        if key in self._read_arrays:
            return self._read_arrays[key]
        data = self.data()
        if key in data.array_keys() and is_complete(data[key].attrs):
            arr = data[key]
            if self.read_only:  # nothing here changes it: no need to look it up again
                self._read_arrays[key] = arr
            return arr
        state = self.key_state(key, n_steps)  # raises for an unknown key
        raise StoreError(
            f"key {key!r} is only partly written ({state.rows_done}/{n_steps} rows)",
            path=self.path,
            hint="re-run the command that writes it with --resume",
        )


__all__ = ["KeyArrays"]
