"""What the viewer reads from a voxel store: metadata, quantized frames, occupancy.

Shared by the HTTP server (:mod:`.server`) and the Jupyter widget
(:mod:`.widget`), so both give the browser the same bytes.  Everything is
read only inside the store: the store's real path is fixed once, every array
and file is checked to resolve inside it (symlinks leaving it are refused),
and names come only from the store's own list of fields.

The store is followed on disk (:mod:`.follow`): every answer comes from one
metadata version, and a payload read while the store changed is read again.
The payloads' format is in :mod:`.payloads`.
"""

from __future__ import annotations

import collections
import os
import reprlib
import threading
from typing import Any

import numpy as np

from numba import njit

from ..errors import IgavoxError
from ..store import LABELS_PATH, VoxelStore, fsio
from ..store.lock import LOCK_NAME, NODE_LOCK_NAME, NODE_OWNER_NAME, OWNER_NAME
from ..view.defaults import CHORD_DEPTH, default_range, mean_chord
from ..view.quantize import quantize_padded
from .follow import Follower, Stale, StoreGone, Version
from .payloads import BLOCK, BRICK, BRICK_MIN_EDGE, BRICK_SIZES, coarsen, occupancy

__all__ = ["StoreSource", "BLOCK", "pack_field", "coarsen", "occupancy", "UnsafePath", "NotFound",
           "BadRequest", "NotReady", "Stale", "StoreGone"]

_LABELS_KEPT = 3          # decoded label frames kept (a few tabs or prefetches in flight)
_TRIES = 3                # reads of a payload while the store changes under it
_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 60
_short = _repr.repr       # a request's value in a message: short, whatever was sent


class BadRequest(IgavoxError):
    """A malformed request (HTTP 400)."""


class NotFound(IgavoxError):
    """Something the store does not have (HTTP 404)."""


class UnsafePath(IgavoxError):
    """A path that would leave the store (HTTP 403)."""


class NotReady(IgavoxError):
    """A frame not written yet (HTTP 409)."""


@njit(cache=True)
def _pack_plane(codes, lut, one, out, k):
    for j in range(codes.shape[1]):
        for i in range(codes.shape[2]):
            q = codes[k, j, i]
            out[k, j, i, 0] = lut[q]
            out[k, j, i, 1] = one if q else 0


@njit(cache=True, nogil=True)
def _pack(codes, lut, one, out):
    """out[..., 0] = lut[codes], out[..., 1] = one where codes > 0 (uint16, any bit pattern)."""
    for k in range(codes.shape[0]):
        _pack_plane(codes, lut, one, out, k)


_LUTS: dict[int, np.ndarray] = {}


def _lut(bits: int) -> np.ndarray:
    """Channel 0 of each code: ``q - 1`` (8 bit), or the float16 bits of ``(q - 1) / 65534``."""
    if bits not in _LUTS:
        q = np.arange(1 << bits, dtype=np.float64)
        if bits == 8:
            lut = np.maximum(q - 1, 0).astype(np.uint16)
        else:
            lut = ((q - 1) / 65534.0).astype(np.float16).view(np.uint16)
        lut[0] = 0
        _LUTS[bits] = np.ascontiguousarray(lut, np.uint16)
    return _LUTS[bits]


def pack_field(values: np.ndarray, lo: float, hi: float, bits: int) -> np.ndarray:
    """Quantize a field frame over ``[lo, hi]`` with its inside mask, padded by one voxel.

    Parameters
    ----------
    values : (Z, Y, X) float
        NaN outside.
    lo, hi : float
        The field's global range, ``hi > lo``.
    bits : {8, 16}

    Returns
    -------
    (Z + 2, Y + 2, X + 2, 2) uint8 (``bits=8``) or float16 (``bits=16``)
        Channel 0 the masked code - 1 (or its place in the range), channel 1
        the mask; an empty border (see module doc).
    """
    codes = quantize_padded(values, lo, hi, bits=bits, pad=1)
    out = np.empty(codes.shape + (2,), np.uint16)
    _pack(codes, _lut(bits), np.uint16(255 if bits == 8 else 0x3C00), out)   # 0x3C00: 1.0
    return out.astype(np.uint8) if bits == 8 else out.view(np.float16)


MAX_LEVEL = 2             # coarsest field level: 4x fewer voxels per axis
#: the smallest grid edge (voxels) whose first picture comes from the level-1 field
PREVIEW_MIN_EDGE = 64


_NODE_LOCKS = (["igavox", NODE_LOCK_NAME], ["igavox", NODE_OWNER_NAME])


def _inside(root: str, path: str) -> bool:
    real = os.path.realpath(path)
    return real == root or real.startswith(root + os.sep)


