"""The viewer's volume payloads: their format, the coarser field levels, the occupancy.

The quantized field itself is :func:`igavox.viewer.data.pack_field`.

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

import numpy as np
from numba import njit

__all__ = ["coarsen", "occupancy", "BLOCK", "BRICK", "BRICK_SIZES", "BRICK_MIN_EDGE"]

BLOCK = 8                 # occupancy block edge in voxels
#: the default field brick edge in voxels, without its apron (:mod:`.bricks`)
BRICK = 64
#: the brick edges a request may ask for (multiples of the occupancy block: a
#: brick's emptiness is read off the occupancy grid)
BRICK_SIZES = (8, 16, 32, 64)
#: the smallest grid edge (voxels, shortest axis) the viewer draws through bricks
BRICK_MIN_EDGE = 256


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
    n = tuple(k - 2 for k in payload.shape[:3])
    shape = tuple(-(-k // f) for k in n)
    out = np.zeros((shape[0] + 2, shape[1] + 2, shape[2] + 2, 2), payload.dtype)
    if payload.dtype == np.uint8 and payload.flags.c_contiguous:
        # one pass over the frame (the f**3 strided sums took 1.7 s of a 512R frame)
        _coarsen_codes(payload, f, np.zeros(shape + (2,), np.uint32), out)
        return out
    inner = payload[1:-1, 1:-1, 1:-1]
    acc = np.zeros(shape + (2,), np.uint32 if payload.dtype == np.uint8 else np.float32)
    for a in range(f):          # the f**3 strided sub-grids: one pass each, no copies
        for b in range(f):
            for c in range(f):
                part = inner[a::f, b::f, c::f]
                acc[:part.shape[0], :part.shape[1], :part.shape[2]] += part
    if payload.dtype == np.uint8:
        out[1:-1, 1:-1, 1:-1] = (acc + (f ** 3 // 2)) // (f ** 3)   # rounded mean
    else:
        out[1:-1, 1:-1, 1:-1] = acc / np.float32(f ** 3)
    return out


@njit(cache=True, nogil=True)
def _coarsen_codes(payload, f, acc, out):
    """:func:`coarsen` of a uint8 payload: block sums into ``acc`` (uint32, no
    overflow), then the rounded means into ``out``'s inside (its border stays 0)."""
    Z, Y, X = payload.shape[0] - 2, payload.shape[1] - 2, payload.shape[2] - 2
    for z in range(Z):
        zz = z // f
        for y in range(Y):
            yy = y // f
            for x in range(X):
                xx = x // f
                acc[zz, yy, xx, 0] += payload[z + 1, y + 1, x + 1, 0]
                acc[zz, yy, xx, 1] += payload[z + 1, y + 1, x + 1, 1]
    n = f * f * f
    half = n // 2
    for z in range(acc.shape[0]):
        for y in range(acc.shape[1]):
            for x in range(acc.shape[2]):
                for c in range(2):
                    out[z + 1, y + 1, x + 1, c] = (acc[z, y, x, c] + half) // n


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
