"""Block occupancy for empty-space skipping (numba), one classification per frame and view.

Block b holds the samples whose padded lower corner lies in [B b, B b + B) along each
axis; they read voxels [B b, B b + B], the block's window.  The window is reduced
axis by axis (x, then y per z plane, then z), so each voxel is read about (B + 1) / B
times, not ((B + 1) / B)^3.

The ray caster finds a sample's block from the sample's own corner, so the
classification is exact there.  Where it jumps over empty blocks, a sample on
the far side of the jump's exit face can be misplaced by rounding (~1e-10
voxel); such a sample's trilinear weights on voxels outside the empty
windows are that small too, so it is empty all the same (weight < 0.5) or
its opacity is off by that much: nothing a picture shows.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kernels import BLOCK, _imax, _imin   # BLOCK: what raycast passes as ``B``

__all__ = ["block_occupancy", "BLOCK"]


@njit(cache=True, error_model="numpy")
def _occ_plane(vol, lab, vis, labels_view, B, k, lo, hi, nan, kk):
    """Window reductions over x and y of padded plane ``k`` into lo, hi, nan[kk] (BY, BX)."""
    if labels_view:
        Yp, Xp = lab.shape[1], lab.shape[2]
    else:
        Yp, Xp = vol.shape[1], vol.shape[2]
    BY, BX = lo.shape[1], lo.shape[2]
    rlo = np.empty((Yp, BX), np.float32)
    rhi = np.empty((Yp, BX), np.float32)
    rnan = np.empty((Yp, BX), np.uint8)
    inf, ninf = np.float32(np.inf), np.float32(-np.inf)
    for j in range(Yp):
        for bx in range(BX):
            a, e = bx * B, _imin(bx * B + B + 1, Xp)
            mn, mx, nn = inf, ninf, 0
            if labels_view:
                for i in range(a, e):
                    if vis[lab[k, j, i]]:
                        mn, mx = np.float32(0.0), np.float32(0.0)
                    else:
                        nn = 1
            else:
                for i in range(a, e):
                    # selects, not branches: NaN voxels at the model's surface are frequent
                    # and unpredictable
                    v = vol[k, j, i]
                    fin = v == v
                    mn = min(mn, v if fin else inf)
                    mx = max(mx, v if fin else ninf)
                    nn |= not fin
            rlo[j, bx], rhi[j, bx], rnan[j, bx] = mn, mx, nn
    for by in range(BY):
        a, e = by * B, _imin(by * B + B + 1, Yp)
        for bx in range(BX):
            mn, mx, nn = np.float32(np.inf), np.float32(-np.inf), 0
            for j in range(a, e):
                mn, mx = min(mn, rlo[j, bx]), max(mx, rhi[j, bx])
                nn |= rnan[j, bx]
            lo[kk, by, bx], hi[kk, by, bx], nan[kk, by, bx] = mn, mx, nn


@njit(cache=True, error_model="numpy")
def _occ_slab(vol, lab, vis, labels_view, B, tf, vmin, inv, out, bz):
    """Reduce planes [B bz, B bz + B] (x and y, then z) and classify the blocks of slab
    ``bz`` (the last plane is also the next slab's first: done twice, 1 / B more work,
    for one parallel loop instead of two)."""
    Zp = lab.shape[0] if labels_view else vol.shape[0]
    BY, BX = out.shape[1], out.shape[2]
    a, e = bz * B, _imin(bz * B + B + 1, Zp)
    lo = np.empty((e - a, BY, BX), np.float32)
    hi = np.empty((e - a, BY, BX), np.float32)
    nan = np.empty((e - a, BY, BX), np.uint8)
    for k in range(a, e):
        _occ_plane(vol, lab, vis, labels_view, B, k, lo, hi, nan, k - a)
    for by in range(BY):
        for bi in range(BX):
            mn, mx, nn = np.inf, -np.inf, 0
            for k in range(e - a):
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


@njit(cache=True, error_model="numpy")
def _skip_codes(occ):
    """Occupancy codes (0 empty, 1 drawn, 2 drawn and finite) -> the ray caster's codes.

    Drawn blocks become 0 (NaN-aware sampling) or 1 (all finite); an empty
    block becomes ``1 + d`` with ``d`` its chessboard distance (in blocks, at
    most 254) to the nearest drawn block, by the two-pass chamfer transform
    with the 26-neighbourhood (exact for the chessboard metric).
    """
    BZ, BY, BX = occ.shape
    for k in range(BZ):
        for j in range(BY):
            for i in range(BX):
                occ[k, j, i] = occ[k, j, i] - 1 if occ[k, j, i] else 255
    for sweep in range(2):                          # forward, then backward raster order
        sg = 1 if sweep == 0 else -1
        for kk in range(BZ):
            k = kk if sweep == 0 else BZ - 1 - kk
            for jj in range(BY):
                j = jj if sweep == 0 else BY - 1 - jj
                for ii in range(BX):
                    i = ii if sweep == 0 else BX - 1 - ii
                    d = occ[k, j, i]
                    if d <= 1:
                        continue
                    # the 13 neighbours already visited in this sweep's order
                    for dk in range(-1, 1):
                        for dj in range(-1, 2):
                            for di in range(-1, 2):
                                if dk == 0 and (dj > 0 or (dj == 0 and di >= 0)):
                                    continue
                                n, m, q = k + sg * dk, j + sg * dj, i + sg * di
                                if 0 <= n < BZ and 0 <= m < BY and 0 <= q < BX:
                                    e = occ[n, m, q]
                                    c = 2 if e <= 1 else _imin(e + 1, 255)
                                    if c < d:
                                        d = c
                    occ[k, j, i] = d


@njit(cache=True, nogil=True, error_model="numpy")
def _occ_slabs(vol, lab, vis, labels_view, B, tf, vmin, inv, out, bz0, bz1):
    """Slabs ``bz0 .. bz1 - 1`` (the GIL released: threads run disjoint ranges)."""
    for bz in range(bz0, bz1):
        _occ_slab(vol, lab, vis, labels_view, B, tf, vmin, inv, out, bz)


def block_occupancy(vol, lab, vis, labels_view, B, tf, vmin, vmax, out):
    """The ray caster's table of the ``B``^3 blocks of the padded arrays (empty-space skipping).

    ``B`` is the ray caster's :data:`igavox.render.kernels.BLOCK` (an
    argument, not a global here: numba's cache would not see a change of a
    global imported from another module).  ``out`` (ceil(Zp/B), ceil(Yp/B),
    ceil(Xp/B)) uint8 gets, per block: 0 where a sample can have opacity,
    1 where one can and every voxel of the block's window is finite (field
    view: plain trilinear there), ``1 + d`` where none can, ``d`` the
    chessboard distance in blocks to the nearest drawn one (so a ray can
    jump out of the cube of ``2 d - 1`` blocks a side around it).  A field
    block is drawn when the table's opacity is not zero somewhere over the
    range of the finite values of its window (a sample's value is a convex
    combination of them); a label block when a drawn patch is in its window.
    """
    from .parallel import run_chunks
    inv = 1.0 / (vmax - vmin)
    run_chunks(lambda a, b: _occ_slabs(vol, lab, vis, labels_view, B, tf, vmin, inv, out, a, b),
               out.shape[0], 2)
    _skip_codes(out)
