"""Bounds on the second derivatives of (rational) Bézier patches and curves.

They certify the chordal error of the watertight tessellation
(:mod:`igavox.voxelize.intersect.tessellate`): for any parameter triangle whose vertices
span ``(R_s, R_t)`` the linear interpolant of ``S`` deviates from ``S`` (at
equal parameters) by at most ``(M1 R_s^2 + 2 M2 R_s R_t + M3 R_t^2) / 8`` with
``M1, M2, M3`` bounds of ``|S_ss|, |S_st|, |S_tt|`` over the triangle.

* :func:`quick_bounds`: one pass over the net, no allocation, loose for
  rational nets (triangle inequality on the quotient rule).
* :func:`numerators` + :func:`region_bounds`: the exact numerators
  ``S_ss = D_ss / W^3`` (etc.) in Bernstein form, restricted by de Casteljau
  to any parameter rectangle, so that bounds converge to the true suprema as
  regions shrink (``W`` is bounded below by its restricted coefficients).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = ["quick_bounds", "quick_curve_bound", "numerators", "region_bounds", "tiled_bounds",
           "net_bounds", "curve_counts", "scratch", "ceil_count"]

_INF = np.inf


def _binom_table(n):
    t = np.zeros((n, n))
    for i in range(n):
        for k in range(i + 1):
            t[i, k] = math.comb(i, k)
    return t


_BINOM = _binom_table(40)
#: Tiles per direction of :func:`net_bounds`.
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
def region_bounds(num, s0, s1, t0, t1, buf):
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
def scratch(num):
    L = 1
    for D in (num[0], num[1], num[2]):
        L = max(L, max(D.shape[0], D.shape[1]))
    L = max(L, max(num[3].shape[0], num[3].shape[1]))
    return (np.empty((L, L, 3)), np.empty(L), np.empty(L), np.empty(L))


@njit(cache=True)
def tiled_bounds(num, s0, s1, t0, t1, ns, nt, buf):
    """Largest region bounds over an ``ns x nt`` tiling of ``[s0, s1] x [t0, t1]``."""
    M1 = M2 = M3 = 0.0
    for i in range(ns):
        for j in range(nt):
            a1, a2, a3 = region_bounds(num, s0 + (s1 - s0) * i / ns,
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
    return tiled_bounds(num, 0.0, 1.0, 0.0, 1.0, _TILES, _TILES if N.shape[1] > 1 else 1,
                         scratch(num))


@njit(cache=True)
def quick_bounds(N):
    """Cheap, looser bounds ``(M1, M2, M3)`` (no allocation), valid for rational nets.

    With ``D = S - c``, ``Y = X - c W``: ``D_ss = (Y_ss - W_ss D - 2 W_s D_s) / W``,
    ``D_st = (Y_st - W_st D - W_s D_t - W_t D_s) / W`` and ``D_s = (Y_s - W_s D) / W``,
    each factor bounded by the net (triangle inequality; the cancellation
    between ``Y_ss`` and ``2 W_s D_s`` is lost, hence looser than
    :func:`net_bounds`).  Exact for polynomial nets up to the tiling.
    """
    A = N.shape[0]
    B = N.shape[1]
    wmin = _INF
    lo0 = lo1 = lo2 = _INF
    hi0 = hi1 = hi2 = -_INF
    for i in range(A):
        for j in range(B):
            w = N[i, j, 3]
            if not w > 0.0:
                return _INF, _INF, _INF
            wmin = min(wmin, w)
            lo0 = min(lo0, N[i, j, 0] / w)
            lo1 = min(lo1, N[i, j, 1] / w)
            lo2 = min(lo2, N[i, j, 2] / w)
            hi0 = max(hi0, N[i, j, 0] / w)
            hi1 = max(hi1, N[i, j, 1] / w)
            hi2 = max(hi2, N[i, j, 2] / w)
    c0 = 0.5 * (lo0 + hi0)
    c1 = 0.5 * (lo1 + hi1)
    c2 = 0.5 * (lo2 + hi2)
    R = 0.0
    ys1 = ws1 = yt1 = wt1 = ys2 = ws2 = yt2 = wt2 = yst = wst = 0.0
    for i in range(A):
        for j in range(B):
            w = N[i, j, 3]
            R = max(R, math.sqrt((N[i, j, 0] / w - c0) ** 2 + (N[i, j, 1] / w - c1) ** 2
                                 + (N[i, j, 2] / w - c2) ** 2))
            if i + 1 < A:
                a, b = _qd(N, c0, c1, c2, i + 1, j, 1.0, i, j, -1.0, i, j, 0.0, i, j, 0.0)
                ys1 = max(ys1, a)
                ws1 = max(ws1, b)
            if j + 1 < B:
                a, b = _qd(N, c0, c1, c2, i, j + 1, 1.0, i, j, -1.0, i, j, 0.0, i, j, 0.0)
                yt1 = max(yt1, a)
                wt1 = max(wt1, b)
            if i + 2 < A:
                a, b = _qd(N, c0, c1, c2, i + 2, j, 1.0, i + 1, j, -2.0, i, j, 1.0, i, j, 0.0)
                ys2 = max(ys2, a)
                ws2 = max(ws2, b)
            if j + 2 < B:
                a, b = _qd(N, c0, c1, c2, i, j + 2, 1.0, i, j + 1, -2.0, i, j, 1.0, i, j, 0.0)
                yt2 = max(yt2, a)
                wt2 = max(wt2, b)
            if i + 1 < A and j + 1 < B:
                a, b = _qd(N, c0, c1, c2, i + 1, j + 1, 1.0, i + 1, j, -1.0, i, j + 1, -1.0,
                           i, j, 1.0)
                yst = max(yst, a)
                wst = max(wst, b)
    m = A - 1
    n = B - 1
    ds = (m * ys1 + m * ws1 * R) / wmin
    dt = (n * yt1 + n * wt1 * R) / wmin
    M1 = (m * (m - 1) * (ys2 + ws2 * R) + 2.0 * m * ws1 * ds) / wmin
    M3 = (n * (n - 1) * (yt2 + wt2 * R) + 2.0 * n * wt1 * dt) / wmin
    M2 = (m * n * (yst + wst * R) + m * ws1 * dt + n * wt1 * ds) / wmin
    return M1, M2, M3


@njit(cache=True)
def _qd(N, c0, c1, c2, i0, j0, a0, i1, j1, a1, i2, j2, a2, i3, j3, a3):
    """``|sum a_k Y[i_k, j_k]|`` and ``|sum a_k w[i_k, j_k]|`` with ``Y = X - c w``."""
    y0 = (a0 * (N[i0, j0, 0] - c0 * N[i0, j0, 3]) + a1 * (N[i1, j1, 0] - c0 * N[i1, j1, 3])
          + a2 * (N[i2, j2, 0] - c0 * N[i2, j2, 3]) + a3 * (N[i3, j3, 0] - c0 * N[i3, j3, 3]))
    y1 = (a0 * (N[i0, j0, 1] - c1 * N[i0, j0, 3]) + a1 * (N[i1, j1, 1] - c1 * N[i1, j1, 3])
          + a2 * (N[i2, j2, 1] - c1 * N[i2, j2, 3]) + a3 * (N[i3, j3, 1] - c1 * N[i3, j3, 3]))
    y2 = (a0 * (N[i0, j0, 2] - c2 * N[i0, j0, 3]) + a1 * (N[i1, j1, 2] - c2 * N[i1, j1, 3])
          + a2 * (N[i2, j2, 2] - c2 * N[i2, j2, 3]) + a3 * (N[i3, j3, 2] - c2 * N[i3, j3, 3]))
    wsum = a0 * N[i0, j0, 3] + a1 * N[i1, j1, 3] + a2 * N[i2, j2, 3] + a3 * N[i3, j3, 3]
    return math.sqrt(y0 * y0 + y1 * y1 + y2 * y2), abs(wsum)


@njit(cache=True)
def quick_curve_bound(polys, e, L):
    """:func:`quick_bounds` (``M1``) of the curve ``polys[e, :L]`` (homogeneous), no allocation."""
    wmin = _INF
    lo0 = lo1 = lo2 = _INF
    hi0 = hi1 = hi2 = -_INF
    for k in range(L):
        w = polys[e, k, 3]
        if not w > 0.0:
            return _INF
        wmin = min(wmin, w)
        lo0 = min(lo0, polys[e, k, 0] / w)
        lo1 = min(lo1, polys[e, k, 1] / w)
        lo2 = min(lo2, polys[e, k, 2] / w)
        hi0 = max(hi0, polys[e, k, 0] / w)
        hi1 = max(hi1, polys[e, k, 1] / w)
        hi2 = max(hi2, polys[e, k, 2] / w)
    c0 = 0.5 * (lo0 + hi0)
    c1 = 0.5 * (lo1 + hi1)
    c2 = 0.5 * (lo2 + hi2)
    R = y1 = w1 = y2 = w2 = 0.0
    for k in range(L):
        w = polys[e, k, 3]
        R = max(R, math.sqrt((polys[e, k, 0] / w - c0) ** 2 + (polys[e, k, 1] / w - c1) ** 2
                             + (polys[e, k, 2] / w - c2) ** 2))
        for d in range(1, 3):
            if k + d >= L:
                continue
            a = 0.0
            wd = 0.0
            for c in range(3):
                cc = c0 if c == 0 else (c1 if c == 1 else c2)
                y0 = polys[e, k, c] - cc * polys[e, k, 3]
                ya = polys[e, k + 1, c] - cc * polys[e, k + 1, 3]
                if d == 1:
                    a += (ya - y0) ** 2
                else:
                    yb = polys[e, k + 2, c] - cc * polys[e, k + 2, 3]
                    a += (yb - 2.0 * ya + y0) ** 2
            if d == 1:
                wd = abs(polys[e, k + 1, 3] - polys[e, k, 3])
                y1 = max(y1, math.sqrt(a))
                w1 = max(w1, wd)
            else:
                wd = abs(polys[e, k + 2, 3] - 2.0 * polys[e, k + 1, 3] + polys[e, k, 3])
                y2 = max(y2, math.sqrt(a))
                w2 = max(w2, wd)
    m = L - 1
    ds = (m * y1 + m * w1 * R) / wmin
    return (m * (m - 1) * (y2 + w2 * R) + 2.0 * m * w1 * ds) / wmin


@njit(parallel=True, cache=True)
def curve_counts(polys, length, edges, tol, nmax, out):
    """Segments of the edges ``edges`` from their own curves: ``M / (8 n^2) <= tol / 4``.

    ``M`` is the cheap :func:`quick_curve_bound` (finer edges only help the
    strips of :func:`igavox.voxelize.intersect.tessellate.face_plan`).

    Parameters
    ----------
    polys : (E, Lmax, 4) float64
        Homogeneous control polygons (the first ``length[e]`` points).
    length : (E,) int64
    edges : (n,) int64
        Edges to count.
    tol : float
        Chordal tolerance of the faces (the edge takes a quarter of it).
    nmax : int
    out : (E,) int64
        Output at ``edges``.
    """
    for q in prange(edges.shape[0]):
        e = edges[q]
        M1 = quick_curve_bound(polys, e, length[e])
        out[e] = ceil_count(math.sqrt(M1 / (2.0 * tol)), nmax, 1)


@njit(cache=True)
def ceil_count(v, nmax, nmin):
    """``ceil(v)`` clipped to ``[nmin, nmax]`` (``nmax`` for ``inf`` / ``nan``)."""
    if not v < nmax:
        return nmax
    return max(nmin, int(math.ceil(v)))
