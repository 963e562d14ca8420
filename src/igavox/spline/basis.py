"""Univariate B-spline and Bernstein bases, vectorized over many parameters.

Arrays in, arrays out.  These are the NumPy reference kernels that the
evaluation, extraction and quadrature code build on (NURBS Book A2.1-A2.3).
"""

from __future__ import annotations

import numpy as np
from math import comb

from ..linalg import gauss_legendre as _gauss_legendre

__all__ = ["find_spans", "basis_functions", "bernstein", "gauss_legendre",
           "unique_spans"]


def find_spans(knots: np.ndarray, degree: int, u: np.ndarray) -> np.ndarray:
    """Knot span index of every parameter (NURBS Book A2.1).

    Parameters
    ----------
    knots : (m + 1,) float64
        Open (clamped) knot vector.
    degree : int
    u : (M,) float64
        Parameters in ``[knots[degree], knots[-degree-1]]``; values outside are
        clamped to the end spans.

    Returns
    -------
    spans : (M,) int64
        ``i`` with ``knots[i] <= u < knots[i+1]`` and ``knots[i] < knots[i+1]``;
        the last non-empty span for ``u`` at the upper end.
    """
    knots = np.asarray(knots, dtype=np.float64)
    n = len(knots) - degree - 2  # index of the last basis function
    spans = np.searchsorted(knots, u, side="right") - 1
    return np.clip(spans, degree, n).astype(np.int64)


def basis_functions(knots: np.ndarray, degree: int, u: np.ndarray,
                    spans: np.ndarray | None = None, *, derivatives: int = 0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Non-zero B-spline basis functions and their derivatives (NURBS Book A2.3).

    Parameters
    ----------
    knots : (m + 1,) float64
    degree : int
    u : (M,) float64
    spans : (M,) int64, optional
        From :func:`find_spans`; computed when omitted.
    derivatives : int
        Highest derivative order ``k`` wanted.

    Returns
    -------
    spans : (M,) int64
    ders : (k + 1, M, degree + 1) float64
        ``ders[d, m, a]`` is the ``d``-th derivative of basis function
        ``spans[m] - degree + a`` at ``u[m]``.
    """
    u = np.atleast_1d(np.asarray(u, dtype=np.float64))
    knots = np.asarray(knots, dtype=np.float64)
    if spans is None:
        spans = find_spans(knots, degree, u)
    p = degree
    m = u.shape[0]
    ndu = np.zeros((p + 1, p + 1, m))
    ndu[0, 0] = 1.0
    left = np.zeros((p + 1, m))
    right = np.zeros((p + 1, m))
    for j in range(1, p + 1):
        left[j] = u - knots[spans + 1 - j]
        right[j] = knots[spans + j] - u
        saved = np.zeros(m)
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    nd = min(derivatives, p)
    ders = np.zeros((derivatives + 1, m, p + 1))
    for j in range(p + 1):
        ders[0, :, j] = ndu[j, p]
    a = np.zeros((2, p + 1, m))
    for r in range(p + 1):
        s1, s2 = 0, 1
        a[:] = 0.0
        a[0, 0] = 1.0
        for k in range(1, nd + 1):
            d = np.zeros(m)
            rk, pk = r - k, p - k
            if r >= k:
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d += a[s2, 0] * ndu[rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d += a[s2, j] * ndu[rk + j, pk]
            if r <= pk:
                a[s2, k] = -a[s1, k - 1] / ndu[pk + 1, r]
                d += a[s2, k] * ndu[r, pk]
            ders[k, :, r] = d
            s1, s2 = s2, s1
    fac = p
    for k in range(1, nd + 1):
        ders[k] *= fac
        fac *= p - k
    return spans, ders


def bernstein(degree: int, t: np.ndarray, *, derivatives: int = 0) -> np.ndarray:
    """Bernstein polynomials of one degree and their derivatives on [0, 1].

    Parameters
    ----------
    degree : int
    t : (M,) float64
    derivatives : int

    Returns
    -------
    B : (derivatives + 1, M, degree + 1) float64
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    out = np.zeros((derivatives + 1, t.shape[0], degree + 1))
    for d in range(derivatives + 1):
        if d > degree:
            break
        q = degree - d
        scale = float(np.prod(np.arange(degree, q, -1))) if d else 1.0
        for i in range(q + 1):
            b = comb(q, i) * t ** i * (1.0 - t) ** (q - i)
            # d-th derivative of B_{i,p} = p!/(p-d)! sum_k (-1)^(d-k) C(d,k) B_{i-k,p-d}
            for k in range(d + 1):
                out[d, :, i + k] += scale * (-1) ** (d - k) * comb(d, k) * b
    return out


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre points and weights mapped to [0, 1].

    Returns
    -------
    points : (n,) float64
    weights : (n,) float64
        Summing to 1.
    """
    x, w = _gauss_legendre(n)
    return 0.5 * (x + 1.0), 0.5 * w


def unique_spans(knots: np.ndarray, degree: int) -> np.ndarray:
    """Indices ``i`` of the non-empty knot spans ``[knots[i], knots[i+1])``.

    Returns
    -------
    spans : (n_elements,) int64
        In increasing parameter order; one per Bézier element in this direction.
    """
    knots = np.asarray(knots, dtype=np.float64)
    idx = np.arange(degree, len(knots) - degree - 1)
    return idx[knots[idx + 1] > knots[idx]].astype(np.int64)
