"""Knot insertion and knot refinement of B-spline / NURBS curves and volumes.

NURBS are refined in homogeneous coordinates ``(w x, w y, w z, w)`` so that
the map is unchanged (NURBS Book, A5.1 ``CurveKnotIns`` and A5.4
``RefineKnotVectCurve``).  Every routine works along one axis of an
``(..., n, ..., C)`` array and is vectorized over all the other axes, so a
volume is refined direction by direction with a handful of array operations.

Knot insertion is linear in the control values: :func:`refinement_matrix`
returns the ``(n_new, n_old)`` operator, which refines many frames of
control points with one matrix product.
"""

from __future__ import annotations

import numpy as np

from .. import linalg
from .basis import find_spans

__all__ = ["insert_knot", "refine_knots", "refinement_matrix", "subdivision_knots",
           "refine_volume", "refine_patch"]


def _check_new_knots(knots: np.ndarray, degree: int, x: np.ndarray) -> None:
    lo, hi = knots[degree], knots[-degree - 1]
    if x.size and (np.any(x <= lo) or np.any(x >= hi) or not np.all(np.isfinite(x))):
        raise ValueError(f"knots to insert must lie strictly inside the domain "
                         f"({lo:g}, {hi:g}); got range [{x.min():g}, {x.max():g}]")
    allk = np.sort(np.concatenate([knots[degree + 1: -degree - 1], x]))
    if allk.size:
        _, counts = np.unique(allk, return_counts=True)
        if counts.max() > degree:
            raise ValueError(f"knot insertion would repeat an interior knot "
                             f"{counts.max()} times (degree {degree} allows {degree})")


def insert_knot(knots, degree: int, control, u: float, times: int = 1, *, axis: int = 0):
    """Insert the knot ``u`` ``times`` times (NURBS Book A5.1).

    Parameters
    ----------
    knots : (n + p + 2,) float64
        Open knot vector.
    degree : int
    control : (..., n + 1, ..., C) float64
        Control values along ``axis``; for NURBS pass homogeneous values.
    u : float
        Strictly inside the knot domain.
    times : int
        Resulting multiplicity of ``u`` may not exceed ``degree``.
    axis : int
        Axis of ``control`` that runs over the basis functions.

    Returns
    -------
    knots : (n + p + 2 + times,) float64
    control : same shape as ``control`` with ``n + 1 + times`` along ``axis``
    """
    U = np.asarray(knots, dtype=np.float64)
    p = int(degree)
    r = int(times)
    Pw = np.moveaxis(np.asarray(control, dtype=np.float64), axis, 0)
    n = Pw.shape[0] - 1
    if len(U) != n + p + 2:
        raise ValueError(f"{len(U)} knots for {n + 1} control values of degree {p}")
    if r < 1:
        return U.copy(), np.moveaxis(Pw.copy(), 0, axis)
    _check_new_knots(U, p, np.full(r, float(u)))
    k = int(find_spans(U, p, np.array([u]))[0])
    s = int(np.count_nonzero(U == u))
    UQ = np.concatenate([U[:k + 1], np.full(r, float(u)), U[k + 1:]])
    Qw = np.empty((n + 1 + r,) + Pw.shape[1:])
    Qw[:k - p + 1] = Pw[:k - p + 1]
    Qw[k - s + r:] = Pw[k - s:]
    Rw = Pw[k - p: k - s + 1].copy()
    L = k - p
    for j in range(1, r + 1):
        L = k - p + j
        for i in range(p - j - s + 1):
            alpha = (u - U[L + i]) / (U[i + k + 1] - U[L + i])
            Rw[i] = alpha * Rw[i + 1] + (1.0 - alpha) * Rw[i]
        Qw[L] = Rw[0]
        Qw[k + r - j - s] = Rw[p - j - s]
    for i in range(L + 1, k - s):
        Qw[i] = Rw[i - L]
    return UQ, np.moveaxis(Qw, 0, axis)


def refine_knots(knots, degree: int, control, new_knots, *, axis: int = 0):
    """Insert many knots at once (NURBS Book A5.4, knot refinement).

    Parameters
    ----------
    knots : (n + p + 2,) float64
    degree : int
    control : (..., n + 1, ..., C) float64
        Homogeneous values for NURBS.
    new_knots : (r,) float64
        Knots to insert, any order, strictly inside the domain; repeats allowed
        up to a total multiplicity of ``degree``.
    axis : int

    Returns
    -------
    knots : (n + p + 2 + r,) float64
    control : ``control`` with ``n + 1 + r`` values along ``axis``
    """
    U = np.asarray(knots, dtype=np.float64)
    p = int(degree)
    X = np.sort(np.asarray(new_knots, dtype=np.float64).reshape(-1))
    Pw = np.moveaxis(np.asarray(control, dtype=np.float64), axis, 0)
    n = Pw.shape[0] - 1
    m = n + p + 1
    if len(U) != m + 1:
        raise ValueError(f"{len(U)} knots for {n + 1} control values of degree {p}")
    if X.size == 0:
        return U.copy(), np.moveaxis(Pw.copy(), 0, axis)
    _check_new_knots(U, p, X)
    r = X.size - 1
    a = int(find_spans(U, p, X[:1])[0])
    b = int(find_spans(U, p, X[-1:])[0]) + 1
    Qw = np.empty((n + r + 2,) + Pw.shape[1:])
    Ub = np.empty(m + r + 2)
    Qw[:a - p + 1] = Pw[:a - p + 1]
    Qw[b + r:] = Pw[b - 1:]
    Ub[:a + 1] = U[:a + 1]
    Ub[b + p + r + 1:] = U[b + p:]
    i = b + p - 1
    k = b + p + r
    for j in range(r, -1, -1):
        while X[j] <= U[i] and i > a:
            Qw[k - p - 1] = Pw[i - p - 1]
            Ub[k] = U[i]
            k -= 1
            i -= 1
        Qw[k - p - 1] = Qw[k - p]
        for l in range(1, p + 1):
            ind = k - p + l
            alfa = Ub[k + l] - X[j]
            if alfa == 0.0:
                Qw[ind - 1] = Qw[ind]
            else:
                alfa = alfa / (Ub[k + l] - U[i - p + l])
                Qw[ind - 1] = alfa * Qw[ind - 1] + (1.0 - alfa) * Qw[ind]
        Ub[k] = X[j]
        k -= 1
    return Ub, np.moveaxis(Qw, 0, axis)


