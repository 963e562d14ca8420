"""Writing a frame slab by slab: its regions first, its record (the commit) after the last.

A frame too large to hold whole is computed in slabs of rows along one
array axis (:mod:`igavox.voxelize.slabs`).  :class:`SlabWriter` writes each
slab's region of every level-0 array and of every coarser level, and commits
the frame's record once, after the last slab: the commit rule of
:mod:`.frames` holds (a frame killed between two slabs has no record, so it
is not done, and the next run writes it again from its first slab).

A slab starts at a multiple of ``2**(levels - 1)`` rows (:func:`slab_unit`),
so each coarser level's region is computed from the slab alone: the
pyramid's 2x2x2 blocks (:mod:`.pyramid`) never straddle two slabs, and a
block cut by the grid's odd end is cut the same way.  A slab that is also a
whole number of the level-0 chunks along the axis writes whole chunks; zarr
reads back and rewrites only the chunks (and shards) that a slab covers in
part.  The stored chunks end up with the bytes the whole frame's write gives
(the codecs are deterministic, and an array with no value in the whole frame
stores no chunk, as there), so the record, its digests and ``igavox check``
are those of an unslabbed run.
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping

import numpy as np

from ..errors import IgavoxError
from .cast import cast_with_stats
from .create import io_errors as _io
from .digests import spec_digest
from .frames import commit, refuse_added, refuse_cast, remove_chunks, stored_chunks
from .layout import codec_args
from .pyramid import level_path, n_levels_of, pyramid, split_level
from .spec import LABELS_PATH, _jsonable

__all__ = ["SlabWriter", "slab_unit"]


def slab_unit(spec, axis: int) -> tuple[int, bool]:
    """Rows a slab along array ``axis`` (of ``(Z, Y, X)``) is a multiple of, and whether
    that is also a whole number of every level-0 array's chunks along it.

    ``2**(levels - 1)`` at least (the pyramid's blocks); the least common multiple
    with the chunk sizes when it is below the axis' length, else (a frame of one
    chunk along the axis) the pyramid's alone, with chunks rewritten in part.
    """
    shape = spec.grid.array_shape
    n = shape[axis]
    unit = 1 << (n_levels_of(spec) - 1)
    dtypes = [spec.labels_dtype] + [f.dtype for f in spec.fields]
    if spec.store_flags:
        dtypes.append("uint8")
    chunked = unit
    for dt in dtypes:
        args = codec_args((spec.n_frames, *shape), str(np.dtype(dt)), spec.shards, spec.chunks)
        chunked = math.lcm(chunked, int(args["chunks"][1 + axis]))
    if spec.store_xi:
        args = codec_args((spec.n_frames, *shape, 3), "float32", spec.shards, spec.chunks)
        chunked = math.lcm(chunked, int(args["chunks"][1 + axis]))
    if chunked < n:
        return chunked, True
    return unit, unit >= n


def _region(axis: int, lo: int, hi: int, ndim: int = 3) -> tuple:
    sel = [slice(None)] * ndim
    sel[axis] = slice(lo, hi)
    return tuple(sel)


class SlabWriter:
    """Write stored frame ``i`` of ``store`` slab by slab; :meth:`commit` marks it done.

    Parameters
    ----------
    store : VoxelStore
        Opened for writing (the writer lock).
    i : int
        Stored frame index.
    axis : int
        The array axis (of ``(Z, Y, X)``) the slabs cut.

    Notes
    -----
    Slabs come in order and cover the axis; each starts at a multiple of
    :func:`slab_unit`'s rows.  A done frame is marked not done before its
    first slab is written.
    """

    def __init__(self, store, i: int, axis: int):
        store._need_writable()
        self.store, self.i, self.axis = store, store._index(i), int(axis)
        s = store.spec
        self._loc = f"{store.path}: frame {self.i}"
        self._levels = n_levels_of(s)
        self._unit = 1 << (self._levels - 1)
        self._next = 0
        self._seconds = 0.0
        self._levels_seconds = 0.0
        self._stats = {f.name: [math.inf, -math.inf, 0] for f in s.fields}
        self._labels_max = 0
        self._filled = {LABELS_PATH: False, "flags": False}
        refuse_added(store, self.i, self._loc)
        if store._meta["frames"][self.i] is not None:
            store._meta["frames"][self.i] = None
            store._save()

    def _slab_shape(self, r0: int, r1: int) -> tuple[int, ...]:
        shape = list(self.store.spec.grid.array_shape)
        shape[self.axis] = r1 - r0
        return tuple(shape)

    def write(self, r0: int, r1: int, labels, fields: Mapping[str, Any], *, xi=None,
              flags=None) -> None:
        """Write rows ``r0:r1`` (along the axis) of the frame's arrays.

        Parameters
        ----------
        r0, r1 : int
        labels : uint16/uint32 slab ; fields : name -> float32 slab ; xi, flags
            Shapes: the frame's with the axis cut to ``r1 - r0`` (``xi``: ``(..., 3)``).
        """
        t0 = time.perf_counter()
        s, loc = self.store.spec, self._loc
        n = s.grid.array_shape[self.axis]
        if r0 != self._next or not r0 < r1 <= n or (r0 % self._unit) or (
                r1 < n and r1 % self._unit):
            raise IgavoxError(f"{loc}: slab rows {r0}:{r1} out of order or not multiples of "
                              f"{self._unit} (next row {self._next} of {n})")
        shape = self._slab_shape(r0, r1)
        lab = np.asarray(labels)
        if lab.shape != shape or lab.dtype.kind not in "iu":
            raise IgavoxError(f"{loc}: slab labels are {lab.dtype} {lab.shape}, expected "
                              f"integers of shape {shape}")
        names = [f.name for f in s.fields]
        if set(fields) != set(names):
            raise IgavoxError(f"{loc}: got fields {sorted(fields)}, the store has {names}")
        values = {}
        for f in s.fields:
            v = np.asarray(fields[f.name])
            if v.shape != shape or v.dtype != np.float32:
                raise IgavoxError(f"{loc}: slab of field {f.name!r} is {v.dtype} {v.shape}, "
                                  f"expected float32 {shape}")
            out, st = cast_with_stats(v, f.dtype)
            refuse_cast(loc, f, st)
            acc = self._stats[f.name]
            acc[0], acc[1], acc[2] = min(acc[0], st["min"]), max(acc[1], st["max"]), \
                acc[2] + st["count"]
            values[f"fields/{f.name}"] = out
        if s.store_xi:
            if xi is None or np.shape(xi) != shape + (3,):
                raise IgavoxError(f"{loc}: slab xi missing or not of shape {shape + (3,)}")
        if s.store_flags and (flags is None or np.shape(flags) != shape):
            raise IgavoxError(f"{loc}: slab flags missing or not of shape {shape}")
        lab = lab.astype(s.labels_dtype, copy=False)
        if lab.size:
            self._labels_max = max(self._labels_max, int(lab.max()))
        self._filled[LABELS_PATH] |= bool(lab.any())
        arrays = {LABELS_PATH: lab, **values}
        store, i, ax = self.store, self.i, self.axis
        with _io(loc):
            tl = time.perf_counter()
            coarse = {n_: pyramid(a, self._levels, labels=n_ == LABELS_PATH)
                      for n_, a in arrays.items()}
            self._levels_seconds += time.perf_counter() - tl if self._levels > 1 else 0.0
            for name, a in arrays.items():
                # every chunk written (as for a frame with values); an array without any
                # value in the whole frame has its chunks removed at the commit
                store._array(name)[(i,) + _region(ax, r0, r1)] = a
                for lev, c in enumerate(coarse[name], start=1):
                    lo = r0 >> lev
                    sel = (i,) + _region(ax, lo, lo + c.shape[ax])
                    store._array(level_path(name, lev))[sel] = c
            if s.store_xi:
                store._array("xi")[(i,) + _region(ax, r0, r1, 4)] = np.asarray(xi, np.float32)
            if s.store_flags:
                fl = np.asarray(flags, np.uint8)
                self._filled["flags"] |= bool(fl.any())
                store._array("flags")[(i,) + _region(ax, r0, r1)] = fl
        self._next = r1
        self._seconds += time.perf_counter() - t0

    def commit(self, *, timings: Mapping[str, float] | None = None,
               stats: Mapping[str, Any] | None = None) -> float:
        """Commit the frame after its last slab; returns the ``store_write`` seconds
        recorded (the slabs' writes and this commit)."""
        t0 = time.perf_counter()
        store, s, i, loc = self.store, self.store.spec, self.i, self._loc
        if self._next != s.grid.array_shape[self.axis]:
            raise IgavoxError(f"{loc}: only rows 0:{self._next} of "
                              f"{s.grid.array_shape[self.axis]} are written")
        field_stats = {}
        for f in s.fields:
            lo, hi, count = self._stats[f.name]
            if not count:
                field_stats[f.name] = {"min": None, "max": None, "inside_voxels": 0}
            else:
                lo, hi = np.array([lo, hi], np.float32).astype(f.dtype)
                field_stats[f.name] = {"min": float(lo), "max": float(hi),
                                       "inside_voxels": count}
        labels_empty = (all(st["inside_voxels"] == 0 for st in field_stats.values())
                        and not self._filled[LABELS_PATH])
        empty = {LABELS_PATH: labels_empty, "flags": not self._filled["flags"],
                 "xi": labels_empty}
        empty.update({f"fields/{n}": st["inside_voxels"] == 0 for n, st in field_stats.items()})
        record = {"stats": field_stats,
                  "timings": {str(k): float(t) for k, t in (timings or {}).items()},
                  "frame": _jsonable(dict(stats or {}), f"{loc}: the frame stats"),
                  "labels_max": self._labels_max}
        if self._levels > 1:
            record["timings"]["store_levels"] = self._levels_seconds
        fnames = {f.name for f in s.fields}
        with _io(loc):
            # an array with no value in the whole frame stores no chunk, as a whole
            # frame's write (the slabs may have written fill chunks of it)
            for n in store._paths():
                if empty.get(split_level(n)[0]):
                    remove_chunks(store, n, i)
            record["chunks"], record["digests"] = stored_chunks(store, i, fnames)
        record["spec_digest"] = spec_digest(store._meta["spec"])
        record["timings"].setdefault("store_write",
                                     self._seconds + time.perf_counter() - t0)
        commit(store, {i: record}, fresh=True)
        return float(record["timings"]["store_write"])
