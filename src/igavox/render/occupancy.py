"""Block occupancy for empty-space skipping (numba), one classification per frame and view.

Block b holds the samples whose padded lower corner lies in [B b, B b + B) along each
axis; they read voxels [B b, B b + B], the block's window.  The window is reduced
axis by axis (z element-wise over planes, then y over rows, then x), so each voxel
is read about (B + 1) / B times, not ((B + 1) / B)^3, and the first, costly pass
is contiguous and vectorized.  The same pass writes the padded copy of the field
that the ray caster samples: the volume goes through memory once per frame, not
twice (a separate copy and table were a fifth of an 800x600 frame).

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

from ..jit import TASK
from .kernels import BLOCK   # what raycast passes as ``B``
from .sampling import imax, imin

__all__ = ["block_occupancy", "BLOCK"]


@njit(cache=True, error_model="numpy")
def _classify(tf, vmin, inv, labels_view, mn, mx, nn):
    """A block's code (0 drawn, 1 drawn and finite, 255 empty) from its window's finite
    range ``[mn, mx]`` (empty when ``mx < mn``) and whether the window holds a NaN
    (``nn``); the label view's drawn blocks are 0 (it samples no field)."""
    if not mx >= mn:
        return 255
    if labels_view:
        return 0
    # drawn only if the table has opacity somewhere over [mn, mx]
    i0 = imin(int(255.0 * min(max((mn - vmin) * inv, 0.0), 1.0)), 254)
    i1 = imin(int(math.ceil(255.0 * min(max((mx - vmin) * inv, 0.0), 1.0))), 255)
    for i in range(i0, imax(i1, i0 + 1) + 1):
        if tf[i, 3] > 0.0:
            return 0 if nn else 1
    return 255


@njit(**TASK)
def _prep_slabs(src, lab, vis, labels_view, vol, B, tf, vmin, inv, out, bz0, bz1):
    """Block slabs ``bz0 .. bz1 - 1``: the padded copy of the field and the blocks' codes,
    in one pass over the unpadded volume (the GIL released: threads run disjoint slabs).

    Slab ``bz`` reads source planes ``[B bz - p, B bz + B - p]`` (its blocks' windows,
    padded index = source index + p) and writes the planes it owns, all but the last
    (the next slab's first), into ``vol``: every plane is written once.  Reductions
    go z (element-wise over whole planes: contiguous, vectorized), then y (element-wise
    over rows), then x (the windows of one reduced row), so the costly first pass is
    one read per voxel and a quarter more.  A window that reaches into the padding
    holds a NaN (field) or an undrawn label 0.  Field view: ``src`` is the unpadded
    field (``p = 1``).  Label view: ``lab`` is the padded labels (``p = 0``), a voxel
    counts as finite where its patch is drawn, and ``vol`` is not written.
    """
    Z, Y, X = (lab.shape if labels_view else src.shape)
    p = 0 if labels_view else 1
    BY, BX = out.shape[1], out.shape[2]
    inf, ninf = np.float32(np.inf), np.float32(-np.inf)
    zero = np.float32(0.0)
    lo = np.empty((Y, X), np.float32)
    hi = np.empty((Y, X), np.float32)
    nn = np.empty((Y, X), np.uint8)
    rlo = np.empty(X, np.float32)
    rhi = np.empty(X, np.float32)
    rnn = np.empty(X, np.uint8)
    for bz in range(bz0, bz1):
        # (loops rather than slice assignments, here and below: those cost seconds of
        # compile time)
        for y in range(Y):
            for x in range(X):
                lo[y, x], hi[y, x], nn[y, x] = inf, ninf, 0
        for k in range(imax(B * bz - p, 0), imin(B * bz + B - p + 1, Z)):
            own = k < B * bz + B - p and not labels_view
            for y in range(Y):
                l, h, n = lo[y], hi[y], nn[y]
                if labels_view:
                    lr = lab[k, y]
                    for x in range(X):
                        f = vis[lr[x]] != 0
                        l[x] = min(l[x], zero if f else inf)
                        h[x] = max(h[x], zero if f else ninf)
                        n[x] |= not f
                    continue
                sr = src[k, y]
                if own:
                    vr = vol[k + 1, y + 1]
                    for x in range(X):
                        vr[x + 1] = sr[x]
                for x in range(X):
                    # selects, not branches: NaN voxels at the model's surface are
                    # frequent and unpredictable
                    v = sr[x]
                    f = v == v
                    w = v if f else inf
                    l[x] = w if w < l[x] else l[x]
                    w = v if f else ninf
                    h[x] = w if w > h[x] else h[x]
                    n[x] |= not f
        ez = B * bz - p < 0 or B * bz + B - p >= Z        # the window reaches the padding
        for by in range(BY):
            e0 = 1 if ez or B * by - p < 0 or B * by + B - p >= Y else 0
            for x in range(X):
                rlo[x], rhi[x], rnn[x] = inf, ninf, e0
            for y in range(imax(B * by - p, 0), imin(B * by + B - p + 1, Y)):
                l, h, n = lo[y], hi[y], nn[y]
                for x in range(X):
                    rlo[x] = l[x] if l[x] < rlo[x] else rlo[x]
                    rhi[x] = h[x] if h[x] > rhi[x] else rhi[x]
                    rnn[x] |= n[x]
            for bx in range(BX):
                mn, mx = inf, ninf
                e = B * bx - p < 0 or B * bx + B - p >= X
                for x in range(imax(B * bx - p, 0), imin(B * bx + B - p + 1, X)):
                    mn, mx = min(mn, rlo[x]), max(mx, rhi[x])
                    e |= rnn[x] != 0
                out[bz, by, bx] = _classify(tf, vmin, inv, labels_view, mn, mx, e)