def refinement_matrix(knots, degree: int, new_knots):
    """The linear operator of knot refinement.

    Parameters
    ----------
    knots : (n + p + 2,) float64
    degree : int
    new_knots : (r,) float64

    Returns
    -------
    knots : (n + p + 2 + r,) float64
        The refined knot vector.
    R : (n + 1 + r, n + 1) float64
        Refined (homogeneous) control values are ``R @ control``.
    """
    U = np.asarray(knots, dtype=np.float64)
    n1 = len(U) - degree - 1
    Ub, R = refine_knots(U, degree, np.eye(n1), new_knots, axis=0)
    return Ub, R


def subdivision_knots(knots, degree: int, n: int) -> np.ndarray:
    """Knots that split every non-empty span of ``knots`` into ``n`` equal parts.

    Parameters
    ----------
    knots : (m,) float64
    degree : int
    n : int
        ``1`` returns no knots.

    Returns
    -------
    new_knots : (n_spans * (n - 1),) float64
        Each of multiplicity one, so the refined spline keeps ``C^(p-1)``
        continuity at the new knots.
    """
    U = np.asarray(knots, dtype=np.float64)
    n = int(n)
    if n < 1:
        raise ValueError(f"subdivision count must be >= 1, got {n}")
    brk = np.unique(U[degree: len(U) - degree])
    f = np.arange(1, n) / n
    return (brk[:-1, None] + np.diff(brk)[:, None] * f[None, :]).reshape(-1)


def refine_volume(knots, degrees, control, new_knots, *, weights=None):
    """Refine a trivariate B-spline or NURBS volume in all three directions.

    Parameters
    ----------
    knots : tuple of three (m_d,) float64
    degrees : (3,) int
    control : (nu, nv, nw, C) float64
        Euclidean control values: points, or points and field coefficients
        stacked along the last axis (fields on the geometry basis refine the
        same way).
    new_knots : tuple of three (r_d,) float64
        Knots to insert per direction (empty arrays for none).
    weights : (nu, nv, nw) float64, optional
        NURBS weights; refinement then runs in homogeneous coordinates.

    Returns
    -------
    knots : tuple of three float64 arrays
    control : (nu', nv', nw', C) float64
        Euclidean.
    weights : (nu', nv', nw') float64 or None
    """
    c = np.asarray(control, dtype=np.float64)
    if c.ndim != 4:
        raise ValueError(f"control must be (nu, nv, nw, C), got shape {c.shape}")
    if weights is None:
        h = c
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != c.shape[:3]:
            raise ValueError(f"weights have shape {w.shape}, expected {c.shape[:3]}")
        h = np.concatenate([c * w[..., None], w[..., None]], axis=-1)
    out_knots = []
    for d in range(3):
        kd, h = refine_knots(knots[d], degrees[d], h, new_knots[d], axis=d)
        out_knots.append(kd)
    if weights is None:
        return tuple(out_knots), h, None
    w_new = h[..., -1]
    return tuple(out_knots), h[..., :-1] / w_new[..., None], w_new


def refine_patch(patch, control, *, subdivide=1, new_knots=None):
    """Refine an :class:`igavox.Patch` and its control values.

    Parameters
    ----------
    patch : igavox.Patch
    control : (nu, nv, nw, C) or (T, nu, nv, nw, C) float64
        Euclidean control values (several frames are refined with the same
        refinement operators).
    subdivide : int or (3,) int
        Split every knot span into this many equal parts per direction.
    new_knots : tuple of three arrays, optional
        Explicit knots to insert instead of ``subdivide``.

    Returns
    -------
    patch : igavox.Patch
        Same degrees and name, refined knots and weights.
    control : refined array of the input's layout
    """
    from ..model import Patch
    c = np.asarray(control, dtype=np.float64)
    single = c.ndim == 4
    if single:
        c = c[None]
    if new_knots is None:
        sub = np.broadcast_to(np.asarray(subdivide, dtype=np.int64), (3,))
        new_knots = tuple(subdivision_knots(patch.knots[d], patch.degrees[d], sub[d])
                          for d in range(3))
    mats, kn = [], []
    for d in range(3):
        kd, R = refinement_matrix(patch.knots[d], patch.degrees[d], new_knots[d])
        kn.append(kd)
        mats.append(R)
    Ru, Rv, Rw = mats
    if patch.weights is None:
        out = linalg.tensor_apply((Ru, Rv, Rw), c, (1, 2, 3))
        w_new = None
    else:
        w = np.asarray(patch.weights, dtype=np.float64)
        h = np.concatenate([c * w[None, ..., None],
                            np.broadcast_to(w[None, ..., None], c.shape[:4] + (1,))],
                           axis=-1)
        hh = linalg.tensor_apply((Ru, Rv, Rw), h, (1, 2, 3))
        w_new = hh[0, ..., -1].copy()
        out = hh[..., :-1] / w_new[None, ..., None]
    newp = Patch(degrees=patch.degrees, knots=tuple(kn), weights=w_new, name=patch.name)
    return newp, (out[0] if single else out)
