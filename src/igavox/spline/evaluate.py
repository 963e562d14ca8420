"""Exact evaluation of B-spline / NURBS volumes and Bézier elements.

Points, first derivatives and Jacobians, rational included, vectorized over
many parameters.  Rational maps are evaluated in homogeneous coordinates
``(w x, w y, w z, w)`` and projected with the quotient rule.
"""

from __future__ import annotations

import numpy as np

from .basis import basis_functions, bernstein

__all__ = ["evaluate_volume", "evaluate_bezier", "homogeneous", "project"]

_CHUNK = 16384


def homogeneous(points: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """``(..., C)`` values and ``(...)`` weights to ``(..., C + 1)`` homogeneous form."""
    points = np.asarray(points, dtype=np.float64)
    if weights is None:
        w = np.ones(points.shape[:-1])
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(points.shape[:-1])
    return np.concatenate([points * w[..., None], w[..., None]], axis=-1)


def project(h: np.ndarray, dh: np.ndarray | None = None, weight_index: int = -1):
    """Homogeneous values (and derivatives) to Euclidean ones.

    Parameters
    ----------
    h : (M, C + 1) float64
    dh : (M, C + 1, 3) float64, optional
        Parametric derivatives of ``h``.
    weight_index : int
        Column of ``h`` holding the weight; the other columns are returned in
        their order.

    Returns
    -------
    x : (M, C) float64
    dx : (M, C, 3) float64
        Only when ``dh`` is given: ``dx = (dh[:C] - x dh[C]) / w``.
    """
    wi = weight_index % h.shape[1]
    keep = np.r_[0:wi, wi + 1:h.shape[1]]
    w = h[:, wi]
    x = h[:, keep] / w[:, None]
    if dh is None:
        return x
    dx = (dh[:, keep, :] - x[:, :, None] * dh[:, wi:wi + 1, :]) / w[:, None, None]
    return x, dx


def evaluate_volume(knots, degrees, control: np.ndarray, params: np.ndarray, *,
                    weights: np.ndarray | None = None, derivatives: bool = False):
    """Evaluate a trivariate B-spline or NURBS map.

    Parameters
    ----------
    knots : tuple of three (m_d,) float64
    degrees : (3,) int
    control : (nu, nv, nw, C) float64
        Euclidean control values (points, or field coefficients).
    params : (M, 3) float64
        Parameters ``(u, v, w)`` inside the knot domain.
    weights : (nu, nv, nw) float64, optional
        NURBS weights; the values are then rational.
    derivatives : bool
        Also return the parametric derivatives.

    Returns
    -------
    values : (M, C) float64
    jacobian : (M, C, 3) float64
        Only with ``derivatives=True``: ``jacobian[m, c, d] = d value_c / d u_d``.
    """
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    h = homogeneous(control, weights)
    C1 = h.shape[-1]
    M = params.shape[0]
    out = np.empty((M, C1))
    dout = np.empty((M, C1, 3)) if derivatives else None
    nd = 1 if derivatives else 0
    pu, pv, pw = degrees
    for s in range(0, M, _CHUNK):
        prm = params[s:s + _CHUNK]
        tabs = []
        for d in range(3):
            spans, ders = basis_functions(knots[d], degrees[d], prm[:, d],
                                          derivatives=nd)
            tabs.append((spans, ders))
        (su, Nu), (sv, Nv), (sw, Nw) = tabs
        iu = (su[:, None] - pu + np.arange(pu + 1))[:, :, None, None]
        iv = (sv[:, None] - pv + np.arange(pv + 1))[:, None, :, None]
        iw = (sw[:, None] - pw + np.arange(pw + 1))[:, None, None, :]
        local = h[iu, iv, iw]  # (m, pu+1, pv+1, pw+1, C1)
        out[s:s + _CHUNK] = _at_points(Nu[0], Nv[0], Nw[0], local)
        if derivatives:
            dout[s:s + _CHUNK, :, 0] = _at_points(Nu[1], Nv[0], Nw[0], local)
            dout[s:s + _CHUNK, :, 1] = _at_points(Nu[0], Nv[1], Nw[0], local)
            dout[s:s + _CHUNK, :, 2] = _at_points(Nu[0], Nv[0], Nw[1], local)
    return project(out, dout) if derivatives else project(out)


def _at_points(Na, Nb, Nc, local):
    """``sum_abc Na[m, a] Nb[m, b] Nc[m, c] local[m, a, b, c, :]``: ``(m, C)``.

    One direction at a time (c, then b, then a), in NumPy's own loops: the order
    of the sums is fixed by the shapes, never by a BLAS library's blocking.
    """
    t = np.einsum("mc,mabcx->mabx", Nc, local, optimize=False)
    t = np.einsum("mb,mabx->max", Nb, t, optimize=False)
    return np.einsum("ma,max->mx", Na, t, optimize=False)


def evaluate_bezier(control_h: np.ndarray, params: np.ndarray, *,
                    element: np.ndarray | None = None, derivatives: bool = False,
                    weight_index: int = -1):
    """Evaluate Bézier volume elements given in homogeneous form.

    Parameters
    ----------
    control_h : (E, p+1, q+1, r+1, C+1) float64
        Homogeneous control values of ``E`` elements of one degree triple.
    params : (M, 3) float64
        Element-local parameters in [0, 1]^3.
    element : (M,) int, optional
        Element of each parameter; ``None`` means ``E == 1`` or ``M == E``
        (point ``m`` in element ``m``).
    derivatives : bool
    weight_index : int
        Column holding the weight: -1 (last) for plain homogeneous data, 3 for
        :class:`~igavox.spline.extraction.BezierFrame` nets ``(wx, wy, wz, w, wf...)``.

    Returns
    -------
    values : (M, C) float64
    jacobian : (M, C, 3) float64, only with ``derivatives=True``
    """
    control_h = np.asarray(control_h, dtype=np.float64)
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    E, p1, q1, r1, C1 = control_h.shape
    M = params.shape[0]
    if element is None:
        element = np.zeros(M, np.int64) if E == 1 else np.arange(M)
    element = np.asarray(element, dtype=np.int64)
    nd = 1 if derivatives else 0
    out = np.empty((M, C1))
    dout = np.empty((M, C1, 3)) if derivatives else None
    for s in range(0, M, _CHUNK):
        prm = params[s:s + _CHUNK]
        Bu = bernstein(p1 - 1, prm[:, 0], derivatives=nd)
        Bv = bernstein(q1 - 1, prm[:, 1], derivatives=nd)
        Bw = bernstein(r1 - 1, prm[:, 2], derivatives=nd)
        local = control_h[element[s:s + _CHUNK]]
        out[s:s + _CHUNK] = _at_points(Bu[0], Bv[0], Bw[0], local)
        if derivatives:
            dout[s:s + _CHUNK, :, 0] = _at_points(Bu[1], Bv[0], Bw[0], local)
            dout[s:s + _CHUNK, :, 1] = _at_points(Bu[0], Bv[1], Bw[0], local)
            dout[s:s + _CHUNK, :, 2] = _at_points(Bu[0], Bv[0], Bw[1], local)
    return (project(out, dout, weight_index) if derivatives
            else project(out, weight_index=weight_index))