@njit(cache=True, inline="always")
def _min3(row, i):
    """Minimum of ``row[i - 1 : i + 2]`` (inside the row)."""
    m = row[i]
    if i > 0 and row[i - 1] < m:
        m = row[i - 1]
    if i + 1 < row.shape[0] and row[i + 1] < m:
        m = row[i + 1]
    return m


@njit(cache=True, error_model="numpy")
def _skip_codes(occ):
    """Distances of the empty blocks, in place: the ray caster's codes.

    ``occ`` holds 0 (drawn, NaN-aware sampling), 1 (drawn, all finite) and 255
    (empty).  An empty block becomes ``1 + d`` with ``d`` its chessboard
    distance (in blocks, at most 254) to the nearest drawn block, by the
    two-pass chamfer transform with the 26-neighbourhood (exact for the
    chessboard metric).  A neighbour's candidate ``2 if e <= 1 else e + 1``
    grows with its code ``e``, so a block takes the smallest code of the 13
    neighbours already visited and converts it once.  Twelve of them are in
    the previous plane and row, final before the row starts: their minimum is
    taken for the whole row first (element-wise, no dependency between
    blocks), which leaves one serial step per block, the neighbour before it
    in the row.
    """
    BZ, BY, BX = occ.shape
    t = np.empty(BX, np.uint8)
    pm = np.empty(BX, np.uint8)
    for sweep in range(2):                          # forward, then backward raster order
        sg = 1 if sweep == 0 else -1
        for kk in range(BZ):
            k = kk if sweep == 0 else BZ - 1 - kk
            for jj in range(BY):
                j = jj if sweep == 0 else BY - 1 - jj
                for i in range(BX):
                    t[i] = 255
                a = k - sg
                if 0 <= a < BZ:
                    for b in range(imax(j - 1, 0), imin(j + 2, BY)):
                        r = occ[a, b]
                        for i in range(BX):
                            t[i] = r[i] if r[i] < t[i] else t[i]
                # the previous plane's 3 x 3 windows (a row of minima over 3 columns) ...
                for i in range(BX):
                    pm[i] = _min3(t, i)
                # ... and the previous row's 3 neighbours
                b = j - sg
                if 0 <= b < BY:
                    r = occ[k, b]
                    for i in range(BX):
                        m = _min3(r, i)
                        pm[i] = m if m < pm[i] else pm[i]
                row = occ[k, j]
                for ii in range(BX):
                    i = ii if sweep == 0 else BX - 1 - ii
                    d = row[i]
                    if d <= 1:
                        continue
                    m = pm[i]
                    q = i - sg
                    if 0 <= q < BX and row[q] < m:
                        m = row[q]
                    c = 2 if m <= 1 else imin(m + 1, 255)
                    if c < d:
                        row[i] = c


def block_occupancy(src, lab, vis, labels_view, vol, B, tf, vmin, vmax, out):
    """The ray caster's table of the ``B``^3 blocks of the padded arrays (empty-space
    skipping); in the field view also the padded copy of the field, in the same pass.

    Parameters
    ----------
    src : (Z, Y, X) float32
        The field, C-contiguous (field view; a dummy in the label view).
    lab : (Z+2, Y+2, X+2) uint32
        The padded labels (label view; a dummy otherwise).
    vis : (n + 1,) uint8
        1 where a label is drawn.
    labels_view : bool
    vol : (Z+2, Y+2, X+2) float32
        The padded field: its interior is written (field view), its border is NaN.
    B : int
        The ray caster's :data:`igavox.render.kernels.BLOCK` (an argument, not a
        global here: numba's cache would not see a change of a global imported
        from another module).
    tf : (256, 4) float32
        The transfer function's table.
    vmin, vmax : float
        Its range.
    out : (ceil(Zp/B), ceil(Yp/B), ceil(Xp/B)) uint8
        Gets, per block: 0 where a sample can have opacity, 1 where one can and
        every voxel of the block's window is finite (field view: plain trilinear
        there), ``1 + d`` where none can, ``d`` the chessboard distance in blocks
        to the nearest drawn one (so a ray can jump out of the cube of
        ``2 d - 1`` blocks a side around it).  A field block is drawn when the
        table's opacity is not zero somewhere over the range of the finite
        values of its window (a sample's value is a convex combination of
        them); a label block when a drawn patch is in its window.
    """
    from ..threads import run_chunks
    inv = 1.0 / (vmax - vmin)
    run_chunks(lambda a, b: _prep_slabs(src, lab, vis, labels_view, vol, B, tf, vmin, inv, out,
                                        a, b), out.shape[0], 2)
    _skip_codes(out)
