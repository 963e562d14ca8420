"""Field bricks: fixed-size blocks of a quantized field payload, with a one-voxel apron.

The viewer draws a large grid from a coarse whole-frame level that is always on
the GPU plus level-``L`` bricks of what is on screen (docs/viewer.md, Bricks
and the page table).  A brick is a slice of the field payload of
:mod:`.payloads` at level ``L`` (its padded array ``P``, shape
``(Z_L + 2, Y_L + 2, X_L + 2, 2)``): brick ``(bz, by, bx)`` of edge ``B`` is ::

    P[bz*B : bz*B + B + 2, by*B : by*B + B + 2, bx*B : bx*B + B + 2]

zero-filled where that runs past ``P``: the grid's voxels ``b*B .. b*B + B - 1``
per axis and one voxel of apron on every side (the neighbours' voxels, or the
payload's empty border), so that trilinear filtering inside one brick's
texels equals filtering the whole frame.  Every brick has the same shape
``(B + 2, B + 2, B + 2, 2)``, uint8 (8 bit) or float16 (16 bit).

A brick reads only the store chunks its voxels (and apron) touch, at level 0
the region itself, at level ``L`` the ``2**L`` times larger level-0 region
whose block means it is (the means of :func:`.payloads.coarsen`, summed in the
same order, so the bytes are the whole frame's).  The chunks are kept
quantized (:data:`CHUNK_CACHE_BYTES` per source, least recently used dropped):
a chunk of a sharded frame (128^3 voxels) serves 8 bricks of 64 (64 of 32) and
the aprons of their neighbours, decoded once.
"""

from __future__ import annotations

import collections
import threading
import weakref

import numpy as np

from .data import MAX_LEVEL, BadRequest, StoreSource, _lut, _pack, _short
from .follow import Version
from .payloads import BLOCK, BRICK, BRICK_MIN_EDGE, BRICK_SIZES, coarsen
from ..view.quantize import quantize_padded

__all__ = ["BRICK", "BRICK_SIZES", "BRICK_MIN_EDGE", "brick_counts", "brick_index",
           "field_brick", "brick_of_payload", "occupied_bricks"]

assert all(b % BLOCK == 0 for b in BRICK_SIZES)


