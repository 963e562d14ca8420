"""The multiscale pyramid of a store: coarser levels of the labels and every field.

Level ``l`` (``l >= 1``) is computed from level ``l - 1`` by 2x2x2 blocks;
a level of ``n`` voxels along an axis gives ``ceil(n / 2)`` voxels, and the
members of a block that fall beyond an odd size are absent (ignored):

* **labels**: the most frequent non-zero label of the block, ties to the
  smallest; 0 only when every member is 0.  A viewer of a solid needs the
  solid's thin parts (one-voxel shells) to survive at the coarse levels, and
  a coarse voxel to be labelled exactly where the field has a value there
  (the fields' NaN-aware mean has a value as soon as one member is inside):
  a majority rule would erase thin walls and leave field values unlabelled.
* **fields**: the NaN-aware mean of the block's stored values (NaN only when
  every member is NaN), summed in float64, rounded once to the field's dtype.

Every level is computed from the stored values of the level before it, so
each level can be checked against the one above it alone.  The kernels are
nogil ``@njit(cache=True)`` calls over coarse z-slices on all threads;
:func:`downsample_labels_reference` and :func:`downsample_mean_reference`
are their slow NumPy twins (the tests compare them).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import TASK
from ..threads import run_chunks

from .spec import COARSEST, LABELS_PATH, auto_levels

__all__ = ["auto_levels", "level_shape", "level_path", "split_level", "downsample_labels",
           "downsample_mean", "downsample_labels_reference", "downsample_mean_reference",
           "pyramid", "n_levels_of", "COARSEST"]

def level_shape(shape, level: int) -> tuple[int, ...]:
    """``(Z, Y, X)`` of ``level`` of a level-0 grid ``shape``: ``ceil(n / 2**level)`` each."""
    return tuple(-(-int(s) // (1 << int(level))) for s in shape)


def level_path(base: str, level: int) -> str:
    """The array path of ``level`` of array ``base`` (``labels/patches/0``, ``fields/<name>``).

    Labels: ``labels/patches/<level>`` (the OME label image's datasets);
    fields: ``fields/<name>`` for level 0, ``levels/<level>/fields/<name>`` above.
    """
    if level == 0:
        return base
    if base == LABELS_PATH:
        return f"labels/patches/{level}"
    return f"levels/{level}/{base}"


def split_level(path: str) -> tuple[str, int]:
    """``(base array path, level)`` of an array path (inverse of :func:`level_path`)."""
    parts = path.split("/")
    if len(parts) == 3 and parts[:2] == ["labels", "patches"] and parts[2].isdigit():
        return LABELS_PATH, int(parts[2])
    if len(parts) > 2 and parts[0] == "levels" and parts[1].isdigit():
        return "/".join(parts[2:]), int(parts[1])
    return path, 0


# ------------------------------------------------------------------ kernels
# Threads over nogil calls of coarse z-slices (chunk_tasks), not a parfor: the same
# speed on the writer thread, and a cold compile of serial kernels (a parfor's
# gufunc machinery cost a cold first run seconds per kernel).
@njit(**TASK)
def _labels_task(k0, k1, src, out):
    Z, Y, X = src.shape
    cz, cy, cx = out.shape
    vals = np.zeros(8, src.dtype)
    for k in range(k0, k1):
        for j in range(cy):
            for i in range(cx):
                n = 0
                for dz in range(2):
                    z = 2 * k + dz
                    if z >= Z:
                        continue
                    for dy in range(2):
                        y = 2 * j + dy
                        if y >= Y:
                            continue
                        for dx in range(2):
                            x = 2 * i + dx
                            if x < X and src[z, y, x] != 0:
                                vals[n] = src[z, y, x]
                                n += 1
                best, count = 0, 0
                for a in range(n):
                    c = 0
                    for b in range(n):
                        if vals[b] == vals[a]:
                            c += 1
                    if c > count or (c == count and vals[a] < best):
                        best, count = vals[a], c
                out[k, j, i] = best


@njit(**TASK)
def _mean_task(k0, k1, src, out):
    Z, Y, X = src.shape
    cz, cy, cx = out.shape
    for k in range(k0, k1):
        for j in range(cy):
            for i in range(cx):
                s, n = 0.0, 0
                for dz in range(2):
                    z = 2 * k + dz
                    if z >= Z:
                        continue
                    for dy in range(2):
                        y = 2 * j + dy
                        if y >= Y:
                            continue
                        for dx in range(2):
                            x = 2 * i + dx
                            if x < X:
                                v = src[z, y, x]
                                if v == v:
                                    s += v
                                    n += 1
                out[k, j, i] = s / n if n else np.nan


@njit(**TASK)
def _mean_half_task(k0, k1, bits, table, out):
    """:func:`_mean_task` of float16 values given as their bits (``table``: bits -> value)."""
    Z, Y, X = bits.shape
    cz, cy, cx = out.shape
    for k in range(k0, k1):
        for j in range(cy):
            for i in range(cx):
                s, n = 0.0, 0
                for dz in range(2):
                    z = 2 * k + dz
                    if z >= Z:
                        continue
                    for dy in range(2):
                        y = 2 * j + dy
                        if y >= Y:
                            continue
                        for dx in range(2):
                            x = 2 * i + dx
                            if x < X:
                                v = table[bits[z, y, x]]
                                if v == v:
                                    s += v
                                    n += 1
                out[k, j, i] = s / n if n else np.nan


def _slices(task, out, *args) -> None:
    """``task`` over the coarse z-slices of ``out``, on all threads (one slice per call)."""
    run_chunks(lambda k0, k1: task(k0, k1, *args, out), out.shape[0], 1)


#: the float32 value of every float16 bit pattern (numba has no float16 on the CPU, and
#: NumPy's float16 to float32 conversion of a 256R frame took longer than the mean)
_HALF_VALUES = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16
                                                                          ).astype(np.float32)


def downsample_labels(labels: np.ndarray) -> np.ndarray:
    """One level coarser labels (rule in the module docstring).

    Parameters
    ----------
    labels : (Z, Y, X) uint16 or uint32

    Returns
    -------
    (ceil(Z/2), ceil(Y/2), ceil(X/2)) same dtype
    """
    src = np.ascontiguousarray(labels)
    if src.dtype not in (np.uint16, np.uint32) or src.ndim != 3:
        src = np.ascontiguousarray(src.astype(np.uint32))
    out = np.empty(level_shape(src.shape, 1), src.dtype)
    _slices(_labels_task, out, src)
    return out.astype(labels.dtype, copy=False)


def downsample_mean(values: np.ndarray, dtype=None) -> np.ndarray:
    """One level coarser field: NaN-aware mean of each 2x2x2 block.

    Parameters
    ----------
    values : (Z, Y, X) float32 or float16
    dtype : optional
        Of the result (default: that of ``values``).

    Returns
    -------
    (ceil(Z/2), ceil(Y/2), ceil(X/2)) array
    """
    values = np.asarray(values)
    out = np.empty(level_shape(values.shape, 1), np.float64)
    if values.dtype == np.float16:
        _slices(_mean_half_task, out, np.ascontiguousarray(values).view(np.uint16),
                _HALF_VALUES)
    else:
        _slices(_mean_task, out, np.ascontiguousarray(values, dtype=np.float32))
    return out.astype(dtype or values.dtype)


def pyramid(values: np.ndarray, levels: int, *, labels: bool) -> list[np.ndarray]:
    """Levels ``1 .. levels - 1`` of a level-0 frame, each from the one before it."""
    out, cur = [], values
    for _ in range(1, int(levels)):
        cur = downsample_labels(cur) if labels else downsample_mean(cur)
        out.append(cur)
    return out


# ------------------------------------------------------------------ references
def _blocks(a: np.ndarray, fill) -> np.ndarray:
    """``(cz, cy, cx, 8)``: the members of each 2x2x2 block, ``fill`` where absent."""
    Z, Y, X = a.shape
    p = np.full((Z + Z % 2, Y + Y % 2, X + X % 2), fill, dtype=np.result_type(a, type(fill)))
    p[:Z, :Y, :X] = a
    cz, cy, cx = (s // 2 for s in p.shape)
    return p.reshape(cz, 2, cy, 2, cx, 2).transpose(0, 2, 4, 1, 3, 5).reshape(cz, cy, cx, 8)


def downsample_labels_reference(labels: np.ndarray) -> np.ndarray:
    """Slow NumPy twin of :func:`downsample_labels` (for the tests)."""
    b = _blocks(labels.astype(np.int64), 0)
    out = np.zeros(b.shape[:3], labels.dtype)
    for idx in np.ndindex(*b.shape[:3]):
        v = b[idx][b[idx] != 0]
        if v.size:
            u, c = np.unique(v, return_counts=True)       # u sorted: argmax takes the smallest
            out[idx] = u[np.argmax(c)]
    return out


def downsample_mean_reference(values: np.ndarray) -> np.ndarray:
    """Slow NumPy twin of :func:`downsample_mean` (for the tests)."""
    b = _blocks(values.astype(np.float64), np.nan)
    with np.errstate(invalid="ignore"):
        n = np.sum(~np.isnan(b), axis=-1)
        s = np.nansum(b, axis=-1)
        m = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    return m.astype(values.dtype)


def n_levels_of(spec) -> int:
    """The store's levels (1 for stores written before pyramids)."""
    return int(getattr(spec, "levels", 1) or 1)

