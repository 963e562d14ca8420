"""A store at a URL: creating and replacing it where there is no rename, reading and
listing its frames' chunks with as few requests as a network wants.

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

A frame's chunks are fetched once each, checked and decoded from the same
bytes (:func:`read_array_frame`); after a frame is written its arrays are
listed and read back in parallel (:func:`listed_digests`).
"""

from __future__ import annotations

import zarr

from ..errors import IgavoxError
from . import fsio
from .create import reopen_own
from .remote_lock import lock_for
from .spec import StoreSpec, _join

__all__ = ["state", "build_remote", "clear", "create_or_resume", "read_array_frame",
           "frame_nbytes", "listed_digests", "write_all", "discard"]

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


def discard(path: str) -> None:
    """Remove the store at ``path`` that this process created and closed: the root
    ``zarr.json`` first, so a removal cut short leaves a partial store of igavox's,
    which the next run replaces."""
    clear(path, keep_lock=False)


def _skeleton_bytes(spec: StoreSpec) -> dict[str, bytes]:
    from .create import skeleton_into
    mem: dict = {}
    skeleton_into(zarr.storage.MemoryStore(store_dict=mem), spec)
    return {k: v.to_bytes() for k, v in mem.items()}


def _refuse_read_only(path: str) -> None:
    if fsio.read_only_protocol(path):
        raise IgavoxError(f"{path}: {fsio.protocol(path)}:// stores are read only; write "
                          "to object storage (s3://, gs://, ...) or a local path")


def _refuse_foreign(path: str) -> None:
    raise IgavoxError(f"{path}: holds objects that are not an igavox store; use a new path "
                      "(igavox replaces only its own stores)")


def create_or_resume(cls, path: str, spec: StoreSpec, overwrite: bool, wait):
    """:meth:`VoxelStore.create_or_resume` (``cls``) for the URL ``path``: the store
    created, resumed or (``overwrite``, other settings) replaced, opened ``"r+"``."""
    _refuse_read_only(path)
    now = state(path)
    if now == "foreign":
        _refuse_foreign(path)
    if now in ("absent", "partial"):
        lock = build_remote(path, spec, wait=wait)
        try:
            store = cls.open(path, mode="r+", _lock=lock)
        except BaseException:
            lock.release()
            raise
        store.how = "created"
        return store
    store = reopen_own(cls, path, wait)
    diffs = store.spec.differences(spec)
    if not diffs:
        store.how = "kept" if overwrite else "resumed"
        return store
    lock, store._lock = store._lock, None      # the same lock object holds the new one
    store.close()
    try:
        if not overwrite:
            raise IgavoxError(f"{path}: exists with {_join(diffs)}; use a new path or "
                              "--overwrite")
        build_remote(path, spec, lock=lock)
        store = cls.open(path, mode="r+", _lock=lock)
    except BaseException:
        lock.release()
        raise
    store.how = "replaced"
    return store


def build_remote(path: str, spec: StoreSpec, *, lock=None, wait=False):
    """Build the store of ``spec`` at the URL ``path``; returns its writer lock, held.

    ``lock``: the lock the caller already holds (replacing a store); else it
    is taken here (``wait`` as in :meth:`.RemoteLock.acquire`) and ``path``
    must hold no store (a partial one is built again).

    Raises
    ------
    StoreAppeared
        Another writer created the store meanwhile.
    IgavoxError
        ``path`` is read only (HTTP), another writer holds the lock, or the
        objects cannot be written (no such bucket, no permission, ...).
    """
    from .create import StoreAppeared
    _refuse_read_only(path)
    own = lock is None
    if own:
        lock = lock_for(path).acquire(wait=wait, name=path)
    try:
        now = state(path)
        if own and now == "store":
            raise StoreAppeared(path)
        if now == "foreign":
            _refuse_foreign(path)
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


def read_array_frame(path: str, array, name: str, i: int, keys, want: dict, digests: bool):
    """Frame ``i`` of ``array`` (array path ``name``) of the store at URL ``path``: each
    chunk its record names fetched once, decoded and (``digests``) checked against the
    record's digest ``want[key]`` from the same bytes.

    Raises
    ------
    StoreDamagedError
        A chunk is missing, fails its checksum, cannot be decoded, or is not
        the one written for this frame (the messages of a local store).
    """
    import hashlib
    from zarr.core.buffer import default_buffer_prototype
    from .digests import DIGEST_CHARS
    from .integrity import damaged
    proto = default_buffer_prototype()
    objects = dict(array.metadata.to_buffer_dict(proto))
    got = {}
    for k in keys:
        try:
            data = fsio.read_bytes(fsio.join(path, name, k))
        except FileNotFoundError:
            raise damaged(path, name, i, f"chunk {k} is missing") from None
        objects[k] = proto.buffer.from_bytes(data)
        got[k] = hashlib.sha256(data).hexdigest()[:DIGEST_CHARS]
    try:
        values = zarr.open_array(zarr.storage.MemoryStore(store_dict=objects), mode="r")[i]
    except ValueError as exc:
        if "checksum" in str(exc):
            raise damaged(path, name, i, "a chunk fails its crc32c checksum (corrupted on "
                          "disk)") from None
        raise damaged(path, name, i, f"a chunk cannot be decoded ({exc})") from None
    except (OSError, RuntimeError, TypeError) as exc:
        raise damaged(path, name, i, f"a chunk cannot be read ({type(exc).__name__}: "
                      f"{exc})") from None
    bad = [k for k, d in sorted(want.items()) if got.get(k) != d] if digests else []
    if bad:
        raise damaged(path, name, i, f"chunk {bad[0]} is not the one written for this frame "
                      "(its digest differs from the frame record's: another frame's chunk "
                      "copied over it?)")
    return values


def frame_nbytes(path: str, record: dict | None, names) -> dict[str, int]:
    """Bytes stored per array path ``names`` of the frame of ``record`` (the files it
    names: an HTTP store cannot be listed)."""
    keys = (record or {}).get("chunks", {})
    return {n: sum(fsio.size(fsio.join(path, n, k)) for k in keys.get(n, ())) for n in names}


def listed_digests(store, i: int, names) -> tuple[dict, dict]:
    """``(chunk keys, their digests)`` by array path ``names`` of frame ``i`` of
    ``store`` (at a URL) as it is stored now: listed and read back in parallel, one
    request each, which over a network is most of a frame's write time otherwise."""
    from concurrent.futures import ThreadPoolExecutor
    from .digests import array_dir, chunk_digests

    def one(name):
        keys = store.chunk_keys(name, i)
        return keys, chunk_digests(array_dir(store.path, name), keys)
    with ThreadPoolExecutor(min(8, max(1, len(names)))) as pool:
        done = dict(zip(names, pool.map(one, names)))
    return {n: k for n, (k, _) in done.items()}, {n: d for n, (_, d) in done.items()}


def write_all(writes, i: int) -> None:
    """``array[i] = values`` for each ``(array, values)`` of ``writes``, in parallel
    (each is a PUT over the network); the first error is raised once all are done."""
    from concurrent.futures import ThreadPoolExecutor

    def one(job):
        job[0][i] = job[1]
    with ThreadPoolExecutor(min(8, max(1, len(writes)))) as pool:
        for _ in pool.map(one, writes):
            pass
