"""Quantized field volumes for transfer to the viewer (8 or 16 bit over a fixed range).

Code 0 means "no value" (NaN: outside the model); codes 1 .. 2^bits - 1 map
linearly onto ``[vmin, vmax]`` (the store's global range of the field, so a
frame's codes do not change when the view's range does).  docs/view.md.
"""

from __future__ import annotations

import numpy as np

from ..errors import IgavoxError

__all__ = ["quantize", "dequantize"]


def _levels(bits: int) -> int:
    if bits not in (8, 16):
        raise IgavoxError(f"quantize: bits must be 8 or 16, not {bits!r}")
    return (1 << bits) - 2          # steps between code 1 (vmin) and the top code (vmax)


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
    L = _levels(bits)
    if not vmax > vmin:
        raise IgavoxError(f"quantize: range [{vmin}, {vmax}] is empty")
    v = np.asarray(values, dtype=np.float64)
    x = (np.clip(v, vmin, vmax) - vmin) / (vmax - vmin)
    with np.errstate(invalid="ignore"):
        q = np.floor(x * L + 0.5) + 1.0
    q = np.where(np.isnan(v), 0.0, q)
    return q.astype(np.uint8 if bits == 8 else np.uint16)


def dequantize(codes, vmin: float, vmax: float, *, bits: int = 16) -> np.ndarray:
    """float32 values of codes: NaN for 0, else ``vmin + (q - 1) / L * (vmax - vmin)``."""
    L = _levels(bits)
    q = np.asarray(codes).astype(np.float64)
    v = vmin + (q - 1.0) / L * (vmax - vmin)
    return np.where(q == 0, np.nan, v).astype(np.float32)
