"""What the viewer reads from a voxel store: metadata, quantized frames, occupancy.

Shared by the HTTP server (:mod:`.server`) and the Jupyter widget
(:mod:`.widget`), so both give the browser the same bytes.  Everything is
read only inside the store: the store's real path is fixed once, every array
and file is checked to resolve inside it (symlinks leaving it are refused),
and names come only from the store's own list of fields.

Payloads (little endian, C order, ``(Z, Y, X)`` like the store):

* field, ``bits=8``: ``(Z + 2, Y + 2, X + 2, 2)`` uint8 (a border of one
  empty voxel on every side), channel 0 ``q - 1`` and channel 1 ``255`` inside,
  both ``0`` outside, where ``q`` is the code of
  :func:`igavox.view.quantize.quantize` over the field's global range
  (``1 .. 255``; docs/view.md).  The viewer uploads it as one RG8 texture:
  hardware trilinear filtering of both channels gives the renderer's
  NaN-aware sample ``trilinear(v m) / trilinear(m)`` (rule 5 of docs/view.md),
  and the empty border gives voxels outside the array weight 0 as there.
* field, ``bits=16``: the same as ``(Z + 2, Y + 2, X + 2, 2)`` float16, channel 0
  ``(q - 1) / 65534`` (the dequantized value's place in the range) and
  channel 1 ``1`` inside, an RG16F texture.
* field, ``level=L`` (1 or 2; 0 is the above): the same payload of a grid
  coarser by ``f = 2**L`` on every axis, ``(ceil(Z/f) + 2, ...)``, each coarse
  voxel the mean of both channels over its ``f**3`` voxels (rounded; missing
  voxels of the last blocks count as outside).  The ratio of the means is the
  mask-weighted mean value, what the texture filter computes too; the
  viewer's first picture uses level ``preview_level`` of the metadata (1, an
  eighth of the bytes, for grids of at least 64 voxels on every axis; 0 below,
  where the full frame is small), while the full frame travels.
* labels: ``(Z, Y, X)`` uint8 when every label fits (``labels_dtype`` max
  < 256 seen), else uint16: patch + 1, 0 outside.
* occupancy: ``(ceil(Z/B), ceil(Y/B), ceil(X/B))`` uint8, 1 where a block of
  ``B = 8`` voxels, dilated by one voxel, holds an inside voxel (so that
  skipping empty blocks never drops a trilinear sample).
"""

from __future__ import annotations

import collections
import os
import threading
import time
from typing import Any

import numpy as np

from numba import njit

from ..errors import IgavoxError
from ..store import LABELS_PATH, VoxelStore
from ..view.quantize import quantize_padded

__all__ = ["StoreSource", "BLOCK", "pack_field", "coarsen", "occupancy", "UnsafePath", "NotFound",
           "BadRequest"]

BLOCK = 8                 # occupancy block edge in voxels
_META_TTL = 1.0           # seconds between re-reads of the store's attributes
_LABELS_KEPT = 3          # decoded label frames kept (a few tabs or prefetches in flight)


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


