"""Numba kernels of the watertight intersection: rasterize and refine.

The faces are tessellated by :mod:`igavox.voxelize.intersect.tessellate`.

* **Rasterization.**  Vertices are snapped to a fixed-point grid (``FIX``
  units per voxel, int64, ray centres at ``FIX * i + FIX / 2``) and tested with
  integer edge functions and a top-left rule.  The rule is the symbolic
  perturbation of the sample point by ``(+e, -e^2)``: a ray through an edge or
  vertex shared by triangles of a closed mesh is counted as if it passed beside
  it, so it hits exactly the triangles a generic ray would (one of two
  neighbours, both or neither of a silhouette fold), and zero-area triangles
  are never hit.
* **Refinement.**  Each hit solves ``(X - p_c W, Y - q_c W) = 0`` for the face
  parameters by Newton from the barycentric seed; the crossing keeps the
  triangle's depth and gets ``FLAG_UNCONVERGED`` if Newton fails, leaves the
  triangle's parameter box dilated by its own size, or converges outside the
  face (a root of the face's polynomial extension: near silhouette folds its
  depth can be far off).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ...threads import chunk_tasks

from ...jit import HOT_EXACT, TASK
from .crossings import FLAG_UNCONVERGED
from .newton import eval_face
from .tessellate import FIX

__all__ = ["FIX", "raster_count", "raster_fill", "raster_count_face", "raster_fill_face",
           "W_COUNTERS"]

#: Columns of the per-face counters of :func:`raster_fill`: hits, surface
#: evaluations, unconverged hits.
W_COUNTERS = 3
#: Faces per parallel work item (scratch buffers are allocated per item).
_CHUNK = 64
#: Refined roots may lie this far outside [0, 1]^2 (then they are clamped).
_UV_MARGIN = 1e-9


@njit(cache=True)
def _top_left(ax, ay, bx, by):
    dy = by - ay
    return dy < 0 or (dy == 0 and bx - ax < 0)


@njit(cache=True)
def _edge(ax, ay, bx, by, px, py):
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@njit(cache=True)
def _covers(x0, y0, x1, y1, x2, y2, px, py):
    """Top-left coverage of a counter-clockwise fixed-point triangle; returns (hit, w0, w1, w2)."""
    w0 = _edge(x1, y1, x2, y2, px, py)
    if w0 < 0 or (w0 == 0 and not _top_left(x1, y1, x2, y2)):
        return False, w0, w0, w0
    w1 = _edge(x2, y2, x0, y0, px, py)
    if w1 < 0 or (w1 == 0 and not _top_left(x2, y2, x0, y0)):
        return False, w0, w1, w1
    w2 = _edge(x0, y0, x1, y1, px, py)
    if w2 < 0 or (w2 == 0 and not _top_left(x0, y0, x1, y1)):
        return False, w0, w1, w2
    return True, w0, w1, w2


@njit(cache=True)
def _tri_setup(TRI, c, VX, VY, na, nb):
    """Counter-clockwise vertex order, signed area sign and ray ranges of a triangle."""
    a = TRI[c, 0]
    b = TRI[c, 1]
    d = TRI[c, 2]
    area = (VX[b] - VX[a]) * (VY[d] - VY[a]) - (VY[b] - VY[a]) * (VX[d] - VX[a])
    sgn = 1
    if area < 0:
        b, d = d, b
        area = -area
        sgn = -1
    half = FIX // 2
    xmin = min(VX[a], min(VX[b], VX[d]))
    xmax = max(VX[a], max(VX[b], VX[d]))
    ymin = min(VY[a], min(VY[b], VY[d]))
    ymax = max(VY[a], max(VY[b], VY[d]))
    ia0 = max((xmin - half + FIX - 1) // FIX, 0)
    ia1 = min((xmax - half) // FIX, na - 1)
    ib0 = max((ymin - half + FIX - 1) // FIX, 0)
    ib1 = min((ymax - half) // FIX, nb - 1)
    return a, b, d, area, sgn, ia0, ia1, ib0, ib1


@njit(parallel=True, cache=True)
def raster_count(tptr, TRI, VX, VY, na, nb, counts):
    """Counting pass: covered ray centres per face (zero-area triangles skipped).

    Parameters
    ----------
    tptr : (n + 1,) int64
    TRI : (T, 3) int64
    VX, VY : (V,) int64
    na, nb : int
    counts : (n,) int64
        Output.
    """
    for x in prange(tptr.shape[0] - 1):
        counts[x] = raster_count_face(x, tptr, TRI, VX, VY, na, nb)


@njit(**HOT_EXACT)
def raster_count_face(x, tptr, TRI, VX, VY, na, nb):
    """Covered ray centres of face ``x`` (shared by the CPU and CUDA kernels)."""
    cnt = 0
    for c in range(tptr[x], tptr[x + 1]):
        a, b, d, area, sgn, ia0, ia1, ib0, ib1 = _tri_setup(TRI, c, VX, VY, na, nb)
        if area == 0:
            continue
        for ia in range(ia0, ia1 + 1):
            px = FIX * ia + FIX // 2
            for ib in range(ib0, ib1 + 1):
                py = FIX * ib + FIX // 2
                hit, _w0, _w1, _w2 = _covers(VX[a], VY[a], VX[b], VY[b], VX[d], VY[d],
                                             px, py)
                if hit:
                    cnt += 1
    return cnt


def raster_fill(nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor, oa, ob, h,
                na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent, o_flag, counters):
    """Hits with Newton refinement on the true face.

    Parameters
    ----------
    nets : (F, A, B, 4) float64
    faces : (n,) int64
    tptr, TRI, VX, VY, VZ, VS, VT
        Tessellation from :func:`face_build`.
    offsets : (n,) int64
        First output slot of each face (sizes from :func:`raster_count`).
    factor : (n,) float64
        ``side sign * orientation * axis parity``: a triangle whose projection
        is counter-clockwise (``+1``) enters the patch when ``factor < 0``.
    oa, ob, h, na, nb
        Ray grid.
    eps : float
        Newton tolerance on the projected distance.
    max_iter : int
        Newton iterations per hit.
    o_ray : (H,) int64; o_t, o_ttri : (H,) float64; o_uv : (H, 2) float64;
    o_ent : (H,) bool; o_flag : (H,) uint8
        Outputs (``o_t`` refined, ``o_ttri`` the triangle's depth).
    counters : (n, W_COUNTERS) int64
        Output.
    """
    chunk_tasks(_raster_fill_task, faces.shape[0], _CHUNK, nets, faces, tptr, TRI, VX, VY, VZ,
                VS, VT, offsets, factor, oa, ob, h, na, nb, eps, max_iter, o_ray, o_t, o_ttri,
                o_uv, o_ent, o_flag, counters)


@njit(**TASK)
def _raster_fill_task(c0, c1, nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor, oa,
                      ob, h, na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent, o_flag,
                      counters):
    """:func:`raster_fill` of chunks ``c0 .. c1 - 1`` (threads over nogil calls, not a parfor:
    a third less cold compile)."""
    A = nets.shape[1]
    B = nets.shape[2]
    n_items = faces.shape[0]
    for chunk in range(c0, c1):
        Bs = np.empty(A)
        dBs = np.empty(A)
        Bt = np.empty(B)
        dBt = np.empty(B)
        ev = np.empty(12)
        for x in range(chunk * _CHUNK, min(n_items, (chunk + 1) * _CHUNK)):
            raster_fill_face(x, nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor,
                             oa, ob, h, na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent,
                             o_flag, counters, Bs, dBs, Bt, dBt, ev)


@njit(**HOT_EXACT)  # no FMA contraction: the crossings stay bit for bit
def raster_fill_face(x, nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor, oa, ob, h,
                     na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent, o_flag, counters,
                     Bs, dBs, Bt, dBt, ev):
    """:func:`raster_fill` of face ``x`` (shared by the CPU and CUDA kernels).

    Scratch: ``Bs``, ``dBs`` (A,), ``Bt``, ``dBt`` (B,) for the face's degrees + 1,
    ``ev`` (12,).
    """
    f = faces[x]
    w = offsets[x]
    n_ev = 0
    n_bad = 0
    for c in range(tptr[x], tptr[x + 1]):
        a, b, d, area, sgn, ia0, ia1, ib0, ib1 = _tri_setup(TRI, c, VX, VY, na, nb)
        if area == 0:
            continue
        ent = factor[x] * sgn < 0.0
        smin = min(VS[a], min(VS[b], VS[d]))
        smax = max(VS[a], max(VS[b], VS[d]))
        tmin = min(VT[a], min(VT[b], VT[d]))
        tmax = max(VT[a], max(VT[b], VT[d]))
        dil = max(smax - smin, tmax - tmin)
        inv = 1.0 / area
        for ia in range(ia0, ia1 + 1):
            px = FIX * ia + FIX // 2
            pc = oa + (ia + 0.5) * h
            for ib in range(ib0, ib1 + 1):
                py = FIX * ib + FIX // 2
                hit, w0, w1, w2 = _covers(VX[a], VY[a], VX[b], VY[b], VX[d], VY[d],
                                          px, py)
                if not hit:
                    continue
                qc = ob + (ib + 0.5) * h
                l0 = w0 * inv
                l1 = w1 * inv
                l2 = 1.0 - l0 - l1
                zt = l0 * VZ[a] + l1 * VZ[b] + l2 * VZ[d]
                s = l0 * VS[a] + l1 * VS[b] + l2 * VS[d]
                t = l0 * VT[a] + l1 * VT[b] + l2 * VT[d]
                s0 = s
                t0 = t
                ok = False
                z = zt
                for _it in range(max_iter + 1):
                    eval_face(nets, f, s, t, Bs, dBs, Bt, dBt, ev)
                    n_ev += 1
                    W = ev[3]
                    if not W > 0.0:
                        break
                    F1 = ev[0] - pc * W
                    F2 = ev[1] - qc * W
                    if math.sqrt(F1 * F1 + F2 * F2) <= eps * W:
                        # a root of the face's extension beyond [0, 1]^2 is not a
                        # crossing of this face (near folds its depth is far off)
                        ok = -_UV_MARGIN <= s <= 1.0 + _UV_MARGIN and \
                            -_UV_MARGIN <= t <= 1.0 + _UV_MARGIN
                        z = ev[2] / W
                        break
                    if _it == max_iter:
                        break
                    J11 = ev[4] - pc * ev[7]
                    J12 = ev[8] - pc * ev[11]
                    J21 = ev[5] - qc * ev[7]
                    J22 = ev[9] - qc * ev[11]
                    det = J11 * J22 - J12 * J21
                    if det == 0.0 or not math.isfinite(det):
                        break
                    s -= (F1 * J22 - F2 * J12) / det
                    t -= (J11 * F2 - J21 * F1) / det
                    if not (smin - dil <= s <= smax + dil
                            and tmin - dil <= t <= tmax + dil):
                        break
                o_ray[w] = ia * nb + ib
                o_ttri[w] = zt
                o_ent[w] = ent
                if ok:
                    o_t[w] = z
                    o_uv[w, 0] = min(max(s, 0.0), 1.0)
                    o_uv[w, 1] = min(max(t, 0.0), 1.0)
                    o_flag[w] = 0
                else:
                    o_t[w] = zt
                    o_uv[w, 0] = min(max(s0, 0.0), 1.0)
                    o_uv[w, 1] = min(max(t0, 0.0), 1.0)
                    o_flag[w] = FLAG_UNCONVERGED
                    n_bad += 1
                w += 1
    counters[x, 0] = w - offsets[x]
    counters[x, 1] = n_ev
    counters[x, 2] = n_bad
