"""Certified tessellation of Bézier faces for the watertight intersection.

Coordinates are *ray coordinates* (see :mod:`igavox.voxelize.intersect.newton`): nets
``(w p, w q, w z, w)`` with ``p, q`` the cross axes and ``z`` the ray axis.

* **Chordal bounds** (:mod:`igavox.voxelize.intersect.chord_bounds`) of ``|S_ss|, |S_st|,
  |S_tt|`` over parameter rectangles.  For any parameter triangle whose
  vertices span ``(R_s, R_t)`` the linear interpolant of ``S`` at its vertices
  deviates from ``S`` (at equal parameters) by at most
  ``(M1 R_s^2 + 2 M2 R_s R_t + M3 R_t^2) / 8``: Taylor expansion with integral
  remainder about the point gives ``|L(p) - S(p)| <= 1/2 sum_i l_i Q(v_i - p)``
  with ``Q(d) = M1 d_s^2 + 2 M2 |d_s d_t| + M3 d_t^2``; bounding the cross term
  by ``a d_s^2 + d_t^2 / a`` makes ``Q`` diagonal, the barycentric sum becomes
  a variance (``<= R^2 / 4`` per parameter) and ``a = R_t / R_s`` is optimal.
* **Layout.**  A face has an interior grid ``Ns x Nt`` (vertices
  ``(i / Ns, j / Nt)``, ``0 < i < Ns``, ``0 < j < Nt``); its boundary ring
  carries the vertices of the four edges from the global edge table (counts
  chosen per edge from the edge's own curve bound, positions evaluated once per
  edge in a canonical direction), so neighbouring faces share bit-identical
  boundary vertices.  Ring and grid are joined by four zipper strips, which are
  certified with the bounds of the strip sub-patches (de Casteljau), doubling
  ``Ns, Nt`` until every triangle meets the tolerance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ...jit import TASK
from ...threads import chunk_tasks

from .chord_bounds import ceil_count, numerators, quick_bounds, scratch, tiled_bounds
from .newton import bernstein_d, eval_face

__all__ = ["FIX", "zip_extent", "face_plan", "edge_points", "face_build"]

#: Tiles per direction of the strip bounds.
_TILES = 2

#: Faces per parallel work item (scratch buffers are allocated per item).
_CHUNK = 64
#: Fixed-point units per voxel.
FIX = 256
_INF = np.inf


@njit(cache=True)
def zip_extent(m_o, N):
    """Largest along-edge parameter extent of the zipper triangles of one strip.

    The outer chain has ``m_o`` segments (vertices at ``i / m_o``), the inner
    chain the vertices ``j / N``, ``j = 1 .. N - 1``.
    """
    io = 0
    ii = 0
    m_i = N - 2
    ext = 0.0
    while io < m_o or ii < m_i:
        if ii == m_i or (io < m_o and (io + 1) * N <= (ii + 2) * m_o):
            lo = min(io / m_o, (ii + 1) / N)
            hi = max((io + 1) / m_o, (ii + 1) / N)
            io += 1
        else:
            lo = min(io / m_o, (ii + 1) / N)
            hi = max(io / m_o, (ii + 2) / N)
            ii += 1
        ext = max(ext, hi - lo)
    return ext


@njit(cache=True)
def _tri_bound(M1, M2, M3, Rs, Rt):
    return (M1 * Rs * Rs + 2.0 * M2 * Rs * Rt + M3 * Rt * Rt) / 8.0


@njit(cache=True)
def _strip_bounds(num, Ns, Nt, buf, out):
    """Bounds of the four strips ``(4, 3)``: bottom, right, top, left."""
    hs = 1.0 / Ns
    ht = 1.0 / Nt
    out[0, 0], out[0, 1], out[0, 2] = tiled_bounds(num, 0.0, 1.0, 0.0, ht, _TILES, 1, buf)
    out[1, 0], out[1, 1], out[1, 2] = tiled_bounds(num, 1.0 - hs, 1.0, 0.0, 1.0, 1, _TILES,
                                                    buf)
    out[2, 0], out[2, 1], out[2, 2] = tiled_bounds(num, 0.0, 1.0, 1.0 - ht, 1.0, _TILES, 1,
                                                    buf)
    out[3, 0], out[3, 1], out[3, 2] = tiled_bounds(num, 0.0, hs, 0.0, 1.0, 1, _TILES, buf)


@njit(cache=True)
def _plan_bound(Ns, Nt, ec, tiles, strips):
    """Largest triangle bound of a face layout and the direction to refine.

    ``tiles`` bounds the interior cells, ``strips[side]`` the zipper triangles
    of each side.  Returns ``(worst, refine_s, refine_t)``.
    """
    M1, M2, M3 = tiles
    hs = 1.0 / Ns
    ht = 1.0 / Nt
    worst = _tri_bound(M1, M2, M3, hs, ht)
    rs = M1 * hs * hs >= M3 * ht * ht
    rt = not rs
    for side in range(4):
        along_s = side % 2 == 0
        Ra = zip_extent(ec[side], Ns if along_s else Nt)
        a1, a2, a3 = strips[side, 0], strips[side, 1], strips[side, 2]
        if along_s:
            b = _tri_bound(a1, a2, a3, Ra, ht)
            coarse_edge = a1 * Ra * Ra >= a3 * ht * ht and Ra > 1.5 / ec[side]
        else:
            b = _tri_bound(a1, a2, a3, hs, Ra)
            coarse_edge = a3 * Ra * Ra >= a1 * hs * hs and Ra > 1.5 / ec[side]
        if b > worst:
            worst = b
            # refine along the strip while its zipper is coarser than the edge,
            # across it otherwise (a thinner strip sees a smaller local bound)
            rs = along_s == coarse_edge
            rt = not rs
    return worst, rs, rt


def face_plan(nets, faces, ecount, tol, nmax, Ns_out, Nt_out, ecnt, nvert, ntri, bound):
    """Interior grid per face so that every triangle is within ``tol`` of the face.

    Small faces take a quick path (the coarsest layout passes the cheap
    :func:`quick_bounds`); otherwise the tight bounds are taken per quarter of
    the face and per strip, and the grid is doubled in the direction that
    needs it until every triangle passes.

    Parameters
    ----------
    nets : (F, A, B, 4) float64
    faces : (n,) int64
    ecount : (n, 4) int64
        Segments of the face's edges ``t = 0``, ``s = 1``, ``t = 1``, ``s = 0``;
        ``-1`` for a collapsed edge (one point), which takes the face's own
        count along it.
    tol : float
        Chordal tolerance (world units).
    nmax : int
        Largest grid count per direction.
    Ns_out, Nt_out : (n,) int64
        Output: interior grid counts.
    ecnt : (n, 4) int64
        Output: segments actually used on each side.
    nvert, ntri : (n,) int64
        Output: vertices and triangles of the face.
    bound : (n,) float64
        Output: the certified chordal bound reached (``> tol`` only when
        ``nmax`` capped the grid).
    """
    # threads over nogil calls, not a parfor: a third less cold compile (23 s -> 15 s)
    chunk_tasks(_face_plan_task, faces.shape[0], _CHUNK, nets, faces, ecount, tol, nmax,
                Ns_out, Nt_out, ecnt, nvert, ntri, bound)


@njit(**TASK)
def _face_plan_task(c0, c1, nets, faces, ecount, tol, nmax, Ns_out, Nt_out, ecnt, nvert, ntri,
                    bound):
    """:func:`face_plan` of chunks ``c0 .. c1 - 1``."""
    n_items = faces.shape[0]
    ec = np.empty(4, np.int64)
    strips = np.empty((4, 3))
    for chunk in range(c0, c1):
        for x in range(chunk * _CHUNK, min(n_items, (chunk + 1) * _CHUNK)):
            for side in range(4):
                ec[side] = ecount[x, side] if ecount[x, side] > 0 else 2
            tiles = quick_bounds(nets[faces[x]])
            for side in range(4):
                strips[side, 0], strips[side, 1], strips[side, 2] = tiles
            worst, _rs, _rt = _plan_bound(2, 2, ec, tiles, strips)
            if worst <= tol:   # quick path: the coarsest layout passes the cheap bound
                _plan_out(x, 2, 2, ec, worst, Ns_out, Nt_out, ecnt, nvert, ntri, bound)
                continue
            num = numerators(nets[faces[x]])
            buf = scratch(num)
            tiles = tiled_bounds(num, 0.0, 1.0, 0.0, 1.0, _TILES, _TILES, buf)
            M1, M2, M3 = tiles
            Ns = ceil_count(math.sqrt((M1 + M2) / (4.0 * tol)), nmax, 2)
            Nt = ceil_count(math.sqrt((M2 + M3) / (4.0 * tol)), nmax, 2)
            for it in range(24):
                for side in range(4):
                    ec[side] = ecount[x, side] if ecount[x, side] > 0 else (
                        Ns if side % 2 == 0 else Nt)
                _strip_bounds(num, Ns, Nt, buf, strips)
                worst, rs, rt = _plan_bound(Ns, Nt, ec, tiles, strips)
                if worst <= tol:
                    break
                if (Ns >= nmax or not rs) and (Nt >= nmax or not rt):
                    if Ns >= nmax and Nt >= nmax:
                        break
                    rs = Ns < nmax
                    rt = Nt < nmax
                if rs:
                    Ns = min(2 * Ns, nmax)
                if rt:
                    Nt = min(2 * Nt, nmax)
            _plan_out(x, Ns, Nt, ec, worst, Ns_out, Nt_out, ecnt, nvert, ntri, bound)


@njit(cache=True)
def _plan_out(x, Ns, Nt, ec, worst, Ns_out, Nt_out, ecnt, nvert, ntri, bound):
    Ns_out[x] = Ns
    Nt_out[x] = Nt
    bound[x] = worst
    for side in range(4):
        ecnt[x, side] = ec[side]
    e = ec[0] + ec[1] + ec[2] + ec[3]
    nvert[x] = e + (Ns - 1) * (Nt - 1)
    ntri[x] = e + 2 * (Ns - 2) + 2 * (Nt - 2) + 2 * (Ns - 2) * (Nt - 2)


@njit(cache=True)
def _fix(v, o, h):
    return np.int64(math.floor((v - o) / h * FIX + 0.5))


@njit(parallel=True, cache=True)
def edge_points(polys, length, edges, ptr, oa, ob, h, VX, VY, VZ):
    """Vertices of edge classes, evaluated from their canonical control polygons.

    Parameters
    ----------
    polys : (E, Lmax, 4) float64
        Homogeneous control polygons in their canonical direction (the first
        ``length[e]`` points).
    length : (E,) int64
    edges : (n,) int64
        Edges to evaluate.
    ptr : (E + 1,) int64
        Edge ``e`` owns vertices ``ptr[e] .. ptr[e+1]-1`` at ``k / n_e``,
        ``n_e = ptr[e+1] - ptr[e] - 1``.
    oa, ob, h : float
        Fixed-point frame (grid origin on the cross axes, voxel size).
    VX, VY : (V,) int64; VZ : (V,) float64
        Outputs (fixed-point cross coordinates, world depth).
    """
    Lmax = polys.shape[1]
    n_items = edges.shape[0]
    for chunk in prange((n_items + _CHUNK - 1) // _CHUNK):
        B = np.empty(Lmax)
        dB = np.empty(Lmax)
        for q in range(chunk * _CHUNK, min(n_items, (chunk + 1) * _CHUNK)):
            e = edges[q]
            L = length[e]
            ne = ptr[e + 1] - ptr[e] - 1
            for k in range(ne + 1):
                bernstein_d(L - 1, k / ne, B, dB)
                h0 = h1 = h2 = h3 = 0.0
                for i in range(L):
                    h0 += B[i] * polys[e, i, 0]
                    h1 += B[i] * polys[e, i, 1]
                    h2 += B[i] * polys[e, i, 2]
                    h3 += B[i] * polys[e, i, 3]
                v = ptr[e] + k
                VX[v] = _fix(h0 / h3, oa, h)
                VY[v] = _fix(h1 / h3, ob, h)
                VZ[v] = h2 / h3


@njit(cache=True)
def _ring_index(side, m, r0, r1, r2, r3, R):
    start = r0 if side == 0 else (r1 if side == 1 else (r2 if side == 2 else r3))
    return (start + m) % R


@njit(cache=True)
def _inner_index(side, k, Ns, Nt, R):
    """Vertex index of the ``k``-th inner-ring vertex along ``side`` (CCW order)."""
    if side == 0:
        i, j = k + 1, 1
    elif side == 1:
        i, j = Ns - 1, k + 1
    elif side == 2:
        i, j = Ns - 1 - k, Nt - 1
    else:
        i, j = 1, Nt - 1 - k
    return R + (i - 1) * (Nt - 1) + (j - 1)


def face_build(nets, faces, Ns_a, Nt_a, ecnt, vptr, tptr, EX, EY, EZ, eptr, face_edge,
               face_rev, oa, ob, h, VX, VY, VZ, VS, VT, TRI):
    """Vertices and triangles of every face (boundary ring from the edge table).

    Parameters
    ----------
    nets : (F, A, B, 4) float64
    faces : (n,) int64
    Ns_a, Nt_a : (n,) int64; ecnt : (n, 4) int64
        Grid and side counts from :func:`face_plan`.
    vptr, tptr : (n + 1,) int64
        Vertex and triangle offsets of the faces.
    EX, EY, EZ, eptr
        Edge table from :func:`edge_points`.
    face_edge : (n, 4) int64; face_rev : (n, 4) bool
        Edge class of each side (``t = 0``, ``s = 1``, ``t = 1``, ``s = 0``)
        and whether the side's increasing parameter runs against the class's
        canonical direction.
    oa, ob, h : float
    VX, VY : (V,) int64; VZ, VS, VT : (V,) float64
        Outputs: fixed-point cross coordinates, depth, face parameters.
    TRI : (T, 3) int64
        Output: counter-clockwise (in parameter space) vertex triples.
    """
    chunk_tasks(_face_build_task, faces.shape[0], _CHUNK, nets, faces, Ns_a, Nt_a, ecnt, vptr,
                tptr, EX, EY, EZ, eptr, face_edge, face_rev, oa, ob, h, VX, VY, VZ, VS, VT,
                TRI)


@njit(**TASK)
def _face_build_task(c0, c1, nets, faces, Ns_a, Nt_a, ecnt, vptr, tptr, EX, EY, EZ, eptr,
                     face_edge, face_rev, oa, ob, h, VX, VY, VZ, VS, VT, TRI):
    """:func:`face_build` of chunks ``c0 .. c1 - 1`` (threads over nogil calls, not a parfor:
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
            f = faces[x]
            Ns = Ns_a[x]
            Nt = Nt_a[x]
            v0 = vptr[x]
            ne = ecnt[x]
            pos = 0
            for side in range(4):
                e = face_edge[x, side]
                n_e = ne[side]
                for k in range(n_e):
                    kn = k if side < 2 else n_e - k
                    ce = n_e - kn if face_rev[x, side] else kn
                    if eptr[e + 1] - eptr[e] - 1 != n_e:   # a collapsed edge: one point
                        ce = 0
                    src = eptr[e] + ce
                    v = v0 + pos
                    VX[v] = EX[src]
                    VY[v] = EY[src]
                    VZ[v] = EZ[src]
                    a = kn / n_e
                    if side == 0:
                        VS[v], VT[v] = a, 0.0
                    elif side == 1:
                        VS[v], VT[v] = 1.0, a
                    elif side == 2:
                        VS[v], VT[v] = a, 1.0
                    else:
                        VS[v], VT[v] = 0.0, a
                    pos += 1
            R = pos
            for i in range(1, Ns):
                for j in range(1, Nt):
                    s = i / Ns
                    t = j / Nt
                    eval_face(nets, f, s, t, Bs, dBs, Bt, dBt, ev)
                    v = v0 + R + (i - 1) * (Nt - 1) + (j - 1)
                    VX[v] = _fix(ev[0] / ev[3], oa, h)
                    VY[v] = _fix(ev[1] / ev[3], ob, h)
                    VZ[v] = ev[2] / ev[3]
                    VS[v] = s
                    VT[v] = t
            r0 = 0
            r1 = ne[0]
            r2 = r1 + ne[1]
            r3 = r2 + ne[2]
            c = tptr[x]
            for side in range(4):
                m_o = ne[side]
                Nside = Ns if side % 2 == 0 else Nt
                m_i = Nside - 2
                io = 0
                ii = 0
                while io < m_o or ii < m_i:
                    o0 = v0 + _ring_index(side, io, r0, r1, r2, r3, R)
                    i0 = v0 + _inner_index(side, ii, Ns, Nt, R)
                    if ii == m_i or (io < m_o and (io + 1) * Nside <= (ii + 2) * m_o):
                        TRI[c, 0] = o0
                        TRI[c, 1] = v0 + _ring_index(side, io + 1, r0, r1, r2, r3, R)
                        TRI[c, 2] = i0
                        io += 1
                    else:
                        TRI[c, 0] = o0
                        TRI[c, 1] = v0 + _inner_index(side, ii + 1, Ns, Nt, R)
                        TRI[c, 2] = i0
                        ii += 1
                    c += 1
            for i in range(1, Ns - 1):
                for j in range(1, Nt - 1):
                    a00 = v0 + R + (i - 1) * (Nt - 1) + (j - 1)
                    a10 = a00 + (Nt - 1)
                    TRI[c, 0] = a00
                    TRI[c, 1] = a10
                    TRI[c, 2] = a10 + 1
                    TRI[c + 1, 0] = a00
                    TRI[c + 1, 1] = a10 + 1
                    TRI[c + 1, 2] = a00 + 1
                    c += 2
