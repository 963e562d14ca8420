"""Writing frames: the chunks of a frame (any process) and the commit of its record (the writer).

A frame is written in two steps so that several processes can write the
frames of one store at once (``igavox voxelize --dask``):

1. :func:`write_chunks` validates and casts the frame, writes its chunks and
   returns its *record* (stats, timings, chunk keys and digests, the spec's
   digest).  It touches no
   metadata and needs no lock: any process may call it on a store opened
   with ``mode="chunks"``, each on its own frames.
2. :func:`commit` checks that the chunks each record names are on disk with
   the digests it holds, puts the records into the frame list and writes the
   group metadata once.  Only the holder of the writer lock does this, so records
   are merged by one process without a race.

A frame whose chunks are written but whose record is never committed (the
writer was killed in between) stays "not done" and is written again by the
next run.  :meth:`VoxelStore.write_frame` is the two steps in one process.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import Any, Mapping

import numpy as np

from ..errors import IgavoxError
from . import fsio
from .cast import cast_with_stats
from .create import io_errors as _io
from .digests import array_dir, chunk_digests, differing, spec_digest
from .integrity import check_record
from .pyramid import level_path, n_levels_of, pyramid, split_level
from .spec import LABELS_PATH, FieldSpec, _jsonable

__all__ = ["cast_field", "refuse_added", "refuse_cast", "remove_chunks", "stored_chunks",
           "write_chunks", "commit"]


def cast_field(store, loc: str, f: FieldSpec, values) -> tuple[np.ndarray, dict[str, Any]]:
    """The stored array of a field and its min, max (of the stored values) and count.

    Min and max are taken on the float32 source in the same pass as the cast,
    which is the same: rounding to ``dtype`` is monotonic.
    """
    v = np.asarray(values)
    want = store.spec.grid.array_shape
    if v.shape != want or v.dtype.kind not in "fiu":
        raise IgavoxError(f"{loc}: field {f.name!r} is {v.dtype} {v.shape}, expected "
                          f"numbers of shape {want}")
    if v.dtype == np.float32:
        out, st = cast_with_stats(v, f.dtype)
    else:  # other inputs: NumPy casts directly (no double rounding through float32)
        with np.errstate(over="ignore", invalid="ignore"):
            out = v.astype(f.dtype)
        st = cast_with_stats(out.astype(np.float32), "float32")[1]
        if st["inf"] and not (v.dtype.kind == "f" and np.isinf(v).any()):
            st["inf"], st["overflow"] = False, True
            st["min"], st["max"] = float(np.nanmin(v)), float(np.nanmax(v))
    refuse_cast(loc, f, st)
    if not st["count"]:
        return out, {"min": None, "max": None, "inside_voxels": 0}
    lo, hi = np.array([st["min"], st["max"]], np.float32).astype(f.dtype)
    return out, {"min": float(lo), "max": float(hi), "inside_voxels": st["count"]}


def refuse_cast(loc: str, f: FieldSpec, st: Mapping[str, Any]) -> None:
    """Raise for a field whose cast (statistics ``st`` of :func:`cast_with_stats`) met
    an inf or overflowed the stored dtype."""
    if st["inf"]:
        raise IgavoxError(f"{loc}: field {f.name!r} contains inf")
    if st["overflow"]:
        raise IgavoxError(f"{loc}: field {f.name!r} overflows {f.dtype} (|value| up to "
                          f"{max(abs(st['min']), abs(st['max'])):.4g}); use float32 or "
                          "other units")


def _validate(store, i, loc, labels, fields, xi, flags):
    """Checked and cast arrays of one frame: labels, ``{name: (array, stats)}``, xi, flags."""
    s = store.spec
    shape = s.grid.array_shape
    lab = np.asarray(labels)
    if lab.shape != shape or lab.dtype.kind not in "iu":
        raise IgavoxError(f"{loc}: labels are {lab.dtype} {lab.shape}, expected integers "
                          f"of shape {shape}")
    top = np.iinfo(s.labels_dtype).max
    if lab.size and lab.dtype != s.labels_dtype and (lab.min() < 0 or lab.max() > top):
        raise IgavoxError(f"{loc}: labels outside 0..{top} ({s.labels_dtype})")
    names = [f.name for f in s.fields]
    if set(fields) != set(names):
        raise IgavoxError(f"{loc}: got fields {sorted(fields)}, the store has {names}")
    cast = {f.name: cast_field(store, loc, f, fields[f.name]) for f in s.fields}
    x = fl = None
    if s.store_xi:
        x = None if xi is None else np.asarray(xi)
        if x is None or x.shape != shape + (3,) or x.dtype.kind != "f":
            got = "none" if x is None else f"{x.dtype} {x.shape}"
            raise IgavoxError(f"{loc}: xi is {got}, expected float {shape + (3,)}")
        x = x.astype(np.float32, copy=False)
    elif xi is not None:
        raise IgavoxError(f"{loc}: the store keeps no xi (created without store_xi)")
    if s.store_flags:
        fl = None if flags is None else np.asarray(flags)
        if fl is None or fl.shape != shape or fl.dtype != np.uint8:
            got = "none" if fl is None else f"{fl.dtype} {fl.shape}"
            raise IgavoxError(f"{loc}: flags are {got}, expected uint8 {shape}")
    elif flags is not None:
        raise IgavoxError(f"{loc}: the store keeps no flags (created without them)")
    return lab, cast, x, fl


def refuse_added(store, i, loc) -> None:
    m = store._meta
    if (m.get("added_fields") or m.get("adding")) and m["frames"][i] is not None:
        # a frame marked not done by `igavox check --repair` may be rewritten: its
        # added fields lost their values there and `fields add` recomputes them
        raise IgavoxError(f"{loc}: fields were added to this store; done frames can no "
                          "longer be rewritten")


def write_chunks(store, i: int, labels, fields: Mapping[str, Any], *, xi=None, flags=None,
                 timings: Mapping[str, float] | None = None,
                 stats: Mapping[str, Any] | None = None, before_write=None) -> dict:
    """See :meth:`igavox.store.VoxelStore.write_frame_chunks`; returns the frame record.

    ``before_write()`` is called after validation, before the first chunk is
    written (``write_frame`` marks a done frame not done there).
    """
    t_start = time.perf_counter()
    i = store._index(i)
    loc, s = f"{store.path}: frame {i}", store.spec
    lab, cast, x, fl = _validate(store, i, loc, labels, fields, xi, flags)
    refuse_added(store, i, loc)
    values = {n: c[0] for n, c in cast.items()}
    record = {"stats": {n: c[1] for n, c in cast.items()},
              "timings": {str(k): float(t) for k, t in (timings or {}).items()},
              "frame": _jsonable(dict(stats or {}), f"{loc}: the frame stats"),
              # the top label: the label image lists a colour for each label (display)
              "labels_max": int(lab.max()) if lab.size else 0}
    if before_write is not None:
        before_write()
    empty = {n: c[1]["inside_voxels"] == 0 for n, c in cast.items()}
    # labels are non-zero wherever a field has a value
    labels_empty = all(empty.values()) and not lab.any()
    with _io(loc):
        t_levels = time.perf_counter()
        lab = lab.astype(s.labels_dtype, copy=False)
        levels = {LABELS_PATH: (lab, labels_empty)}
        levels.update({f"fields/{n}": (v, empty[n]) for n, v in values.items()})
        # the coarser levels of each, computed before any write so that a bad input
        # raises before the frame's chunks change
        coarse = {n: pyramid(a, n_levels_of(s), labels=n == LABELS_PATH)
                  for n, (a, _) in levels.items()}
        if n_levels_of(s) > 1:     # (part of store_write)
            record["timings"]["store_levels"] = time.perf_counter() - t_levels
        parts = []                   # (array path, its frame, all fill): the frame's arrays
        for n, (a, e) in levels.items():
            parts.append((n, a, e))
            parts += [(level_path(n, lev), c, e) for lev, c in enumerate(coarse[n], start=1)]
        if s.store_xi:
            parts.append(("xi", x, labels_empty))
        if s.store_flags:
            parts.append(("flags", fl, not fl.any()))
        # an array all fill in this frame stores no chunk: its old chunks, if any, are
        # removed rather than the frame handed to zarr, whose scan of it for the fill
        # value takes 0.3-0.9 s for a 256R frame of flags (a nearest-mode run's)
        writes = [(store._array(n), a) for n, a, e in parts if not e]
        for n, _, e in parts:
            if e:
                remove_chunks(store, n, i)
        if fsio.is_url(store.path):  # a request each: all at once (the order is free:
            from .remote import write_all       # the record commits them together)
            write_all(writes, i)
        else:
            for arr, v in writes:
                # the frame as a whole chunk (1, Z, Y, X): zarr then encodes it as is,
                # not a copy into a new chunk buffer first
                arr[i:i + 1] = v[None]
        record["chunks"], record["digests"] = stored_chunks(store, i, values)
    record["spec_digest"] = spec_digest(store._meta["spec"])
    record["timings"].setdefault("store_write", time.perf_counter() - t_start)
    return record


def stored_chunks(store, i: int, fields) -> tuple[dict, dict]:
    """``(chunks, digests)`` of frame ``i``'s record: the keys of the files stored for
    each array (the labels, the ``fields`` named, their levels, xi, flags) and the digest
    of each, from the bytes as they landed, read back (from the page cache): `igavox
    check` tells a sound chunk of another frame from this frame's by them."""
    names = [n for n in store._paths() if not split_level(n)[0].startswith("fields/")
             or split_level(n)[0][7:] in fields]
    if fsio.is_url(store.path):       # a request each: all arrays at once
        from .remote import listed_digests
        return listed_digests(store, i, names)
    chunks = {n: store.chunk_keys(n, i) for n in names}
    return chunks, {n: chunk_digests(array_dir(store.path, n), keys)
                    for n, keys in chunks.items()}


