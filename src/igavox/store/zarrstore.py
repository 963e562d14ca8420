"""The Zarr v3 voxel store: creation, resuming, frames, added fields (see docs/store.md)."""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import zarr

from ..errors import IgavoxError
from . import document as _doc, fsio, frames as _frames
from .create import StoreAppeared, io_errors as _io
from .digests import array_dir as _array_dir, differing as _differing
from .integrity import StoreDamagedError, damaged as _damaged, malformed as _malformed
from .lock import StoreLock
from .remote_lock import lock_for
from .pyramid import level_path, level_shape, n_levels_of
from .records import meta_problems as _meta_problems, totals as _totals
from .spec import ATTR_KEY, LABELS_PATH, LAYOUT_VERSION, FieldSpec, StoreSpec, _ranges

__all__ = ["VoxelStore", "StoreDamagedError"]


# ----------------------------------------------------------------- store
class VoxelStore:
    """An open voxel store; get one with :meth:`open` or :meth:`create_or_resume`.

    A writable store holds the store's exclusive writer lock (``igavox/lock``
    in the store) until :meth:`close` or the end of the process; readers
    take no lock.  Use it as a context manager to release the lock early.
    """

    def __init__(self, path: str, group, meta: dict[str, Any], writable: bool):
        self.path, self._group, self._meta, self._writable = path, group, meta, writable
        self.spec = StoreSpec.from_dict(meta["spec"])
        self._arrays: dict[str, Any] = {}
        self._lock: StoreLock | None = None
        self._chunk_writer = False      # mode "chunks": writes chunks, never metadata
        #: how :meth:`create_or_resume` got it: "created", "resumed", "replaced", or
        #: "kept" (``overwrite`` asked for, but the settings are the same: resumed)
        self.how = "opened"

    # -- opening
    @classmethod
    def open(cls, path, *, mode: str = "r", wait: bool | float = False,
             _lock: StoreLock | None = None) -> "VoxelStore":
        """Open an existing store, ``mode`` ``"r"`` (read only), ``"r+"`` or ``"chunks"``.

        Parameters
        ----------
        path : str or path-like
        mode : {"r", "r+", "chunks"}
            ``"r+"`` takes the store's writer lock first.  ``"chunks"`` takes
            no lock and allows only :meth:`write_frame_chunks` (a worker of a
            run whose driver holds the lock and commits the records).
        wait : bool or float
            With ``"r+"``: wait for another writer to finish (``True``, or
            seconds) instead of failing at once.

        Raises
        ------
        IgavoxError
            ``path`` is missing, not a Zarr v3 group, not an igavox store, of a
            newer layout, its arrays or frame records do not match its spec, or
            (``"r+"``) another process holds the writer lock.
        """
        path = fsio.normalize(path)
        if mode not in ("r", "r+", "chunks"):
            raise IgavoxError(f"{path}: mode must be 'r', 'r+' or 'chunks', not {mode!r}")
        if fsio.is_url(path):
            fsio.check_store_url(path, writing=mode != "r")
        elif not os.path.isdir(path):
            raise IgavoxError(f"{path}: no such voxel store" if not os.path.exists(path)
                              else f"{path}: is a file, not a voxel store (a directory)")
        lock = _lock
        if mode == "r+" and lock is None:
            cls.open(path)            # an igavox store? (no lock file in foreign folders)
            lock = lock_for(path).acquire(wait=wait, name=path)
        try:
            store = cls._open_locked(path, mode)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
        store._lock = lock
        return store

    @classmethod
    def _open_locked(cls, path: str, mode: str) -> "VoxelStore":
        try:
            group = zarr.open_group(fsio.zarr_store(path, read_only=mode == "r"),
                                    mode="r" if mode == "r" else "r+", zarr_format=3)
            attrs = group.attrs.asdict()
        except IgavoxError:
            raise
        except Exception as exc:   # zarr raises many kinds for a foreign directory
            raise IgavoxError(f"{path}: not a Zarr v3 group ({type(exc).__name__}: "
                              f"{exc})") from None
        meta = attrs.get(ATTR_KEY)
        if not isinstance(meta, dict) or "spec" not in meta:
            raise IgavoxError(f"{path}: a Zarr group but not an igavox voxel store "
                              f"(no '{ATTR_KEY}' attribute)")
        version = meta.get("layout_version")
        if type(version) is not int or not 1 <= version <= LAYOUT_VERSION:
            raise IgavoxError(f"{path}: store layout version {version!r} is not supported "
                              f"(this igavox reads 1 to {LAYOUT_VERSION})")
        if _doc.split_layout(meta):        # the records in their own node
            meta = _doc.merge(meta, _doc.read_records(path))
        try:
            store = cls(path, group, meta, mode == "r+")
        except IgavoxError as exc:
            raise IgavoxError(f"{path}: {exc}") from None
        store._chunk_writer = mode == "chunks"
        store._check()
        if store._writable and _doc.split_layout(meta) and store._derived_stale():
            store._save()     # a writer killed between the records and the root: catch up
        return store

    def _derived_stale(self) -> bool:
        """Whether the root's stamp or display metadata lag behind the records."""
        d = _doc.derived(self._meta, self.spec)
        labels = _doc.label_image_group(self._group)
        label_image = d["label_image"] if labels is None else labels.attrs.get("ome")
        return (self._meta.get("records") != d["records"] or label_image != d["label_image"]
                or self._group.attrs.get("ome") != d["ome"])

    def close(self) -> None:
        """Release the writer lock (the store can no longer be written)."""
        self._writable = False
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "VoxelStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def layout_version(self) -> int:
        return int(self._meta["layout_version"])

    def _paths(self, adding: bool = False) -> dict[str, tuple[tuple[int, ...], str]]:
        """Array path -> (shape, dtype) of every array of the store (levels included)."""
        s, shape = self.spec, (self.spec.n_frames, *self.spec.grid.array_shape)
        out = {}
        for lev in range(n_levels_of(s)):
            ls = (s.n_frames, *level_shape(s.grid.array_shape, lev))
            out[level_path(LABELS_PATH, lev)] = (ls, s.labels_dtype)
            out.update({level_path(f"fields/{f.name}", lev): (ls, f.dtype)
                        for f in self.fields + (self._adding() if adding else ())})
        if s.store_xi:
            out["xi"] = (shape + (3,), "float32")
        if s.store_flags:
            out["flags"] = (shape, "uint8")
        return out

    def _check(self) -> None:
        for key in ("added_fields", "adding"):       # stores written before fields add
            self._meta.setdefault(key, [])
        bad = _meta_problems(self._meta, self.n_frames)
        if bad:
            raise _malformed(self.path, *bad[0])
        try:
            self.fields, self._adding()
        except (IgavoxError, KeyError, TypeError, ValueError) as exc:
            raise IgavoxError(f"{self.path}: a field spec in '{ATTR_KEY}' is malformed "
                              f"({exc})") from None
        for name, (shape, dtype) in self._paths(adding=True).items():
            try:
                a = self._array(name)
            except IgavoxError:
                raise IgavoxError(f"{self.path}: array '{name}' is missing") from None
            if a.shape != shape or a.dtype != np.dtype(dtype):
                raise IgavoxError(f"{self.path}: array '{name}' is {a.dtype} {a.shape}, "
                                  f"expected {dtype} {shape}")

    @classmethod
    def create_or_resume(cls, path, spec: StoreSpec, *, overwrite: bool = False,
                         wait: bool | float = False) -> "VoxelStore":
        """Create a store, or reopen one with the same spec to resume writing.

        Parameters
        ----------
        path : str or path-like
        spec : StoreSpec
        overwrite : bool
            Replace an existing igavox store whose spec differs (never any
            other directory).  A store with the same spec is resumed, not
            replaced (``store.how == "kept"``).
        wait : bool or float
            Wait for another writer of the store to finish instead of failing.

        Raises
        ------
        IgavoxError
            ``path`` holds a store with a different spec (the message names
            what differs), something that is not an igavox store, or a store
            another process is writing.
        """
        path = fsio.normalize(path).rstrip("/") or "/"
        for _ in range(3):           # another writer may create it while we build ours
            try:
                return _backend(path).create_or_resume(cls, path, spec, overwrite, wait)
            except StoreAppeared:
                continue
        raise IgavoxError(f"{path}: appeared and vanished while being created; try again")

    @staticmethod
    def discard(path: str) -> None:
        """Remove the store at ``path`` that this process created and closed."""
        _backend(path).discard(path)

    # -- state
    @property
    def n_frames(self) -> int:
        return self.spec.n_frames

    @property
    def fields(self) -> tuple[FieldSpec, ...]:
        """Complete fields: the voxelized ones, then those added later."""
        return self.spec.fields + tuple(FieldSpec.from_dict(d)
                                        for d in self._meta.get("added_fields", []))

    def _adding(self) -> tuple[FieldSpec, ...]:
        return tuple(FieldSpec.from_dict(d) for d in self._meta.get("adding", []))

    @property
    def complete(self) -> bool:
        return bool(self._meta.get("complete"))

    @property
    def field_stats(self) -> dict[str, dict[str, Any]]:
        """Per field ``min``, ``max``, ``units``, ``dtype``, ``inside_voxels`` (done frames).

        Summed from the frame records, the truth the stored totals are made of: a
        hand edit of the totals does not change what readers draw (``igavox check``
        names it).
        """
        stats, _ = _totals(self._meta["frames"], self.fields + self._adding())
        return {k: v for k, v in stats.items() if k in self._meta["field_stats"]}

    @property
    def timings(self) -> dict[str, float]:
        """Seconds per phase, summed over done frames."""
        return dict(self._meta["timings"])

    @property
    def attrs(self) -> dict[str, Any]:
        """A copy of the store's ``igavox`` metadata: the root's attribute and (layout 3)
        the records node's (``frames``, ``field_stats``, ...), merged."""
        return json.loads(json.dumps(self._meta))

    def done_frames(self) -> np.ndarray:
        """``(T,)`` bool: frames whose data are completely written."""
        return np.array([r is not None for r in self._meta["frames"]], dtype=bool)

    def frame_identity(self, i: int) -> str | None:
        """What frame ``i`` holds, as a digest of its record (``None``: not done).

        The record lists the frame's chunks, their checksums and statistics;
        its timings are left out, so a frame rewritten with the same content
        keeps its identity and one rewritten with other content changes it.
        Caches of decoded frames (the viewer's, an export's resume key) use it.
        """
        rec = self._meta["frames"][self._index(i)]
        if rec is None:
            return None
        body = {k: v for k, v in rec.items() if k != "timings"}
        return hashlib.sha256(json.dumps(body, sort_keys=True, default=str)
                              .encode()).hexdigest()[:32]

    def pending(self) -> list[int]:
        """Indices of the frames still to write, in order."""
        return [i for i, r in enumerate(self._meta["frames"]) if r is None]

    def _array(self, name: str, empty: bool = False):
        """An array of the group; ``empty=False`` when the data is known not all fill.

        Zarr scans every chunk for the fill value before writing it (60-100 ms
        per 256R labels frame).  The frame statistics already tell whether a
        frame is empty: non-empty frames skip the scan, empty ones go through
        it, so that they store no chunk (and remove a stale one).
        """
        key = (name, empty)
        if key not in self._arrays:
            with _io(self.path, f"open array '{name}'"):
                a = self._group[name]
                self._arrays[key] = a if empty else a.with_config({"write_empty_chunks": True})
        return self._arrays[key]

    def _index(self, i) -> int:
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IgavoxError(f"{self.path}: frame {i} out of range ({self.n_frames} frames)")
        return i

    def _need_writable(self) -> None:
        if not self._writable:
            raise IgavoxError(f"{self.path}: opened read-only")

    def _save(self) -> None:
        """Recompute the totals and write the metadata: the one commit point."""
        m = self._meta
        stats, timings = _totals(m["frames"], self.fields + self._adding())
        m["field_stats"], m["timings"] = stats, timings
        m["complete"] = bool(m.get("complete")) and all(r is not None for r in m["frames"])
        if self._lock is not None and hasattr(self._lock, "verify"):
            self._lock.verify()     # object storage: still ours (not taken over as stale)
        with _io(self.path, "update the store's attributes"):
            _doc.save(self.path, self._group, m, self.spec)

    def _cast(self, loc: str, f: FieldSpec, values) -> tuple[np.ndarray, dict]:
        """The stored array of a field and its stats (see :func:`.frames.cast_field`)."""
        return _frames.cast_field(self, loc, f, values)

    # -- frames
    def write_frame(self, i: int, labels, fields: Mapping[str, Any], *, xi=None, flags=None,
                    timings: Mapping[str, float] | None = None,
                    stats: Mapping[str, Any] | None = None) -> float:
        """Write stored frame ``i`` (an index into ``spec.frame_indices``).

        Parameters
        ----------
        i : int
        labels : (Z, Y, X) int
            Patch index + 1, 0 outside.
        fields : dict of str to (Z, Y, X) float
            Exactly the spec's fields, NaN outside.
        xi : (Z, Y, X, 3) float, optional
            Required when ``spec.store_xi``, refused otherwise.
        flags : (Z, Y, X) uint8, optional
            The inversion status per voxel; required with ``xi``.
        timings : dict of str to float, optional
            Seconds per phase for this frame.
        stats : dict, optional
            Any JSON diagnostics of this frame (kept in its record).

        Returns
        -------
        float
            The ``store_write`` seconds recorded.

        Notes
        -----
        :meth:`write_frame_chunks` then :meth:`commit_frames`: the chunks are
        written first; the frame is then marked done in the single metadata
        write that also updates the totals; its record lists the chunk keys
        written.  A done frame is marked not done before it is overwritten.
        ``timings["store_write"]`` defaults to the seconds this call took
        before that final write (validation, cast, compression, chunk writes).
        """
        self._need_writable()
        i = self._index(i)

        def unmark():
            if self._meta["frames"][i] is not None:
                self._meta["frames"][i] = None
                self._save()

        record = _frames.write_chunks(self, i, labels, fields, xi=xi, flags=flags,
                                      timings=timings, stats=stats, before_write=unmark)
        _frames.commit(self, {i: record}, fresh=True)
        return float(record["timings"]["store_write"])

    def write_frame_chunks(self, i: int, labels, fields: Mapping[str, Any], *, xi=None,
                           flags=None, timings: Mapping[str, float] | None = None,
                           stats: Mapping[str, Any] | None = None) -> dict:
        """Write the chunks of a frame that is not done, without marking it done.

        For several processes writing one store (``igavox voxelize --dask``):
        each opens it with ``mode="chunks"`` (no lock) and writes its own
        frames; the one process holding the writer lock commits the returned
        records with :meth:`commit_frames`.  Same parameters and checks as
        :meth:`write_frame`.

        Returns
        -------
        dict
            The frame record (JSON): ``stats``, ``timings`` (``store_write``
            included), ``frame`` (the diagnostics), ``chunks`` (keys written),
            ``digests`` (of each chunk file), ``spec_digest`` (of the spec).

        Raises
        ------
        IgavoxError
            Bad arrays (as :meth:`write_frame`), a read-only store, or a frame
            that is done (``write_frame`` rewrites done frames; it holds the
            lock that marking one not done needs).
        """
        if not (self._writable or self._chunk_writer):
            self._need_writable()
        i = self._index(i)
        if self._meta["frames"][i] is not None:
            raise IgavoxError(f"{self.path}: frame {i} is done; only the writer (write_frame) "
                              "rewrites a done frame")
        return _frames.write_chunks(self, i, labels, fields, xi=xi, flags=flags,
                                    timings=timings, stats=stats)

    def commit_frames(self, records: Mapping[int, dict]) -> None:
        """Mark frames done with the records :meth:`write_frame_chunks` returned.

        One metadata write for all of ``records`` (stored frame index ->
        record); needs the writer lock (``mode="r+"``).  Each record is
        checked (its fields, its spec, and that its chunks are in the store
        with the digests it holds) before any is committed.

        Raises
        ------
        IgavoxError
            A read-only store, a malformed record, one written for another
            spec, or one naming a chunk that is not in the store or not with
            the digest it holds (rewritten since).
        """
        _frames.commit(self, records)

    def chunk_keys(self, name: str, i: int) -> list[str]:
        """Keys (``c/<i>/...``) of the files stored for frame ``i`` of array ``name``."""
        if fsio.is_url(self.path):
            return [f"c/{int(i)}/{k}" for k in fsio.find(f"{self.path}/{name}/c/{int(i)}")]
        top = os.path.join(self.path, *name.split("/"))
        base = os.path.join(top, "c", str(int(i)))
        if os.path.isfile(base):               # a 1-d key (not used by this layout)
            return [f"c/{i}"]
        out = []
        for d, _, files in os.walk(base):
            out.extend(os.path.relpath(os.path.join(d, f), top).replace(os.sep, "/")
                       for f in files if not f.endswith(".partial"))
        return sorted(out)

    def _read(self, name: str, i: int, digests: bool = True):
        """Frame ``i`` of array ``name``, its recorded chunks checked (missing, checksum, digest).

        The digests cost a second read of the chunk files (from the page cache)
        and their sha256: about 12 % of the read (docs/store.md, Integrity).
        """
        rec = self._meta["frames"][i]
        keys = (rec or {}).get("chunks", {}).get(name)
        if fsio.is_url(self.path):      # one GET a chunk: checked and decoded from its bytes
            from .remote import read_array_frame
            return read_array_frame(self.path, self._array(name), name, i, keys or (),
                                    (rec or {}).get("digests", {}).get(name) or {}, digests)
        top = _array_dir(self.path, name)
        for k in keys or ():
            if not os.path.isfile(os.path.join(top, *k.split("/"))):
                raise _damaged(self.path, name, i, f"chunk {k} is missing")
        try:
            values = self._array(name)[i]
        except ValueError as exc:
            if "checksum" in str(exc):
                raise _damaged(self.path, name, i, "a chunk fails its crc32c checksum "
                               "(corrupted on disk)") from None
            raise _damaged(self.path, name, i, f"a chunk cannot be decoded ({exc})") from None
        except (OSError, RuntimeError, TypeError) as exc:
            raise _damaged(self.path, name, i, f"a chunk cannot be read "
                           f"({type(exc).__name__}: {exc})") from None
        bad = _differing(top, (rec or {}).get("digests", {}).get(name) or {}) if digests else ()
        if bad:
            raise _damaged(self.path, name, i, f"chunk {bad[0][0]} is not the one written "
                           "for this frame (its digest differs from the frame record's: "
                           "another frame's chunk copied over it?)")
        return values

    def read_block(self, name: str, i: int, lo, hi) -> np.ndarray:
        """Voxels ``lo .. hi - 1`` (per axis, z y x) of written frame ``i`` of array ``name``.

        Zarr reads only the chunks (of a sharded frame, the inner chunks) the
        block touches; their crc32c checksums are checked, the frame record's
        whole-file digests are not (they would read every chunk of the frame).

        Returns
        -------
        (hi - lo) per axis, the array's dtype
        """
        i = self._index(i)
        if self._meta["frames"][i] is None:
            raise IgavoxError(f"{self.path}: frame {i}: not written yet")
        sl = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
        try:
            return self._array(name)[(i,) + sl]
        except ValueError as exc:
            raise _damaged(self.path, name, i, f"a chunk cannot be decoded ({exc})") from None
        except (OSError, RuntimeError, TypeError) as exc:
            raise _damaged(self.path, name, i, f"a chunk cannot be read "
                           f"({type(exc).__name__}: {exc})") from None

    def read_frame(self, i: int, *, fields: Sequence[str] | None = None,
                   xi: bool | None = None) -> dict[str, Any]:
        """Read a written frame.

        Parameters
        ----------
        i : int
        fields : sequence of str, optional
            Fields to read (default: every complete field).
        xi : bool, optional
            Read ``xi`` and ``flags`` (default: when stored).

        Returns
        -------
        dict
            ``labels``, ``fields`` (name -> array), ``xi`` and ``flags`` (arrays or None),
            ``time``, ``frame_index`` (the model frame).
        """
        i = self._index(i)
        loc = f"{self.path}: frame {i}"
        if self._meta["frames"][i] is None:
            raise IgavoxError(f"{loc}: not written yet (run the same command again to "
                              "resume)")
        have = [f.name for f in self.fields]
        names = have if fields is None else list(fields)
        for n in names:
            if n not in have:
                raise IgavoxError(f"{loc}: no field {n!r}; the store has {have}")
        if xi and not self.spec.store_xi:
            raise IgavoxError(f"{loc}: the store keeps no xi (voxelized without store_xi)")
        with_xi = self.spec.store_xi and xi is not False
        out = {"labels": self._read(LABELS_PATH, i),
               "fields": {n: self._read(f"fields/{n}", i) for n in names},
               "xi": self._read("xi", i) if with_xi else None,
               "flags": (self._read("flags", i) if self.spec.store_flags and xi is not False
                         else None)}
        out.update(time=self.spec.times[i], frame_index=self.spec.frame_indices[i])
        return out

    def frame_nbytes(self, i: int) -> dict[str, int]:
        """Bytes on disk of frame ``i`` per array path (0: nothing stored, all fill)."""
        i, out = self._index(i), {}
        if fsio.is_url(self.path):      # the record's files: listing may be impossible (HTTP)
            from .remote import frame_nbytes
            return frame_nbytes(self.path, self._meta["frames"][i], self._paths())
        for name in self._paths():
            top = os.path.join(self.path, name, "c", str(i))    # chunk keys c/<t>/...
            out[name] = sum(os.path.getsize(os.path.join(d, f))
                            for d, _, files in os.walk(top) for f in files)
        return out

    def finalize(self) -> None:
        """Mark the store complete once every frame is written.

        Raises
        ------
        IgavoxError
            Frames are still pending (named in the message).
        """
        self._need_writable()
        pend = self.pending()
        if pend:
            raise IgavoxError(f"{self.path}: frames {_ranges(pend)} are not written yet "
                              "(run the same command again to resume)")
        self._meta["complete"] = True
        self._save()

    def add_field(self, spec: FieldSpec, values: Callable[[int, dict], Any], *,
                  overwrite: bool = False) -> bool:
        """Add a field frame by frame (``igavox fields add``); resumable and idempotent.

        Parameters
        ----------
        spec : FieldSpec
        values : callable
            ``values(i, frame)`` returns the ``(Z, Y, X)`` values (NaN outside)
            of stored frame ``i``; ``frame`` is :meth:`read_frame` without
            fields (``labels``, ``xi``, ``time``, ``frame_index``).
        overwrite : bool
            Replace a field added earlier (never one voxelized with the store).

        Returns
        -------
        bool
            ``False`` when the same field (same spec) was already added and
            ``overwrite`` is not set: nothing was to do.

        Raises
        ------
        IgavoxError
            Frames are still pending, the name is taken (by a voxelized field,
            or an added one with other settings), or values are bad.
        """
        from .new_field import add_field
        return add_field(self, spec, values, overwrite=overwrite)

    def __repr__(self) -> str:
        done = int(self.done_frames().sum())
        return (f"VoxelStore({self.path!r}, {done}/{self.n_frames} frames, grid "
                f"{self.spec.grid.shape}, fields {[f.name for f in self.fields]})")


def _backend(path: str):
    """The module that creates and removes stores at ``path`` (object storage has no
    rename: see :mod:`.remote`)."""
    if fsio.is_url(path):
        from . import remote as backend
    else:
        from . import local as backend
    return backend
