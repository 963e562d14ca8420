"""Frame values to their stored dtype with their statistics, in one parallel pass.

NumPy's float32 to float16 ``astype`` and the NaN-aware min/max/count that the
store keeps per frame were 40 % of a 256R frame's store write; this kernel
does all of it at memory speed.  Numba has no float16 on the CPU, so the
conversion works on the bit patterns (IEEE 754 binary16, round to nearest
even, exactly what NumPy does: the tests compare every class of input).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..jit import HOT_EXACT

__all__ = ["cast_with_stats"]

_CHUNK = 1 << 16


@njit(**HOT_EXACT)
def _half_bits(x):
    """Bits of the float16 nearest to the float32 with bits ``x`` (uint32)."""
    sign = (x >> 16) & 0x8000
    e = (x >> 23) & 0xFF
    m = x & 0x7FFFFF
    if e == 0xFF:  # inf or NaN (NaN keeps the top of its payload, stays a NaN)
        h = 0x7C00 + (m >> 13)
        if m != 0 and h == 0x7C00:
            h += 1
        return sign | h
    E = np.int64(e) - 112  # float16 biased exponent
    if E >= 31:
        return sign | 0x7C00
    if E <= 0:  # float16 subnormal or zero
        if E < -10:
            return sign
        m24 = m | 0x800000
        shift = 14 - E
        hm = m24 >> shift
        rem = m24 & ((np.uint32(1) << shift) - 1)
        half = np.uint32(1) << (shift - 1)
        if rem > half or (rem == half and (hm & 1)):
            hm += 1
        return sign | hm
    h = (np.uint32(E) << 10) | (m >> 13)
    rem = m & 0x1FFF
    if rem > 0x1000 or (rem == 0x1000 and (h & 1)):
        h += 1  # a carry into the exponent is right, up to inf
    return sign | h


@njit(parallel=True, cache=True)
def _cast_stats(src, bits, out_bits, half, part):
    """Per chunk: min, max, non-NaN count, inf in source, overflow to inf."""
    n = src.shape[0]
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        lo, hi = np.inf, -np.inf
        count = 0
        src_inf = 0
        overflow = 0
        for i in range(c * _CHUNK, min(n, c * _CHUNK + _CHUNK)):
            v = src[i]
            if v == v:
                count += 1
                if v < lo:
                    lo = v
                if v > hi:
                    hi = v
                if v == np.inf or v == -np.inf:
                    src_inf = 1
            if half:
                h = _half_bits(bits[i])
                out_bits[i] = h
                if (h & 0x7FFF) == 0x7C00 and not (v == np.inf or v == -np.inf):
                    overflow = 1
        part[c, 0] = lo
        part[c, 1] = hi
        part[c, 2] = count
        part[c, 3] = src_inf
        part[c, 4] = overflow


def cast_with_stats(values: np.ndarray, dtype: str):
    """Cast float32 ``values`` to ``dtype`` and reduce them in the same pass.

    Parameters
    ----------
    values : (...) float32
    dtype : {"float32", "float16"}

    Returns
    -------
    out : (...) ``dtype``
        ``values`` itself for float32 (no copy).
    stats : dict
        ``min``, ``max`` (of the source, NaN ignored; ``inf`` when empty),
        ``count`` (non-NaN), ``inf`` (the source has an infinity) and
        ``overflow`` (a finite value became an infinity).
    """
    v = np.ascontiguousarray(values, np.float32)
    flat = v.reshape(-1)
    half = np.dtype(dtype) == np.float16
    out = np.empty(v.shape, np.float16) if half else v
    n_chunks = max(1, -(-flat.size // _CHUNK))
    part = np.empty((n_chunks, 5))
    part[:, 0], part[:, 1], part[:, 2:] = np.inf, -np.inf, 0
    _cast_stats(flat, flat.view(np.uint32), out.reshape(-1).view(np.uint16) if half
                else np.empty(0, np.uint16), half, part)
    stats = {"min": float(part[:, 0].min()), "max": float(part[:, 1].max()),
             "count": int(part[:, 2].sum()), "inf": bool(part[:, 3].any()),
             "overflow": bool(part[:, 4].any())}
    return out, stats