def coarsen(payload: np.ndarray, level: int) -> np.ndarray:
    """A field payload (see module doc) of a grid coarser by ``2**level`` per axis.

    Parameters
    ----------
    payload : (Z + 2, Y + 2, X + 2, 2) uint8 or float16
        The level-0 payload, with its empty border.
    level : int
        0 returns ``payload`` itself.

    Returns
    -------
    (ceil(Z/f) + 2, ceil(Y/f) + 2, ceil(X/f) + 2, 2), same dtype
        Block means of both channels, ``f = 2**level``, with an empty border.
    """
    if level == 0:
        return payload
    f = 1 << level
    inner = payload[1:-1, 1:-1, 1:-1]
    n = inner.shape[:3]
    shape = tuple(-(-k // f) for k in n)
    acc = np.zeros(shape + (2,), np.uint32 if payload.dtype == np.uint8 else np.float32)
    for a in range(f):          # the f**3 strided sub-grids: one pass each, no copies
        for b in range(f):
            for c in range(f):
                part = inner[a::f, b::f, c::f]
                acc[:part.shape[0], :part.shape[1], :part.shape[2]] += part
    out = np.zeros((shape[0] + 2, shape[1] + 2, shape[2] + 2, 2), payload.dtype)
    if payload.dtype == np.uint8:
        out[1:-1, 1:-1, 1:-1] = (acc + (f ** 3 // 2)) // (f ** 3)   # rounded mean
    else:
        out[1:-1, 1:-1, 1:-1] = acc / np.float32(f ** 3)
    return out


def occupancy(labels: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """Coarse occupancy of a labels frame: ``(ceil(Z/b), ceil(Y/b), ceil(X/b))`` uint8.

    A block is 1 when it, grown by one voxel on every side, holds an inside
    voxel: trilinear samples reach one voxel centre beyond the block.
    """
    grown = np.asarray(labels) > 0
    for ax in range(3):          # dilation by one voxel, axis by axis (a 3x3x3 box)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        b = grown.copy()
        b[tuple(hi)] |= grown[tuple(lo)]
        b[tuple(lo)] |= grown[tuple(hi)]
        grown = b
    out = grown
    for ax in (2, 1, 0):         # any over blocks, one axis at a time (contiguous reductions)
        n = out.shape[ax]
        nb = -(-n // block)
        if nb * block != n:
            pad = [(0, 0)] * 3
            pad[ax] = (0, nb * block - n)
            out = np.pad(out, pad)
        shape = out.shape[:ax] + (nb, block) + out.shape[ax + 1:]
        out = out.reshape(shape).any(axis=ax + 1)
    return out.astype(np.uint8)


def _inside(root: str, path: str) -> bool:
    real = os.path.realpath(path)
    return real == root or real.startswith(root + os.sep)


class StoreSource:
    """A voxel store opened for the viewer (read only, thread safe).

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
        given = os.fspath(path)
        self.root = os.path.realpath(given)
        self.name = os.path.basename(given.rstrip("/")) or given
        self._lock = threading.Lock()
        self._store = VoxelStore.open(self.root)
        self._loaded = time.monotonic()
        self._label_max: int | None = None
        # the labels of the last frames read: a frame's field, labels and occupancy
        # requests then decode them once, not three times (read_frame always reads them)
        self._labels: collections.OrderedDict = collections.OrderedDict()
        self._quantized: tuple = (None, None)   # the last field frame quantized

    # -- metadata
    def store(self) -> VoxelStore:
        """The store, re-opened at most once a second (a store may still be written)."""
        with self._lock:
            if time.monotonic() - self._loaded > _META_TTL:
                try:
                    self._store = VoxelStore.open(self.root)
                except IgavoxError as exc:
                    raise IgavoxError(f"{self.name}: the store can no longer be read "
                                      f"({exc})") from None
                self._loaded = time.monotonic()
            return self._store

    def field_range(self, name: str) -> tuple[float, float]:
        """The field's global range over the written frames, as the view's default.

        ``(0, 1)`` when nothing is written, ``(c - 0.5, c + 0.5)`` for a constant ``c``
        (as :func:`igavox.view.resolve`).
        """
        st = self.store().field_stats.get(name, {})
        lo, hi = st.get("min"), st.get("max")
        if lo is None or hi is None:
            return 0.0, 1.0
        lo, hi = float(lo), float(hi)
        return (lo - 0.5, hi + 0.5) if not hi > lo else (lo, hi)

    def metadata(self) -> dict[str, Any]:
        """Everything the viewer needs to know about the store (JSON)."""
        s = self.store()
        spec, g = s.spec, s.spec.grid
        fields = []
        for f in s.fields:
            lo, hi = self.field_range(f.name)
            fields.append({"name": f.name, "units": f.units, "dtype": f.dtype,
                           "quantity": f.quantity, "source_field": f.source_field,
                           "min": lo, "max": hi})
        Z, Y, X = g.array_shape
        return {"name": self.name, "layout_version": s.attrs.get("layout_version"),
                "grid": g.to_dict(), "array_shape": [Z, Y, X],
                "n_frames": s.n_frames, "done": s.done_frames().tolist(),
                "complete": s.complete, "frame_indices": list(spec.frame_indices),
                "times": list(spec.times), "time_unit": spec.time_unit,
                "length_unit": spec.length_unit, "fields": fields,
                "labels": {"dtype": spec.labels_dtype, "max_label": self.label_max()},
                "occupancy_block": BLOCK, "preview_level": self.preview_level()}

    def preview_level(self) -> int:
        """Field level of the viewer's first picture: 1 on a grid of at least
        :data:`PREVIEW_MIN_EDGE` voxels per axis (a 256R frame: 34 MB -> 4 MB), else 0."""
        return 1 if min(self.store().spec.grid.array_shape) >= PREVIEW_MIN_EDGE else 0

    def label_max(self) -> int:
        """Largest label (patch + 1) of the first written frame, then cached."""
        if self._label_max is None:
            s = self.store()
            done = np.flatnonzero(s.done_frames())
            if not len(done):
                return 0
            self._label_max = int(self._read(s, int(done[0]), None)["labels"].max())
        return self._label_max

    # -- frames
    def frame_index(self, t) -> int:
        """Validate a frame index from a request."""
        s = self.store()
        if isinstance(t, (int, np.integer)) and not isinstance(t, bool):
            i = int(t)
        elif isinstance(t, str) and t.isascii() and t.isdigit() and len(t) < 12:
            i = int(t)
        else:
            raise BadRequest(f"frame {t!r} is not a non-negative integer")
        if not 0 <= i < s.n_frames:
            raise NotFound(f"{self.name}: frame {i} out of range ({s.n_frames} frames, "
                           f"0 to {s.n_frames - 1})")
        if not s.done_frames()[i]:
            raise NotReady(f"{self.name}: frame {i} is not written yet")
        return i

    def field_name(self, name) -> str:
        """Validate a field name from a request (only the store's own names)."""
        have = [f.name for f in self.store().fields]
        if name not in have:
            raise NotFound(f"{self.name}: no field {name!r}; the store has "
                           f"{', '.join(have) or 'no fields'}")
        return name

    def _check_arrays(self, array_path: str, i: int) -> None:
        """Refuse an array or frame chunk that resolves outside the store."""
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

    def _read(self, s: VoxelStore, i: int, field: str | None) -> dict[str, Any]:
        self._check_arrays(LABELS_PATH, i)
        if field is not None:
            self._check_arrays(f"fields/{field}", i)
        try:
            data = s.read_frame(i, fields=() if field is None else (field,), xi=False)
        except IgavoxError:
            raise
        except Exception as exc:   # a chunk replaced by garbage, a vanished file
            raise IgavoxError(f"{self.name}: frame {i}: cannot read ({type(exc).__name__}: "
                              f"{exc})") from None
        with self._lock:
            self._labels[i] = data["labels"]
            self._labels.move_to_end(i)
            while len(self._labels) > _LABELS_KEPT:
                self._labels.popitem(last=False)
        return data

    def _frame_labels(self, s: VoxelStore, i: int) -> np.ndarray:
        with self._lock:
            lab = self._labels.get(i)
        if lab is None:
            lab = self._read(s, i, None)["labels"]
        else:
            self._check_arrays(LABELS_PATH, i)      # the same checks as a fresh read
        return lab

    def field_frame(self, name: str, t, bits: int, level: int = 0
                    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Quantized field frame (see module doc) at ``level`` and its description."""
        if bits not in (8, 16):
            raise BadRequest(f"bits must be 8 or 16, not {bits!r}")
        if not (isinstance(level, int) and 0 <= level <= MAX_LEVEL):
            raise BadRequest(f"level must be an integer in 0..{MAX_LEVEL}, not {level!r}")
        name, i = self.field_name(name), self.frame_index(t)
        s = self.store()
        lo, hi = self.field_range(name)
        key = (name, i, bits, lo, hi)
        with self._lock:
            q = self._quantized[1] if self._quantized[0] == key else None
        if q is None:
            q = pack_field(self._read(s, i, name)["fields"][name], lo, hi, bits)
            with self._lock:   # a frame's preview and full payloads quantize it once
                self._quantized = (key, q)
        q = coarsen(q, level)
        return q, {"kind": "field", "field": name, "frame": i, "bits": bits, "pad": 1,
                   "level": level,
                   "scale": 255.0 / 254.0 if bits == 8 else 1.0,
                   "dtype": str(q.dtype), "shape": list(q.shape), "range": [lo, hi],
                   "time": s.spec.times[i]}

    def labels_frame(self, t) -> tuple[np.ndarray, dict[str, Any]]:
        """Labels of a frame, uint8 when they fit, else uint16."""
        i = self.frame_index(t)
        s = self.store()
        lab = self._frame_labels(s, i)
        m = int(lab.max()) if lab.size else 0
        lab = lab.astype(np.uint8 if m < 256 else np.uint16, copy=False)
        return np.ascontiguousarray(lab), {"kind": "labels", "frame": i,
                                           "dtype": str(lab.dtype), "shape": list(lab.shape),
                                           "max_label": m, "time": s.spec.times[i]}

    def occupancy_frame(self, t) -> tuple[np.ndarray, dict[str, Any]]:
        """Coarse occupancy of a frame (see :func:`occupancy`)."""
        i = self.frame_index(t)
        occ = occupancy(self._frame_labels(self.store(), i))
        return occ, {"kind": "occupancy", "frame": i, "dtype": "uint8",
                     "shape": list(occ.shape), "block": BLOCK}

    # -- raw files (a read-only Zarr HTTP store for other readers)
    def file(self, rel: str, raw: str | None = None) -> str:
        """The real path of a file of the store named by a request path.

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
            raise UnsafePath(f"{raw!r}: encoded path characters are refused")
        if (not rel or rel.startswith(("/", "\\")) or "\\" in rel or "\x00" in rel
                or (len(rel) > 1 and rel[1] == ":")):
            raise UnsafePath(f"{rel!r}: not a relative path inside the store; refused")
        parts = rel.split("/")
        if any(p in ("", ".", "..") for p in parts):
            raise UnsafePath(f"{rel!r}: '.', '..' and empty segments are refused")
        path = os.path.join(self.root, *parts)
        if not _inside(self.root, path):
            raise UnsafePath(f"{rel!r} leads outside the store; refused")
        if not os.path.isfile(path):
            raise NotFound(f"{self.name}: no file {rel!r}")
        return path