def remove_chunks(store, name: str, i: int) -> None:
    """Remove the files stored for frame ``i`` of array ``name`` (an all-fill frame has none)."""
    top = array_dir(store.path, name)
    for k in store.chunk_keys(name, i):
        path = fsio.join(top, *k.split("/"))
        if fsio.is_url(path):
            fsio.remove(path)
        else:
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)


def commit(store, records: Mapping[int, dict], fresh: bool = False) -> None:
    """See :meth:`igavox.store.VoxelStore.commit_frames`.

    ``fresh``: the records were made by this process, under its lock, from the
    chunks as read back after their writes; on object storage they are not
    fetched a second time (locally they are hashed again, from the page cache).
    """
    store._need_writable()
    names = {f.name for f in store.spec.fields}
    want = spec_digest(store._meta["spec"])
    checked = {}
    for i, rec in records.items():
        i = store._index(i)
        loc = f"{store.path}: frame {i}"
        if rec is None:
            raise IgavoxError(f"{loc}: no record to commit")
        check_record(store.path, i, rec)
        if set(rec["stats"]) != names:
            raise IgavoxError(f"{loc}: the record has fields {sorted(rec['stats'])}, the "
                              f"store has {sorted(names)}")
        refuse_added(store, i, loc)
        # a record is committed only over chunks that are really there, as written
        # (by another process, possibly on another machine, into the same folder)
        if rec.get("spec_digest", want) != want:
            raise IgavoxError(f"{loc}: the record was written for a store of another spec")
        digests = rec.get("digests") or {}
        remote = fsio.is_url(store.path)      # (there: one GET a chunk tells both)
        for name, keys in rec.get("chunks", {}).items():
            if remote and fresh:
                continue
            top = array_dir(store.path, name)
            bad = differing(top, digests.get(name) or {})
            gone = {k for k, d in bad if d is None}
            for k in keys:
                if k in gone if remote else not os.path.isfile(os.path.join(top, *k.split("/"))):
                    raise IgavoxError(f"{loc}: chunk {k} of array '{name}' named by the "
                                      "record is not in the store (written elsewhere?)")
            if bad:
                raise IgavoxError(f"{loc}: chunk {bad[0][0]} of array '{name}' is not the "
                                  "one the record names (rewritten since?)")
        checked[i] = rec
    for i, rec in checked.items():
        store._meta["frames"][i] = rec
    if checked:
        store._save()
