"""Creating, resuming or replacing a store at a local path (a directory).

The counterpart of :mod:`igavox.store.remote` (object storage, which has no
rename): here a new store is built under a temporary name and renamed into
place (:func:`~igavox.store.create.build_store`), so a store is complete or
absent whatever stops its creation.
"""

from __future__ import annotations

import os
import shutil

from ..errors import IgavoxError
from .create import build_store, remove_stale, reopen_own
from .spec import StoreSpec, _join

__all__ = ["create_or_resume", "discard"]


def create_or_resume(cls, path: str, spec: StoreSpec, overwrite: bool, wait):
    """:meth:`VoxelStore.create_or_resume` (``cls``) for the local ``path``: the store
    created, resumed or (``overwrite``, other settings) replaced, opened ``"r+"``."""
    remove_stale(path)
    if os.path.isdir(path) and not os.listdir(path):
        os.rmdir(path)
    if not os.path.lexists(path):
        store = cls.open(path, mode="r+", _lock=build_store(path, spec, replace=False))
        store.how = "created"
        return store
    store = reopen_own(cls, path, wait)
    try:
        diffs = store.spec.differences(spec)
        if diffs and not overwrite:
            raise IgavoxError(f"{path}: exists with {_join(diffs)}; use a new "
                              "path or --overwrite")
        if not diffs:
            for d, _, files in os.walk(path):   # zarr's temporaries of a killed write
                for f in files:
                    if f.endswith(".partial"):
                        os.remove(os.path.join(d, f))
            store.how = "kept" if overwrite else "resumed"
            return store
        new_lock = build_store(path, spec, replace=True)
    finally:
        if store.how not in ("kept", "resumed"):
            store.close()     # the old store (now swapped out) or a refusal
    store = cls.open(path, mode="r+", _lock=new_lock)
    store.how = "replaced"
    return store


def discard(path: str) -> None:
    """Remove the store at ``path`` that this process created (and closed): renamed
    aside first, in one step, so a removal cut short (a second Ctrl-C) leaves no part
    of a store at ``path``, only a ``path.old-<pid>`` that the next run on ``path``
    removes."""
    old = f"{path}.old-{os.getpid()}"
    shutil.rmtree(old, ignore_errors=True)
    try:
        os.rename(path, old)
    except FileNotFoundError:
        return
    except OSError:           # cannot rename here (e.g. a read-only parent): in place
        old = path
    shutil.rmtree(old, ignore_errors=True)
