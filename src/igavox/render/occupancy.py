"""Block occupancy for empty-space skipping (numba), one classification per frame and view.

Block b holds the samples whose padded lower corner lies in [B b, B b + B); they read
voxels [B b, B b + B].  The block's window is one voxel wider on each side,
[B b - 1, B b + B + 1], so that a sample assigned to a neighbouring block by rounding
at a block face is still covered.  The window is reduced axis by axis (x, then y per
z plane, then z), so each voxel is read about (B + 3) / B times, not ((B + 3) / B)^3.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .kernels import BLOCK, _imax, _imin

__all__ = ["block_occupancy", "BLOCK"]


@njit(cache=True)
def _occ_plane(vol, lab, vis, labels_view, k, lo, hi, nan):
    """Window reductions over x and y of padded plane ``k``: lo, hi, nan[k] (BY, BX)."""
    B = BLOCK
    if labels_view:
        Yp, Xp = lab.shape[1], lab.shape[2]
    else:
        Yp, Xp = vol.shape[1], vol.shape[2]
    BY, BX = lo.shape[1], lo.shape[2]
    rlo = np.empty((Yp, BX), np.float32)
    rhi = np.empty((Yp, BX), np.float32)
    rnan = np.empty((Yp, BX), np.uint8)
    for j in range(Yp):
        for bx in range(BX):
            a, e = _imax(bx * B - 1, 0), _imin(bx * B + B + 2, Xp)
            mn, mx, nn = np.float32(np.inf), np.float32(-np.inf), 0
            for i in range(a, e):
                if labels_view:
                    if vis[lab[k, j, i]]:
                        mn, mx = np.float32(0.0), np.float32(0.0)
                    else:
                        nn = 1
                else:
                    v = vol[k, j, i]
                    if v == v:
                        mn, mx = min(mn, v), max(mx, v)
                    else:
                        nn = 1
            rlo[j, bx], rhi[j, bx], rnan[j, bx] = mn, mx, nn
    for by in range(BY):
        a, e = _imax(by * B - 1, 0), _imin(by * B + B + 2, Yp)
        for bx in range(BX):
            mn, mx, nn = np.float32(np.inf), np.float32(-np.inf), 0
            for j in range(a, e):
                mn, mx = min(mn, rlo[j, bx]), max(mx, rhi[j, bx])
                nn |= rnan[j, bx]
            lo[k, by, bx], hi[k, by, bx], nan[k, by, bx] = mn, mx, nn


@njit(cache=True)
def _occ_slab(lo, hi, nan, labels_view, tf, vmin, inv, out, bz):
    """Reduce planes [B bz - 1, B bz + B + 1] and classify the blocks of slab ``bz``."""
    B = BLOCK
    Zp = lo.shape[0]
    BY, BX = out.shape[1], out.shape[2]
    a, e = _imax(bz * B - 1, 0), _imin(bz * B + B + 2, Zp)
    for by in range(BY):
        for bi in range(BX):
            mn, mx, nn = np.inf, -np.inf, 0
            for k in range(a, e):
                mn, mx = min(mn, lo[k, by, bi]), max(mx, hi[k, by, bi])
                nn |= nan[k, by, bi]
            hit = 0
            if mx >= mn:
                if labels_view:
                    hit = 1
                else:
                    # drawn only if the table has opacity somewhere over [mn, mx]
                    i0 = _imin(int(255.0 * min(max((mn - vmin) * inv, 0.0), 1.0)), 254)
                    i1 = _imin(int(math.ceil(255.0 * min(max((mx - vmin) * inv, 0.0),
                                                         1.0))), 255)
                    for i in range(i0, _imax(i1, i0 + 1) + 1):
                        if tf[i, 3] > 0.0:
                            hit = 1
                            break
            out[bz, by, bi] = 2 if hit and nn == 0 and not labels_view else hit


@njit(cache=True, parallel=True)
def block_occupancy(vol, lab, vis, labels_view, tf, vmin, vmax, out):
    """Classify the ``BLOCK``^3 blocks of the padded arrays for empty-space skipping.

    ``out`` (ceil(Zp/B), ceil(Yp/B), ceil(Xp/B)) uint8 gets 0 where no
    sample of the block can have opacity, 1 where one can, 2 where one can
    and every voxel of the block's window is finite (field view).  A field
    block is drawn when the table's opacity is not zero somewhere over the
    range of the finite values of its window (a sample's value is a convex
    combination of them); a label block when a drawn patch is in its window.
    """
    Zp = lab.shape[0] if labels_view else vol.shape[0]
    BY, BX = out.shape[1], out.shape[2]
    lo = np.empty((Zp, BY, BX), np.float32)
    hi = np.empty((Zp, BY, BX), np.float32)
    nan = np.empty((Zp, BY, BX), np.uint8)
    for k in prange(Zp):
        _occ_plane(vol, lab, vis, labels_view, k, lo, hi, nan)
    inv = 1.0 / (vmax - vmin)
    for bz in prange(out.shape[0]):
        _occ_slab(lo, hi, nan, labels_view, tf, vmin, inv, out, bz)
