"""The store as the viewer follows it on disk: one metadata version at a time.

A store may change under a running viewer: ``igavox voxelize`` still writing
it (frames added, the global ranges growing), a frame rewritten, or
``igavox voxelize --overwrite`` replacing the whole folder with a new grid
(built beside it and renamed into place).  :class:`Follower` notices such a
change by the stat of the folder and of its root ``zarr.json`` (the commit
point of every metadata write: zarr replaces the file, so its inode changes
too), re-opens the store and numbers the new :class:`Version`.  Everything
one request answers comes from one version, and a payload read from a version
that changed meanwhile is read again (:class:`Stale`), so that metadata and
payloads never mix.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time

from ..errors import IgavoxError
from ..store import VoxelStore, fsio

__all__ = ["Follower", "Version", "StoreGone", "Stale", "RECHECK"]

#: seconds after which the metadata's bytes are compared even when its stat is
#: unchanged: file times are coarse (a few ms) and inode numbers are reused, so two
#: quick writes of the same size can leave the stat as it was
RECHECK = 1.0


class StoreGone(IgavoxError):
    """The store was deleted, is being replaced, or cannot be read any more (HTTP 503)."""


class Stale(IgavoxError):
    """The store changed while a payload was read from it (read again; HTTP 503 if
    it keeps changing)."""


class Version:
    """One metadata version of the store.

    Attributes
    ----------
    store : VoxelStore
        Opened at this version; its metadata does not change.
    generation : int
        1 for the version the viewer started with, one more for each change seen.
    key : tuple
        The stat of the folder and of its ``zarr.json`` when it was opened.
    layout : str
        A digest of the store's spec (grid, frames, fields) and of the folder's
        inode: payloads of versions with the same ``layout`` and the same frame
        identity are the same bytes.
    """

    __slots__ = ("store", "generation", "key", "layout", "digest", "_ids", "memo")

    def __init__(self, store: VoxelStore, generation: int, key: tuple, digest: str):
        self.store, self.generation, self.key, self.digest = store, generation, key, digest
        spec = json.dumps(store.spec.to_dict(), sort_keys=True, default=str)
        self.layout = hashlib.sha256(f"{key[:2]}{spec}".encode()).hexdigest()[:16]
        self._ids: dict[int, str | None] = {}
        #: what is computed once per version (the metadata's JSON, the label maximum)
        self.memo: dict = {}

    def identity(self, i: int) -> str | None:
        """Frame ``i``'s identity (:meth:`VoxelStore.frame_identity`), None when not done."""
        if i not in self._ids:
            self._ids[i] = self.store.frame_identity(i)
        return self._ids[i]


def _digest(path: str) -> str | None:
    try:
        return hashlib.sha256(fsio.read_bytes(path)).hexdigest()
    except (OSError, IgavoxError):
        return None


class Follower:
    """The current :class:`Version` of the store at ``root`` (thread safe).

    Parameters
    ----------
    root : str
        The store's real path.
    name : str
        The store's name in messages.

    Raises
    ------
    IgavoxError
        The store cannot be opened now (the messages of :meth:`VoxelStore.open`).
    """

    def __init__(self, root: str, name: str):
        self.root, self.name = root, name
        self._meta = fsio.join(root, "zarr.json")
        self._remote = fsio.is_url(root)
        self._lock = threading.Lock()
        self._generation = 0
        self._failed: tuple | None = None      # (key, message) of the last failed open
        self._current: Version | None = None
        self._checked = 0.0
        self._current = self._open(self._key_or_none(), first=True)

    def _key(self) -> tuple:
        if self._remote:      # no stat on object storage: the root zarr.json's bytes
            digest = _digest(self._meta)
            if digest is None:
                raise FileNotFoundError(2, "no zarr.json there", self._meta)
            return (self.root, "", digest)     # key[:2] stays: see Version.layout
        d, m = os.stat(self.root), os.stat(self._meta)
        return (d.st_dev, d.st_ino, m.st_ino, m.st_size, m.st_mtime_ns, m.st_ctime_ns)

    def _key_or_none(self) -> tuple | None:
        try:
            return self._key()
        except OSError:
            return None

    def _open(self, key, first: bool = False) -> Version:
        digest = _digest(self._meta)
        try:
            store = VoxelStore.open(self.root)
        except IgavoxError as exc:
            if first:
                raise
            msg = f"{self.name}: the store can no longer be read ({exc})"
            self._failed, self._current = (key, msg), None
            raise StoreGone(msg) from None
        self._generation += 1
        self._failed, self._checked = None, time.monotonic()
        return Version(store, self._generation, key, digest)

    def current(self) -> Version:
        """The version on disk now: the last one while the folder and its metadata
        are unchanged, else the store opened again.

        Raises
        ------
        StoreGone
            The folder or its metadata is missing, or the store cannot be opened
            (the same message until either changes on disk).
        """
        try:
            key = self._key()
        except OSError as exc:
            raise StoreGone(f"{self.name}: the store is gone ({exc.strerror}: deleted, or "
                            "being replaced); the viewer serves it again once it is back"
                            ) from None
        with self._lock:
            v = self._current
            if v is not None and v.key == key:
                now = time.monotonic()
                if now - self._checked < RECHECK:
                    return v
                self._checked = now
                if _digest(self._meta) == v.digest:
                    return v
            elif self._failed is not None and self._failed[0] == key:
                raise StoreGone(self._failed[1])
            self._current = self._open(key)
            return self._current

    def check(self, v: Version) -> None:
        """Raise :class:`Stale` when the store on disk is no longer at version ``v``."""
        if self._key_or_none() != v.key:
            raise Stale(f"{self.name}: the store changed while it was read; try again")