class StoreSource:
    """A voxel store opened for the viewer (read only, thread safe), followed on disk.

    Every answer comes from one metadata version of the store
    (:class:`~.follow.Version`): the one given as ``version``, else the current
    one, read again when the store changes while a payload is read.  A
    payload's description names its version (``generation``) and the frame's
    identity, so that a cache of payloads keyed by them never serves bytes of
    another version.

    Parameters
    ----------
    path : str or path-like
        The store; its real path is fixed here.

    Raises
    ------
    IgavoxError
        Not a voxel store (missing, half created, foreign, newer layout).
    """

    def __init__(self, path):
        given = fsio.normalize(path)
        self.remote = fsio.is_url(given)
        self.root = given if self.remote else os.path.realpath(given)
        self.name = os.path.basename(given.rstrip("/")) or given
        self._lock = threading.Lock()
        self._follow = Follower(self.root, self.name)
        # the labels of the last frames read, by (layout, frame identity): a frame's
        # field, labels and occupancy requests decode them once (read_frame reads them)
        self._labels: collections.OrderedDict = collections.OrderedDict()
        self._quantized: tuple = (None, None)   # the last field frame quantized
        self._label_max: collections.OrderedDict = collections.OrderedDict()
        self._density: collections.OrderedDict = collections.OrderedDict()

    # -- versions
    def version(self) -> Version:
        """The store's current metadata version (:meth:`.follow.Follower.current`).

        Raises
        ------
        StoreGone
            The store was deleted or cannot be read now (HTTP 503).
        """
        return self._follow.current()

    def store(self) -> VoxelStore:
        """The store at its current version."""
        return self.version().store

    def check(self, version: Version) -> None:
        """Raise :class:`~.follow.Stale` when the store is no longer at ``version``."""
        self._follow.check(version)

    def at(self, version: Version | None, fn):
        """``fn(version)``; without a version, ``fn`` of the current one, called again
        (at most three times) while the store changes under it (:class:`Stale`)."""
        if version is not None:
            return fn(version)
        for _ in range(_TRIES):
            try:
                return fn(self.version())
            except Stale:
                continue
        raise Stale(f"{self.name}: the store kept changing while it was read; try again")

    # -- metadata
    def field_range(self, name: str, version: Version | None = None) -> tuple[float, float]:
        """The field's global range over the written frames, as the view's default
        (:func:`igavox.view.defaults.default_range`)."""
        v = version or self.version()
        if "stats" not in v.memo:
            v.memo["stats"] = v.store.field_stats
        st = v.memo["stats"].get(name, {})
        return default_range(st.get("min"), st.get("max"))

    def metadata(self, version: Version | None = None) -> dict[str, Any]:
        """Everything the viewer needs to know about the store (JSON), at one version.

        ``generation`` numbers the version (it grows when the store changes on
        disk) and ``frame_ids`` lists each frame's identity (None: not written),
        what the payloads' descriptions carry too.
        """
        return dict(self.at(version, self._metadata))

    def _metadata(self, v: Version) -> dict[str, Any]:
        if "meta" in v.memo:
            return v.memo["meta"]
        s = v.store
        spec, g = s.spec, s.spec.grid
        fields = []
        for f in s.fields:
            lo, hi = self.field_range(f.name, v)
            fields.append({"name": f.name, "units": f.units, "dtype": f.dtype,
                           "quantity": f.quantity, "source_field": f.source_field,
                           "min": lo, "max": hi})
        Z, Y, X = g.array_shape
        meta = {"name": self.name, "layout_version": s.layout_version,
                "generation": v.generation,
                "grid": g.to_dict(), "array_shape": [Z, Y, X],
                "n_frames": s.n_frames, "done": s.done_frames().tolist(),
                "frame_ids": [v.identity(i) for i in range(s.n_frames)],
                "complete": s.complete, "frame_indices": list(spec.frame_indices),
                "times": list(spec.times), "time_unit": spec.time_unit,
                "length_unit": spec.length_unit, "fields": fields,
                "labels": {"dtype": spec.labels_dtype, "max_label": self.label_max(v)},
                "occupancy_block": BLOCK, "preview_level": self.preview_level(v),
                "bricks": {"size": BRICK, "sizes": list(BRICK_SIZES),
                           "min_edge": BRICK_MIN_EDGE,
                           "levels": list(range(MAX_LEVEL + 1))}}
        v.memo["meta"] = meta
        return meta

    def preview_level(self, version: Version | None = None) -> int:
        """Field level of the viewer's first picture: 1 on a grid of at least
        :data:`PREVIEW_MIN_EDGE` voxels per axis (a 256R frame: 34 MB -> 4 MB), else 0."""
        v = version or self.version()
        return 1 if min(v.store.spec.grid.array_shape) >= PREVIEW_MIN_EDGE else 0

    def label_max(self, version: Version | None = None) -> int:
        """Largest label (patch + 1) of the first written frame (kept per frame identity)."""
        return self.at(version, self._label_max_at)

    def _label_max_at(self, v: Version) -> int:
        done = np.flatnonzero(v.store.done_frames())
        if not len(done):
            return 0
        i = int(done[0])
        key = (v.layout, v.identity(i))
        with self._lock:
            m = self._label_max.get(key)
        if m is None:
            m = int(self._frame_labels(v, i).max())
            with self._lock:
                self._label_max[key] = m
                while len(self._label_max) > _LABELS_KEPT:
                    self._label_max.popitem(last=False)
        return m

    # -- frames
    def frame_index(self, t, version: Version | None = None) -> int:
        """Validate a frame index from a request (written at ``version``)."""
        s = (version or self.version()).store
        if isinstance(t, (int, np.integer)) and not isinstance(t, bool):
            i = int(t)
        elif isinstance(t, str) and t.isascii() and t.isdigit() and len(t) < 12:
            i = int(t)
        else:
            raise BadRequest(f"frame {_short(t)} is not a non-negative integer")
        if not 0 <= i < s.n_frames:
            raise NotFound(f"{self.name}: frame {i} out of range ({s.n_frames} frames, "
                           f"0 to {s.n_frames - 1})")
        if not s.done_frames()[i]:
            raise NotReady(f"{self.name}: frame {i} is not written yet")
        return i

    def field_name(self, name, version: Version | None = None) -> str:
        """Validate a field name from a request (only the store's own names)."""
        have = [f.name for f in (version or self.version()).store.fields]
        if name not in have:
            raise NotFound(f"{self.name}: no field {_short(name)}; the store has "
                           f"{', '.join(have) or 'no fields'}")
        return name

    def _check_arrays(self, array_path: str, i: int) -> None:
        """Refuse an array or frame chunk that resolves outside the store."""
        if self.remote:        # object storage and HTTP: keys, no symlinks to follow
            return
        base = os.path.join(self.root, *array_path.split("/"))
        paths = [base, os.path.join(base, "zarr.json")]
        top = os.path.join(base, "c", str(i))
        paths.append(top)
        for d, dirs, files in os.walk(top):
            paths += [os.path.join(d, f) for f in files + dirs]
        for p in paths:
            if os.path.lexists(p) and not _inside(self.root, p):
                raise UnsafePath(f"{self.name}: {os.path.relpath(p, self.root)} leads "
                                 "outside the store; refused")

    def _read(self, v: Version, i: int, field: str | None) -> dict[str, Any]:
        """Frame ``i`` at version ``v``; :class:`Stale` when the store changed meanwhile
        (also when that change is why the read failed)."""
        self._check_arrays(LABELS_PATH, i)
        if field is not None:
            self._check_arrays(f"fields/{field}", i)
        try:
            data = v.store.read_frame(i, fields=() if field is None else (field,), xi=False)
        except IgavoxError:
            self.check(v)
            raise
        except Exception as exc:   # a chunk replaced by garbage, a vanished file
            self.check(v)
            raise IgavoxError(f"{self.name}: frame {i}: cannot read ({type(exc).__name__}: "
                              f"{exc})") from None
        self.check(v)
        with self._lock:
            key = (v.layout, v.identity(i))
            self._labels[key] = data["labels"]
            self._labels.move_to_end(key)
            while len(self._labels) > _LABELS_KEPT:
                self._labels.popitem(last=False)
        return data

    def _frame_labels(self, v: Version, i: int) -> np.ndarray:
        with self._lock:
            lab = self._labels.get((v.layout, v.identity(i)))
        if lab is None:
            lab = self._read(v, i, None)["labels"]
        else:
            self._check_arrays(LABELS_PATH, i)      # the same checks as a fresh read
        return lab

    def _described(self, v: Version, i: int, d: dict[str, Any]) -> dict[str, Any]:
        d.update(frame=i, identity=v.identity(i), generation=v.generation)
        return d

    def field_frame(self, name: str, t, bits: int, level: int = 0, *,
                    version: Version | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Quantized field frame (see module doc) at ``level`` and its description."""
        if bits not in (8, 16):
            raise BadRequest(f"bits must be 8 or 16, not {_short(bits)}")
        if not (isinstance(level, int) and 0 <= level <= MAX_LEVEL):
            raise BadRequest(f"level must be an integer in 0..{MAX_LEVEL}, not {_short(level)}")
        return self.at(version, lambda v: self._field_frame(v, name, t, bits, level))

    def _field_frame(self, v: Version, name, t, bits: int, level: int):
        name, i = self.field_name(name, v), self.frame_index(t, v)
        lo, hi = self.field_range(name, v)
        key = (v.layout, v.identity(i), name, bits, lo, hi)
        with self._lock:
            q = self._quantized[1] if self._quantized[0] == key else None
        if q is None:
            q = pack_field(self._read(v, i, name)["fields"][name], lo, hi, bits)
            with self._lock:   # a frame's preview and full payloads quantize it once
                self._quantized = (key, q)
        q = coarsen(q, level)
        return q, self._described(v, i, {
            "kind": "field", "field": name, "bits": bits, "pad": 1, "level": level,
            "scale": 255.0 / 254.0 if bits == 8 else 1.0, "dtype": str(q.dtype),
            "shape": list(q.shape), "range": [lo, hi], "time": v.store.spec.times[i]})

    def labels_frame(self, t, *, version: Version | None = None
                     ) -> tuple[np.ndarray, dict[str, Any]]:
        """Labels of a frame, uint8 when they fit, else uint16."""
        return self.at(version, lambda v: self._labels_frame(v, t))

    def _labels_frame(self, v: Version, t):
        i = self.frame_index(t, v)
        lab = self._frame_labels(v, i)
        m = int(lab.max()) if lab.size else 0
        lab = lab.astype(np.uint8 if m < 256 else np.uint16, copy=False)
        return np.ascontiguousarray(lab), self._described(v, i, {
            "kind": "labels", "dtype": str(lab.dtype), "shape": list(lab.shape),
            "max_label": m, "time": v.store.spec.times[i]})

    def occupancy_frame(self, t, *, version: Version | None = None
                        ) -> tuple[np.ndarray, dict[str, Any]]:
        """Coarse occupancy of a frame (see :func:`occupancy`)."""
        return self.at(version, lambda v: self._occupancy_frame(v, t))

    def _occupancy_frame(self, v: Version, t):
        i = self.frame_index(t, v)
        occ = occupancy(self._frame_labels(v, i))
        return occ, self._described(v, i, {"kind": "occupancy", "dtype": "uint8",
                                           "shape": list(occ.shape), "block": BLOCK})

    def chord_density(self, frame: int, version: Version | None = None) -> float:
        """The default density of a view of written frame ``frame``: what
        :func:`igavox.view.resolve` computes, kept per frame identity."""
        def at(v):
            i = self.frame_index(frame, v)
            key = (v.layout, v.identity(i))
            with self._lock:
                d = self._density.get(key)
            if d is None:
                d = CHORD_DEPTH / max(mean_chord(self._frame_labels(v, i)), 1.0)
                with self._lock:
                    self._density[key] = d
                    while len(self._density) > 64:
                        self._density.popitem(last=False)
            return d
        return self.at(version, at)

    # -- raw files (a read-only Zarr HTTP store for other readers)
    def file(self, rel: str, raw: str | None = None) -> str:
        """The real path (or URL) of a file of the store named by a request path.

        Parameters
        ----------
        rel : str
            The decoded path inside the store (``"zarr.json"``,
            ``"fields/p/c/0/0/0/0"``).
        raw : str, optional
            The path as sent, still percent-encoded: encoded dots, slashes,
            backslashes or NULs are refused outright.

        Raises
        ------
        UnsafePath
            ``..`` or ``.`` segments, an absolute path, a backslash, a NUL,
            encoded separators or dots, or a path whose real location (after
            symlinks) is outside the store.
        NotFound
            No such file.
        """
        if raw is not None and any(e in raw.lower() for e in ("%2e", "%2f", "%5c", "%00")):
            raise UnsafePath(f"{_short(raw)}: encoded path characters are refused")
        if (not rel or rel.startswith(("/", "\\")) or "\\" in rel or "\x00" in rel
                or (len(rel) > 1 and rel[1] == ":")):
            raise UnsafePath(f"{_short(rel)}: not a relative path inside the store; refused")
        parts = rel.split("/")
        if any(p in ("", ".", "..") for p in parts):
            raise UnsafePath(f"{_short(rel)}: '.', '..' and empty segments are refused")
        self.version()         # a store gone or unreadable serves no file either
        # the writer's lock and its owner record (host, pid) are igavox's own, not data:
        # layouts 1-2 beside the store's zarr.json, layout 3 (and URLs) in the records node
        lock = parts[-1] in (LOCK_NAME, OWNER_NAME) or parts in _NODE_LOCKS
        if self.remote:
            if lock or not fsio.isfile(fsio.join(self.root, *parts)):
                raise NotFound(f"{self.name}: no file {_short(rel)}")
            return fsio.join(self.root, *parts)
        path = os.path.join(self.root, *parts)
        if not _inside(self.root, path):
            raise UnsafePath(f"{_short(rel)} leads outside the store; refused")
        if not os.path.isfile(path) or lock:
            raise NotFound(f"{self.name}: no file {_short(rel)}")
        return path