def brick_counts(shape, size: int, level: int = 0) -> tuple[int, int, int]:
    """Bricks per axis ``(Z, Y, X)`` of a level-0 grid ``shape`` at ``level``."""
    f = 1 << level
    return tuple(-(-(-(-int(n) // f)) // size) for n in shape)


def brick_index(text, counts) -> tuple[int, int, int]:
    """Validate a request's brick index ``"z,y,x"`` against ``counts`` per axis.

    Raises
    ------
    BadRequest
        Not three comma-separated non-negative integers.
        Also outside the brick grid (a brick index is the request's own
        coordinate, not something the store may or may not have).
    """
    parts = text.split(",") if isinstance(text, str) else []
    if len(parts) != 3 or not all(p.isascii() and p.isdigit() and len(p) < 9 for p in parts):
        raise BadRequest(f"brick {_short(text)} is not 'z,y,x' (three non-negative integers)")
    b = tuple(int(p) for p in parts)
    if any(i >= n for i, n in zip(b, counts)):
        raise BadRequest(f"brick {','.join(parts)} is outside the brick grid "
                       f"{'x'.join(str(n) for n in counts)} (z, y, x)")
    return b


def brick_of_payload(payload: np.ndarray, b, size: int) -> np.ndarray:
    """Brick ``b`` of edge ``size`` cut from a whole padded payload (the module doc's slice).

    Parameters
    ----------
    payload : (Z + 2, Y + 2, X + 2, 2)
    b : (bz, by, bx)
    size : int

    Returns
    -------
    (size + 2, size + 2, size + 2, 2), payload's dtype
    """
    out = np.zeros((size + 2,) * 3 + (2,), payload.dtype)
    lo = [i * size for i in b]
    part = payload[lo[0]:lo[0] + size + 2, lo[1]:lo[1] + size + 2, lo[2]:lo[2] + size + 2]
    out[:part.shape[0], :part.shape[1], :part.shape[2]] = part
    return out


def _pack_region(values: np.ndarray, lo: float, hi: float, bits: int) -> np.ndarray:
    """The payload channels of a block of voxels, no border: (z, y, x, 2)."""
    codes = quantize_padded(values, lo, hi, bits=bits, pad=0)
    out = np.empty(codes.shape + (2,), np.uint16)
    _pack(codes, _lut(bits), np.uint16(255 if bits == 8 else 0x3C00), out)
    return out.astype(np.uint8) if bits == 8 else out.view(np.float16)


class _Chunks:
    """The quantized payload channels of store chunks, by chunk: an LRU within a byte
    budget, each chunk read and quantized once however many bricks (and threads) ask.

    A brick and its apron touch up to 8 chunks (128^3 voxels in a sharded frame, the
    whole frame in an unsharded one); reading them for every brick would decode each
    chunk 8 to 64 times.
    """

    def __init__(self, budget: int):
        self.budget, self.used = budget, 0
        self.items: collections.OrderedDict = collections.OrderedDict()
        self.lock = threading.Lock()
        self.busy: dict = {}

    def get(self, key, make) -> np.ndarray:
        while True:
            with self.lock:
                if key in self.items:
                    self.items.move_to_end(key)
                    return self.items[key]
                ev = self.busy.get(key)
                if ev is None:
                    ev = self.busy[key] = threading.Event()
                    break
            ev.wait()           # another thread reads it: then it is cached (or failed)
        try:
            arr = make()
            with self.lock:
                self.items[key] = arr
                self.used += arr.nbytes
                while self.used > self.budget and len(self.items) > 1:
                    _, old = self.items.popitem(last=False)
                    self.used -= old.nbytes
            return arr
        finally:
            with self.lock:
                self.busy.pop(key, None)
            ev.set()


#: quantized chunks kept per source (bytes)
CHUNK_CACHE_BYTES = 256 << 20
_CACHES: "weakref.WeakKeyDictionary[StoreSource, _Chunks]" = weakref.WeakKeyDictionary()
_CACHES_LOCK = threading.Lock()


def _chunks_of(source: StoreSource) -> _Chunks:
    with _CACHES_LOCK:
        c = _CACHES.get(source)
        if c is None:
            c = _CACHES[source] = _Chunks(CHUNK_CACHE_BYTES)
        return c


def _packed_block(source: StoreSource, v: Version, name: str, i: int, bits: int,
                  lo_v: float, hi_v: float, lo, hi) -> np.ndarray:
    """Payload channels (no border) of level-0 voxels ``lo .. hi - 1`` (per axis, inside
    the grid) of frame ``i``, assembled from the quantized chunks they touch."""
    source._check_arrays(f"fields/{name}", i)
    path = f"fields/{name}"
    shape = v.store.spec.grid.array_shape
    cs = tuple(int(c) for c in v.store._array(path).chunks[1:4])
    cache = _chunks_of(source)
    dtype = np.uint8 if bits == 8 else np.float16
    out = np.zeros(tuple(b - a for a, b in zip(lo, hi)) + (2,), dtype)
    first = [a // c for a, c in zip(lo, cs)]
    last = [(b - 1) // c for b, c in zip(hi, cs)]
    for cz in range(first[0], last[0] + 1):
        for cy in range(first[1], last[1] + 1):
            for cx in range(first[2], last[2] + 1):
                c = (cz, cy, cx)
                c0 = [k * n for k, n in zip(c, cs)]
                c1 = [min((k + 1) * n, m) for k, n, m in zip(c, cs, shape)]

                def make(c0=c0, c1=c1):
                    try:
                        block = v.store.read_block(path, i, c0, c1)
                    except Exception:
                        source.check(v)    # the store changing under the read is why it failed
                        raise
                    return _pack_region(block, lo_v, hi_v, bits)
                key = (v.layout, v.identity(i), name, bits, lo_v, hi_v, c)
                part = cache.get(key, make)
                a = [max(p, q) for p, q in zip(lo, c0)]      # the overlap, per axis
                z = [min(p, q) for p, q in zip(hi, c1)]
                dst = tuple(slice(p - q, r - q) for p, r, q in zip(a, z, lo))
                src = tuple(slice(p - q, r - q) for p, r, q in zip(a, z, c0))
                out[dst] = part[src]
    source.check(v)
    return out


def field_brick(source: StoreSource, name, t, bits: int, level: int, b, size: int = BRICK,
                *, version: Version | None = None) -> tuple[np.ndarray, dict]:
    """Brick ``b`` of a field frame's payload at ``level`` and its description.

    Parameters
    ----------
    source : StoreSource
    name, t
        The field and the frame, as requested (validated here).
    bits : {8, 16}
    level : int
        0 .. :data:`.data.MAX_LEVEL`.
    b : str or (bz, by, bx)
        ``"z,y,x"`` as requested, or a tuple of ints (validated here too).
    size : int
        One of :data:`BRICK_SIZES`.

    Returns
    -------
    brick : (size + 2, size + 2, size + 2, 2) uint8 or float16
        The module doc's slice of the level's payload.
    meta : dict
        ``kind="brick"``, the field, bits, level, size, ``brick`` (z, y, x),
        ``counts``, ``dtype``, ``shape``, ``range``, ``scale`` and the frame's
        identity and version (as :meth:`.data.StoreSource.field_frame`).

    Raises
    ------
    BadRequest, NotFound, NotReady
        A parameter that is malformed or does not fit the store.
    """
    if bits not in (8, 16):
        raise BadRequest(f"bits must be 8 or 16, not {_short(bits)}")
    if not (isinstance(level, int) and not isinstance(level, bool) and 0 <= level <= MAX_LEVEL):
        raise BadRequest(f"level must be an integer in 0..{MAX_LEVEL}, not {_short(level)}")
    if size not in BRICK_SIZES:
        raise BadRequest(f"brick size must be one of {', '.join(map(str, BRICK_SIZES))}, "
                         f"not {_short(size)}")
    return source.at(version, lambda v: _brick(source, v, name, t, bits, level, b, size))


def _brick(source: StoreSource, v: Version, name, t, bits, level, b, size):
    name, i = source.field_name(name, v), source.frame_index(t, v)
    shape = v.store.spec.grid.array_shape
    counts = brick_counts(shape, size, level)
    if not isinstance(b, tuple):
        b = brick_index(b, counts)
    elif len(b) != 3 or any(not 0 <= int(k) < n for k, n in zip(b, counts)):
        raise BadRequest(f"brick {b} is outside the brick grid {counts}")
    lo_v, hi_v = source.field_range(name, v)
    meta = {"kind": "brick", "field": name, "bits": bits, "level": level, "size": size,
            "brick": list(b), "counts": list(counts), "pad": 1,
            "scale": 255.0 / 254.0 if bits == 8 else 1.0,
            "range": [lo_v, hi_v], "time": v.store.spec.times[i]}
    key = (v.layout, v.identity(i), name, bits, lo_v, hi_v)
    with source._lock:       # the whole frame quantized just now (its payload asked for)
        q = source._quantized[1] if source._quantized[0] == key else None
    if q is not None and level == 0:
        out = brick_of_payload(q, b, size)
        return out, source._described(v, i, {**meta, "dtype": str(out.dtype),
                                             "shape": list(out.shape)})
    f = 1 << level
    coarse = [-(-n // f) for n in shape]
    # the level's voxels of the brick and its apron: c0 .. c1 - 1 (the payload's
    # border at -1 and at coarse[k] is empty), inside the level's grid
    c0 = [max(k * size - 1, 0) for k in b]
    c1 = [min(k * size + size + 1, n) for k, n in zip(b, coarse)]
    dtype = np.uint8 if bits == 8 else np.float16
    out = np.zeros((size + 2,) * 3 + (2,), dtype)
    if all(a < z for a, z in zip(c0, c1)):
        lo = [a * f for a in c0]
        hi = [min(z * f, n) for z, n in zip(c1, shape)]
        block = _packed_block(source, v, name, i, bits, lo_v, hi_v, lo, hi)
        if level:
            # whole level blocks (zeros past the grid, as coarsen counts them), a
            # border for coarsen to strip
            full = np.zeros(tuple((z - a) * f + 2 for a, z in zip(c0, c1)) + (2,), dtype)
            full[1:1 + block.shape[0], 1:1 + block.shape[1], 1:1 + block.shape[2]] = block
            block = coarsen(full, level)[1:-1, 1:-1, 1:-1]
        at = [a - (k * size - 1) for a, k in zip(c0, b)]   # where c0 lands in the brick
        out[at[0]:at[0] + block.shape[0], at[1]:at[1] + block.shape[1],
            at[2]:at[2] + block.shape[2]] = block
    return out, source._described(v, i, {**meta, "dtype": str(out.dtype),
                                         "shape": list(out.shape)})


def occupied_bricks(occ: np.ndarray, size: int, counts) -> np.ndarray:
    """Which bricks of edge ``size`` may hold a field voxel, from the occupancy grid.

    A brick whose occupancy blocks (:func:`.payloads.occupancy`, each grown by one
    voxel) are all empty has no inside voxel in it or its apron: every sample in
    it is empty, so the viewer never fetches it and a site never writes it.

    Parameters
    ----------
    occ : (ceil(Z/8), ceil(Y/8), ceil(X/8)) uint8
    size : int
        A multiple of the occupancy block.
    counts : (nz, ny, nx)
        Bricks per axis (:func:`brick_counts`, level 0).

    Returns
    -------
    (nz, ny, nx) bool
    """
    k = size // BLOCK
    pad = [(0, n * k - s) for n, s in zip(counts, occ.shape)]
    o = np.pad(np.asarray(occ) > 0, pad)
    return o.reshape(counts[0], k, counts[1], k, counts[2], k).any(axis=(1, 3, 5))
