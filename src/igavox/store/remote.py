"""Creating and replacing a store on object storage, where there is no rename.

A local store is built beside its target and renamed into place
(:mod:`.create`).  On object storage the skeleton (every group's and
array's ``zarr.json``, the records node) is built in memory by the same
code, then uploaded under the writer lock (:mod:`.remote_lock`) with the
root ``zarr.json`` *last*: a store exists for readers exactly when its root
``zarr.json`` does, and by then everything it names is there.  A creation
killed earlier leaves objects without a root ``zarr.json`` but with the
records node or the lock object (``igavox/...``): :func:`state` calls that
``"partial"``, and the next writer builds the store again over it; anything
else without a root ``zarr.json`` is foreign and never touched.

Replacing a store (``--overwrite`` with other settings) removes its root
``zarr.json`` first (the store is then partial, not a mix of two runs),
then its other objects but the lock, then uploads the new skeleton, root
last.
"""

from __future__ import annotations

import zarr

from ..errors import IgavoxError
from . import fsio
from .lock import lock_for
from .spec import StoreSpec

__all__ = ["state", "build_remote", "clear"]

_OWN = "igavox/"          # the records node and the lock (igavox.store.document)


def state(path: str) -> str:
    """``"store"`` (a root ``zarr.json``), ``"absent"`` (no object), ``"partial"`` (an
    igavox creation or replacement that stopped) or ``"foreign"``."""
    if fsio.exists(fsio.join(path, "zarr.json")):
        return "store"
    found = fsio.find(path)
    if not found:
        return "absent"
    return "partial" if any(f.startswith(_OWN) for f in found) else "foreign"


def clear(path: str, *, keep_lock: bool = True) -> None:
    """Remove the store's objects, the root ``zarr.json`` first (``keep_lock``: all but
    the lock object)."""
    fsio.remove(fsio.join(path, "zarr.json"))
    rest = [f for f in fsio.find(path) if not (keep_lock and f.startswith(_OWN + "lock"))]
    if rest:
        fs, p = fsio.filesystem(path)
        try:
            fs.rm([f"{p.rstrip('/')}/{f}" for f in rest])
        except FileNotFoundError:
            pass
        except Exception as exc:  # noqa: BLE001 - one line, whatever the backend raises
            raise fsio.remote_errors(path, "remove the old store's objects", exc) from None


def _skeleton_bytes(spec: StoreSpec) -> dict[str, bytes]:
    from .create import skeleton_into
    mem: dict = {}
    skeleton_into(zarr.storage.MemoryStore(store_dict=mem), spec)
    return {k: v.to_bytes() for k, v in mem.items()}


def build_remote(path: str, spec: StoreSpec, *, lock=None):
    """Build the store of ``spec`` at the URL ``path``; returns its writer lock, held.

    ``lock``: the lock the caller already holds (replacing a store, or a
    partial one); else it is taken here and ``path`` must hold no store.

    Raises
    ------
    StoreAppeared
        Another writer created the store meanwhile.
    IgavoxError
        ``path`` is read only (HTTP), another writer holds the lock, or the
        objects cannot be written (no such bucket, no permission, ...).
    """
    from .create import StoreAppeared
    if fsio.read_only_protocol(path):
        raise IgavoxError(f"{path}: {fsio.protocol(path)}:// stores are read only; write "
                          "to object storage (s3://, gs://, ...) or a local path")
    own = lock is None
    if own:
        lock = lock_for(path).acquire(name=path)
    try:
        now = state(path)
        if own and now == "store":
            raise StoreAppeared(path)
        if now == "foreign":
            raise IgavoxError(f"{path}: holds objects that are not an igavox store; use a "
                              "new path (igavox replaces only its own stores)")
        objects = _skeleton_bytes(spec)
        if now != "absent":
            clear(path)
        root = objects.pop("zarr.json")
        fs, p = fsio.filesystem(path)
        try:
            fs.pipe({f"{p.rstrip('/')}/{k}": v for k, v in objects.items()})
        except Exception as exc:  # noqa: BLE001 - one line, whatever the backend raises
            raise fsio.remote_errors(path, "create the store", exc) from None
        fsio.write_bytes(fsio.join(path, "zarr.json"), root)     # the store exists now
    except BaseException:
        if own:
            lock.release()
        raise
    return lock
