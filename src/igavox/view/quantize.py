"""Quantized field volumes for transfer to the viewer (8 or 16 bit over a fixed range).

Code 0 means "no value" (NaN: outside the model); codes 1 .. 2^bits - 1 map
linearly onto ``[vmin, vmax]`` (the store's global range of the field, so a
frame's codes do not change when the view's range does).  docs/view.md.

float32 and float16 frames (what stores hold) go through a numba kernel that
does the float64 arithmetic of the NumPy definition operation by operation
(no fused multiply-add), so its codes are the same bit for bit; other dtypes
use NumPy.  The NumPy route took 0.6-1 s of a 16.7 M-voxel frame in float64
temporaries; the kernel takes tens of milliseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import IgavoxError

__all__ = ["quantize", "quantize_padded", "dequantize", "BITS"]

#: the code widths a field may be quantized to
BITS = (8, 16)


def _levels(bits: int) -> int:
    if bits not in BITS:
        raise IgavoxError(f"quantize: bits must be 8 or 16, not {bits!r}")
    return (1 << bits) - 2          # steps between code 1 (vmin) and the top code (vmax)


@njit(cache=True)
def _codes_plane(v, lo, hi, L, pad, out, k):
    span = hi - lo
    for j in range(v.shape[1]):
        for i in range(v.shape[2]):
            x = np.float64(v[k, j, i])
            if x != x:
                out[k + pad, j + pad, i + pad] = 0
            else:
                c = min(max(x, lo), hi)              # np.clip
                out[k + pad, j + pad, i + pad] = np.uint16(math.floor((c - lo) / span * L +
                                                                      0.5) + 1.0)


@njit(cache=True, nogil=True)
def _codes(v, lo, hi, L, pad, out):
    """Codes of float32 ``v`` (Z, Y, X) into uint16 ``out`` offset by ``pad`` per axis.

    One thread, the GIL released (the viewer's server quantizes frames on
    worker threads); no ``parallel=True``, whose compile time is seconds.
    """
    for k in range(v.shape[0]):
        _codes_plane(v, lo, hi, L, pad, out, k)


def _check(vmin, vmax, bits):
    L = _levels(bits)
    if not vmax > vmin:
        raise IgavoxError(f"quantize: range [{vmin}, {vmax}] is empty")
    return L


def _kernel_input(values) -> np.ndarray:
    """float16 frames (a ``--dtype float16`` store) as float32, exactly, for the kernel."""
    v = np.asarray(values)
    return v.astype(np.float32) if v.dtype == np.float16 and v.ndim == 3 else v


def quantize(values, vmin: float, vmax: float, *, bits: int = 16) -> np.ndarray:
    """Codes of ``values``: 0 for NaN, else ``1 + round((clip(v) - vmin) / (vmax - vmin) * L)``.

    Parameters
    ----------
    values : (Z, Y, X) float
    vmin, vmax : float
        ``vmax > vmin`` (a constant field: use ``vmin - 0.5, vmax + 0.5``).
    bits : {8, 16}
        ``L = 2**bits - 2``.

    Returns
    -------
    (Z, Y, X) uint8 or uint16
        Rounding is half away from zero (``floor(x + 0.5)``), values are
        clipped to the range first.
    """
    L = _check(vmin, vmax, bits)
    v = _kernel_input(values)
    dtype = np.uint8 if bits == 8 else np.uint16
    if v.dtype == np.float32 and v.ndim == 3:
        out = np.empty(v.shape, np.uint16)
        _codes(np.ascontiguousarray(v), float(vmin), float(vmax), float(L), 0, out)
        return out if bits == 16 else out.astype(np.uint8)
    v = np.asarray(v, dtype=np.float64)
    x = (np.clip(v, vmin, vmax) - vmin) / (vmax - vmin)
    with np.errstate(invalid="ignore"):
        q = np.floor(x * L + 0.5) + 1.0
    q = np.where(np.isnan(v), 0.0, q)
    return q.astype(dtype)


def quantize_padded(values, vmin: float, vmax: float, *, bits: int = 16,
                    pad: int = 1) -> np.ndarray:
    """:func:`quantize` codes, uint16, with a border of ``pad`` code-0 voxels on every side.

    Parameters
    ----------
    values : (Z, Y, X) float
    vmin, vmax, bits
        As :func:`quantize`.
    pad : int

    Returns
    -------
    (Z + 2 pad, Y + 2 pad, X + 2 pad) uint16
    """
    L = _check(vmin, vmax, bits)
    v = _kernel_input(values)
    shape = tuple(n + 2 * pad for n in v.shape)
    if v.dtype == np.float32 and v.ndim == 3:
        out = np.zeros(shape, np.uint16)
        _codes(np.ascontiguousarray(v), float(vmin), float(vmax), float(L), int(pad), out)
        return out
    out = np.zeros(shape, np.uint16)
    inner = tuple(slice(pad, pad + n) for n in v.shape)
    out[inner] = quantize(v, vmin, vmax, bits=bits)
    return out


def dequantize(codes, vmin: float, vmax: float, *, bits: int = 16) -> np.ndarray:
    """float32 values of codes: NaN for 0, else ``vmin + (q - 1) / L * (vmax - vmin)``."""
    L = _levels(bits)
    q = np.asarray(codes).astype(np.float64)
    v = vmin + (q - 1.0) / L * (vmax - vmin)
    return np.where(q == 0, np.nan, v).astype(np.float32)
