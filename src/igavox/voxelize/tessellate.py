"""Certified tessellation of Bézier faces for the watertight intersection.

Coordinates are *ray coordinates* (see :mod:`igavox.voxelize.newton`): nets
``(w p, w q, w z, w)`` with ``p, q`` the cross axes and ``z`` the ray axis.

* **Chordal bounds.**  :func:`net_bounds` bounds ``|S_ss|, |S_st|, |S_tt|``
  of a (rational) Bézier patch from its net.  For any parameter triangle whose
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

from .newton import bernstein_d, eval_face

__all__ = ["FIX", "numerators", "net_bounds", "curve_counts", "zip_extent", "face_plan",
           "edge_points", "face_build"]

#: Fixed-point units per voxel.
FIX = 256
_INF = np.inf


def _binom_table(n):
    t = np.zeros((n, n))
    for i in range(n):
        for k in range(i + 1):
            t[i, k] = math.comb(i, k)
    return t


_BINOM = _binom_table(40)
#: Tiles per direction of the bounds (tighter than one bound per face).
_TILES = 2


@njit(cache=True)
def _diff(a, axis):
    """Bernstein coefficients of the derivative of ``a (p+1, q+1, k)`` along ``axis``."""
    P = a.shape[0]
    Q = a.shape[1]
    K = a.shape[2]
    if axis == 0:
        out = np.zeros((max(P - 1, 0), Q, K))
        for i in range(P - 1):
            for j in range(Q):
                for c in range(K):
                    out[i, j, c] = (P - 1) * (a[i + 1, j, c] - a[i, j, c])
    else:
        out = np.zeros((P, max(Q - 1, 0), K))
        for i in range(P):
            for j in range(Q - 1):
                for c in range(K):
                    out[i, j, c] = (Q - 1) * (a[i, j + 1, c] - a[i, j, c])
    return out


@njit(cache=True)
def _mul(a, b):
    """Product of Bernstein polynomials ``a (p1+1, q1+1, k)`` and scalar ``b (p2+1, q2+1, 1)``."""
    p1 = a.shape[0] - 1
    q1 = a.shape[1] - 1
    p2 = b.shape[0] - 1
    q2 = b.shape[1] - 1
    K = a.shape[2]
    out = np.zeros((p1 + p2 + 1, q1 + q2 + 1, K))
    for i in range(p1 + 1):
        for j in range(q1 + 1):
            for k in range(p2 + 1):
                ck = _BINOM[p1, i] * _BINOM[p2, k] / _BINOM[p1 + p2, i + k]
                for l in range(q2 + 1):
                    cf = ck * _BINOM[q1, j] * _BINOM[q2, l] / _BINOM[q1 + q2, j + l] * b[k, l, 0]
                    for c in range(K):
                        out[i + k, j + l, c] += cf * a[i, j, c]
    return out


@njit(cache=True)
def _term(out, coef, a, b, c):
    """``out += coef * a * b * c`` (``b, c`` scalar); skipped when a factor is empty."""
    if a.size == 0 or b.size == 0 or c.size == 0:
        return
    p = _mul(_mul(a, b), c)
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            for k in range(3):
                out[i, j, k] += coef * p[i, j, k]


@njit(cache=True)
def numerators(N):
    """Second-derivative numerators of a (rational) Bézier patch in Bernstein form.

    ``S_ss = Dss / W^k``, ``S_st = Dst / W^k``, ``S_tt = Dtt / W^k`` with
    ``k = 1`` for polynomial nets (``D`` the second derivatives of ``w X``) and
    ``k = 3`` otherwise, where ``Dss = X_ss W^2 - X W W_ss - 2 X_s W W_s +
    2 X W_s^2`` (``Dst``, ``Dtt`` alike) is formed exactly with Bernstein
    products.  ``X`` is shifted to ``X - c W`` (``c`` the net's box centre),
    which leaves the numerators unchanged and keeps them well conditioned.

    Parameters
    ----------
    N : (A, B, 4) float64
        Homogeneous net (a curve when ``B == 1``).

    Returns
    -------
    Dss, Dst, Dtt : (a, b, 3) float64
        Bernstein coefficients (a zero ``(1, 1, 3)`` array for an identically
        zero numerator).
    Wp : (A, B, 1) float64
        The weights (Bernstein coefficients of ``W``).
    k : int
        Power of ``W`` in the denominators; 0 when a weight is not positive.
    """
    A = N.shape[0]
    B = N.shape[1]
    wmin = _INF
    wmax = 0.0
    lo = np.full(3, _INF)
    hi = np.full(3, -_INF)
    Wp = np.empty((A, B, 1))
    zero = np.zeros((1, 1, 3))
    for i in range(A):
        for j in range(B):
            w = N[i, j, 3]
            Wp[i, j, 0] = w
            if not w > 0.0:
                return zero, zero, zero, Wp, 0
            wmin = min(wmin, w)
            wmax = max(wmax, w)
            for c in range(3):
                x = N[i, j, c] / w
                lo[c] = min(lo[c], x)
                hi[c] = max(hi[c], x)
    Y = np.empty((A, B, 3))
    for i in range(A):
        for j in range(B):
            for c in range(3):
                Y[i, j, c] = N[i, j, c] - 0.5 * (lo[c] + hi[c]) * N[i, j, 3]
    m = A - 1
    n = B - 1
    Ys = _diff(Y, 0)
    Yt = _diff(Y, 1)
    if wmax - wmin <= 1e-15 * wmax:   # polynomial: plain second derivatives
        Dss = _diff(Ys, 0) if m >= 2 else zero
        Dst = _diff(Ys, 1) if m >= 1 and n >= 1 else zero
        Dtt = _diff(Yt, 1) if n >= 2 else zero
        return Dss, Dst, Dtt, Wp, 1
    Ws = _diff(Wp, 0)
    Wt = _diff(Wp, 1)
    Dss = zero
    Dst = zero
    Dtt = zero
    if m >= 1:
        Dss = np.zeros((3 * m - 1, 3 * n + 1, 3))
        _term(Dss, 1.0, _diff(Ys, 0), Wp, Wp)
        _term(Dss, -1.0, Y, Wp, _diff(Ws, 0))
        _term(Dss, -2.0, Ys, Wp, Ws)
        _term(Dss, 2.0, Y, Ws, Ws)
    if n >= 1:
        Dtt = np.zeros((3 * m + 1, 3 * n - 1, 3))
        _term(Dtt, 1.0, _diff(Yt, 1), Wp, Wp)
        _term(Dtt, -1.0, Y, Wp, _diff(Wt, 1))
        _term(Dtt, -2.0, Yt, Wp, Wt)
        _term(Dtt, 2.0, Y, Wt, Wt)
    if m >= 1 and n >= 1:
        Dst = np.zeros((3 * m, 3 * n, 3))
        _term(Dst, 1.0, _diff(Ys, 1), Wp, Wp)
        _term(Dst, -1.0, Ys, Wp, Wt)
        _term(Dst, -1.0, Yt, Wp, Ws)
        _term(Dst, -1.0, Y, Wp, _diff(Ws, 1))
        _term(Dst, 2.0, Y, Ws, Wt)
    return Dss, Dst, Dtt, Wp, 3


@njit(cache=True)
def _sub1d(p, a, b, tmp, left):
    """Bernstein coefficients ``p (L,)`` of a polynomial restricted to ``[a, b]``, in place."""
    L = p.shape[0]
    for k in range(L):
        tmp[k] = p[k]
    left[0] = tmp[0]
    for r in range(1, L):
        for k in range(L - r):
            tmp[k] = (1.0 - b) * tmp[k] + b * tmp[k + 1]
        left[r] = tmp[0]
    x = a / b if b > 0.0 else 0.0
    for k in range(L):
        tmp[k] = left[k]
    p[L - 1] = tmp[L - 1]
    for r in range(1, L):
        for k in range(L - r):
            tmp[k] = (1.0 - x) * tmp[k] + x * tmp[k + 1]
        p[L - 1 - r] = tmp[L - 1 - r]


@njit(cache=True)
def _restricted(D, s0, s1, t0, t1, out, tmp, left, row):
    """Coefficients of ``D (a, b, K)`` restricted to ``[s0, s1] x [t0, t1]`` into ``out``."""
    a = D.shape[0]
    b = D.shape[1]
    K = D.shape[2]
    for i in range(a):
        for j in range(b):
            for c in range(K):
                out[i, j, c] = D[i, j, c]
    if s0 != 0.0 or s1 != 1.0:
        for j in range(b):
            for c in range(K):
                for i in range(a):
                    row[i] = out[i, j, c]
                _sub1d(row[:a], s0, s1, tmp, left)
                for i in range(a):
                    out[i, j, c] = row[i]
    if t0 != 0.0 or t1 != 1.0:
        for i in range(a):
            for c in range(K):
                for j in range(b):
                    row[j] = out[i, j, c]
                _sub1d(row[:b], t0, t1, tmp, left)
                for j in range(b):
                    out[i, j, c] = row[j]


@njit(cache=True)
def _region_bounds(num, s0, s1, t0, t1, buf):
    """``(M1, M2, M3)`` over ``[s0, s1] x [t0, t1]`` (derivatives in the face parameters)."""
    Dss, Dst, Dtt, Wp, k = num
    if k == 0:
        return _INF, _INF, _INF
    out, tmp, left, row = buf
    _restricted(Wp, s0, s1, t0, t1, out, tmp, left, row)
    wmin = _INF
    for i in range(Wp.shape[0]):
        for j in range(Wp.shape[1]):
            wmin = min(wmin, out[i, j, 0])
    if not wmin > 0.0:
        return _INF, _INF, _INF
    den = wmin ** k
    res = np.zeros(3)
    for q in range(3):
        D = Dss if q == 0 else (Dst if q == 1 else Dtt)
        _restricted(D, s0, s1, t0, t1, out, tmp, left, row)
        mx = 0.0
        for i in range(D.shape[0]):
            for j in range(D.shape[1]):
                mx = max(mx, math.sqrt(out[i, j, 0] ** 2 + out[i, j, 1] ** 2
                                       + out[i, j, 2] ** 2))
        res[q] = mx / den
    return res[0], res[1], res[2]


@njit(cache=True)
def _scratch(num):
    L = 1
    for D in (num[0], num[1], num[2]):
        L = max(L, max(D.shape[0], D.shape[1]))
    L = max(L, max(num[3].shape[0], num[3].shape[1]))
    return (np.empty((L, L, 3)), np.empty(L), np.empty(L), np.empty(L))


@njit(cache=True)
def _tiled_bounds(num, s0, s1, t0, t1, ns, nt, buf):
    """Largest region bounds over an ``ns x nt`` tiling of ``[s0, s1] x [t0, t1]``."""
    M1 = M2 = M3 = 0.0
    for i in range(ns):
        for j in range(nt):
            a1, a2, a3 = _region_bounds(num, s0 + (s1 - s0) * i / ns,
                                        s0 + (s1 - s0) * (i + 1) / ns,
                                        t0 + (t1 - t0) * j / nt,
                                        t0 + (t1 - t0) * (j + 1) / nt, buf)
            M1 = max(M1, a1)
            M2 = max(M2, a2)
            M3 = max(M3, a3)
    return M1, M2, M3


@njit(cache=True)
def net_bounds(N):
    """Bounds ``(M1, M2, M3)`` of ``|S_ss|, |S_st|, |S_tt|`` over ``[0, 1]^2``.

    ``max |coefficients of D| / min W^k`` on each quarter of the face (see
    :func:`numerators`; Bernstein polynomials are convex combinations of their
    coefficients and ``W`` is bounded below by its restricted coefficients).

    Parameters
    ----------
    N : (A, B, 4) float64
        Homogeneous net.

    Returns
    -------
    M1, M2, M3 : float
        ``inf`` when a weight is not positive.
    """
    num = numerators(N)
    return _tiled_bounds(num, 0.0, 1.0, 0.0, 1.0, _TILES, _TILES if N.shape[1] > 1 else 1,
                         _scratch(num))


@njit(parallel=True, cache=True)
def curve_counts(polys, tol, nmax, out):
    """Segments of every edge from its own curve: ``M / (8 n^2) <= tol / 4``.

    Parameters
    ----------
    polys : (E, L, 4) float64
        Homogeneous control polygons.
    tol : float
        Chordal tolerance of the faces (the edge takes a quarter of it).
    nmax : int
    out : (E,) int64
        Output.
    """
    for e in prange(polys.shape[0]):
        M1, _M2, _M3 = net_bounds(polys[e].reshape((polys.shape[1], 1, 4)))
        out[e] = _ceil_count(math.sqrt(M1 / (2.0 * tol)), nmax, 1)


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
def _plan_bound(num, Ns, Nt, ec, local, tiles, buf):
    """Largest triangle bound of a face layout and the direction to refine.

    Returns ``(worst, refine_s, refine_t)``; strip triangles use the bounds of
    their strip (``local``) or the face's ``(M1, M2, M3)`` in ``tiles``.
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
        if local:
            if side == 0:
                a1, a2, a3 = _tiled_bounds(num, 0.0, 1.0, 0.0, ht, _TILES, 1, buf)
            elif side == 2:
                a1, a2, a3 = _tiled_bounds(num, 0.0, 1.0, 1.0 - ht, 1.0, _TILES, 1, buf)
            elif side == 3:
                a1, a2, a3 = _tiled_bounds(num, 0.0, hs, 0.0, 1.0, 1, _TILES, buf)
            else:
                a1, a2, a3 = _tiled_bounds(num, 1.0 - hs, 1.0, 0.0, 1.0, 1, _TILES, buf)
        else:
            a1, a2, a3 = M1, M2, M3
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


@njit(parallel=True, cache=True)
def face_plan(nets, faces, ecount, tol, nmax, Ns_out, Nt_out, ecnt, nvert, ntri, bound):
    """Interior grid per face so that every triangle is within ``tol`` of the face.

    Small faces take a cheap path (one bound for the whole face); otherwise
    the bounds are taken per quarter of the face and per strip, and the grid
    is doubled in the direction that needs it until every triangle passes.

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
    for x in prange(faces.shape[0]):
        num = numerators(nets[faces[x]])
        buf = _scratch(num)
        ec = np.empty(4, np.int64)
        tiles = _tiled_bounds(num, 0.0, 1.0, 0.0, 1.0, 1, 1, buf)
        local = False
        Ns = Nt = 2
        worst = _INF
        for it in range(24):
            if it == 0 or it == 1:
                if it == 1:   # tighter bounds: quarters of the face, strips
                    tiles = _tiled_bounds(num, 0.0, 1.0, 0.0, 1.0, _TILES, _TILES, buf)
                    local = True
                M1, M2, M3 = tiles
                Ns = _ceil_count(math.sqrt((M1 + M2) / (4.0 * tol)), nmax, 2)
                Nt = _ceil_count(math.sqrt((M2 + M3) / (4.0 * tol)), nmax, 2)
            for side in range(4):
                ec[side] = ecount[x, side] if ecount[x, side] > 0 else (
                    Ns if side % 2 == 0 else Nt)
            worst, rs, rt = _plan_bound(num, Ns, Nt, ec, local, tiles, buf)
            if worst <= tol:
                break
            if it == 0:
                continue
            if (Ns >= nmax or not rs) and (Nt >= nmax or not rt):
                if Ns >= nmax and Nt >= nmax:
                    break
                rs = Ns < nmax
                rt = Nt < nmax
            if rs:
                Ns = min(2 * Ns, nmax)
            if rt:
                Nt = min(2 * Nt, nmax)
        Ns_out[x] = Ns
        Nt_out[x] = Nt
        bound[x] = worst
        for side in range(4):
            ecnt[x, side] = ec[side]
        e = ec[0] + ec[1] + ec[2] + ec[3]
        nvert[x] = e + (Ns - 1) * (Nt - 1)
        ntri[x] = e + 2 * (Ns - 2) + 2 * (Nt - 2) + 2 * (Ns - 2) * (Nt - 2)


@njit(cache=True)
def _ceil_count(v, nmax, nmin):
    if not v < nmax:
        return nmax
    return max(nmin, int(math.ceil(v)))


@njit(cache=True)
def _fix(v, o, h):
    return np.int64(math.floor((v - o) / h * FIX + 0.5))


@njit(parallel=True, cache=True)
def edge_points(polys, ptr, oa, ob, h, VX, VY, VZ):
    """Vertices of every edge class, evaluated from its canonical control polygon.

    Parameters
    ----------
    polys : (E, L, 4) float64
        Homogeneous control polygons in their canonical direction.
    ptr : (E + 1,) int64
        Edge ``e`` owns vertices ``ptr[e] .. ptr[e+1]-1`` at ``k / n_e``,
        ``n_e = ptr[e+1] - ptr[e] - 1``.
    oa, ob, h : float
        Fixed-point frame (grid origin on the cross axes, voxel size).
    VX, VY : (V,) int64; VZ : (V,) float64
        Outputs (fixed-point cross coordinates, world depth).
    """
    L = polys.shape[1]
    for e in prange(polys.shape[0]):
        B = np.empty(L)
        dB = np.empty(L)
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


@njit(parallel=True, cache=True)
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
    A = nets.shape[1]
    B = nets.shape[2]
    for x in prange(faces.shape[0]):
        f = faces[x]
        Ns = Ns_a[x]
        Nt = Nt_a[x]
        v0 = vptr[x]
        Bs = np.empty(A)
        dBs = np.empty(A)
        Bt = np.empty(B)
        dBt = np.empty(B)
        ev = np.empty(12)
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
