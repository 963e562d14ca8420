"""Numba kernels of the spline stage (plain arrays in, plain arrays out).

Each kernel has a NumPy / SciPy twin that the tests compare against.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..jit import HOT_EXACT

__all__ = ["csr_matmul", "csr_row_into"]


@njit(**HOT_EXACT)
def csr_row_into(indptr, indices, data, X, out, r, c0, n):
    """``out[r, c0:c0+n] = (A @ X)[r, c0:c0+n]`` for CSR ``A``, ``n <= 4`` columns at a
    time accumulated in registers (writing partial sums to ``out`` column by column is
    several times slower).  Shared by the CPU kernels and the CUDA extraction kernel."""
    a0 = a1 = a2 = a3 = 0.0
    for j in range(indptr[r], indptr[r + 1]):
        v = data[j]
        c = indices[j]
        a0 += v * X[c, c0]
        if n > 1:
            a1 += v * X[c, c0 + 1]
        if n > 2:
            a2 += v * X[c, c0 + 2]
        if n > 3:
            a3 += v * X[c, c0 + 3]
    out[r, c0] = a0
    if n > 1:
        out[r, c0 + 1] = a1
    if n > 2:
        out[r, c0 + 2] = a2
    if n > 3:
        out[r, c0 + 3] = a3


@njit(parallel=True, cache=True)
def _csr_matmul4(indptr, indices, data, X, out):
    # the geometry case (w x, w y, w z, w): one pass, four accumulators
    for r in prange(indptr.shape[0] - 1):
        csr_row_into(indptr, indices, data, X, out, r, 0, 4)


@njit(parallel=True, cache=True)
def _csr_matmul_cols(indptr, indices, data, X, out, c0, n):
    for r in prange(indptr.shape[0] - 1):
        csr_row_into(indptr, indices, data, X, out, r, c0, n)


def csr_matmul(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
               X: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Sparse CSR matrix times a dense matrix, parallel over rows.

    Twin of ``scipy.sparse.csr_matrix((data, indices, indptr)) @ X``; rows are
    independent so threads never share an output row.

    Parameters
    ----------
    indptr : (R + 1,) int
    indices : (nnz,) int
    data : (nnz,) float64
    X : (N, K) float64, C-contiguous
    out : (R, K) float64, optional
        Reused output buffer (first-touch page faults of a fresh 100 MB array
        cost more than the product itself on small machines).

    Returns
    -------
    out : (R, K) float64
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    shape = (indptr.shape[0] - 1, X.shape[1])
    if out is None or out.shape != shape or not out.flags.c_contiguous:
        out = np.empty(shape)
    K = X.shape[1]
    if K == 4:
        _csr_matmul4(indptr, indices, data, X, out)
    else:
        for c0 in range(0, K, 4):
            _csr_matmul_cols(indptr, indices, data, X, out, c0, min(4, K - c0))
    return out


@njit(cache=True)
def _corner_det(nets, e, corner):
    P, Q, R = nets.shape[1] - 1, nets.shape[2] - 1, nets.shape[3] - 1
    cu, cv, cw = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
    i, j, k = cu * P, cv * Q, cw * R
    iu = i - 1 if cu else i + 1
    jv = j - 1 if cv else j + 1
    kw = k - 1 if cw else k + 1
    su = -P if cu else P
    sv = -Q if cv else Q
    sw = -R if cw else R
    w = nets[e, i, j, k, 3]
    dwu = su * (nets[e, iu, j, k, 3] - w)
    dwv = sv * (nets[e, i, jv, k, 3] - w)
    dww = sw * (nets[e, i, j, kw, 3] - w)
    # columns of J: d x / d u, d v, d w (quotient rule on homogeneous differences);
    # one reciprocal instead of twelve divisions
    iw = 1.0 / w
    x0 = nets[e, i, j, k, 0] * iw
    x1 = nets[e, i, j, k, 1] * iw
    x2 = nets[e, i, j, k, 2] * iw
    a00 = (su * (nets[e, iu, j, k, 0] - nets[e, i, j, k, 0]) - x0 * dwu) * iw
    a10 = (su * (nets[e, iu, j, k, 1] - nets[e, i, j, k, 1]) - x1 * dwu) * iw
    a20 = (su * (nets[e, iu, j, k, 2] - nets[e, i, j, k, 2]) - x2 * dwu) * iw
    a01 = (sv * (nets[e, i, jv, k, 0] - nets[e, i, j, k, 0]) - x0 * dwv) * iw
    a11 = (sv * (nets[e, i, jv, k, 1] - nets[e, i, j, k, 1]) - x1 * dwv) * iw
    a21 = (sv * (nets[e, i, jv, k, 2] - nets[e, i, j, k, 2]) - x2 * dwv) * iw
    a02 = (sw * (nets[e, i, j, kw, 0] - nets[e, i, j, k, 0]) - x0 * dww) * iw
    a12 = (sw * (nets[e, i, j, kw, 1] - nets[e, i, j, k, 1]) - x1 * dww) * iw
    a22 = (sw * (nets[e, i, j, kw, 2] - nets[e, i, j, k, 2]) - x2 * dww) * iw
    return (a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20)
            + a02 * (a10 * a21 - a11 * a20))


@njit(cache=True)
def _corner_scale(nets, e):
    """Cube of the diagonal of the box of the 8 corner points (1 if they coincide)."""
    P, Q, R = nets.shape[1] - 1, nets.shape[2] - 1, nets.shape[3] - 1
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    for corner in range(8):
        i, j, k = (corner & 1) * P, ((corner >> 1) & 1) * Q, ((corner >> 2) & 1) * R
        iw = 1.0 / nets[e, i, j, k, 3]
        x0, x1, x2 = nets[e, i, j, k, 0] * iw, nets[e, i, j, k, 1] * iw, nets[e, i, j, k, 2] * iw
        lo0, lo1, lo2 = min(lo0, x0), min(lo1, x1), min(lo2, x2)
        hi0, hi1, hi2 = max(hi0, x0), max(hi1, x1), max(hi2, x2)
    d2 = (hi0 - lo0) ** 2 + (hi1 - lo1) ** 2 + (hi2 - lo2) ** 2
    return d2 ** 1.5 if d2 > 0 else 1.0


@njit(parallel=True, cache=True)
def element_checks(nets, dets, boxes):
    """Corner det J (divided by the cube of the corner-box diagonal) and net boxes.

    Parameters
    ----------
    nets : (E, p+1, q+1, r+1, K >= 4) float64
    dets : (E, 8) float64
        Output: dimensionless det J at the corners (see :func:`corner_jacobians`).
    boxes : (E, 2, 3) float64
        Output: box of the Euclidean control net.
    """
    E = nets.shape[0]
    for e in prange(E):
        for c in range(3):
            boxes[e, 0, c] = np.inf
            boxes[e, 1, c] = -np.inf
        for a in range(nets.shape[1]):
            for b in range(nets.shape[2]):
                for k in range(nets.shape[3]):
                    iw = 1.0 / nets[e, a, b, k, 3]
                    for c in range(3):
                        v = nets[e, a, b, k, c] * iw
                        if v < boxes[e, 0, c]:
                            boxes[e, 0, c] = v
                        if v > boxes[e, 1, c]:
                            boxes[e, 1, c] = v
        scale = _corner_scale(nets, e)
        for corner in range(8):
            dets[e, corner] = _corner_det(nets, e, corner) / scale


@njit(parallel=True, cache=True)
def corner_jacobians(nets, out):
    """Determinant of the Jacobian at the 8 corners of every Bézier element.

    Twin of evaluating :func:`igavox.spline.evaluate.evaluate_bezier` with
    ``derivatives=True`` at the corners; at a corner only the control points
    on the three incident edges matter, so this is exact and cheap.

    Parameters
    ----------
    nets : (E, p+1, q+1, r+1, K >= 4) float64
        Homogeneous nets ``(w x, w y, w z, w, ...)``.
    out : (E, 8) float64
        ``det(d x / d xi)`` in element-local coordinates at corner
        ``cu + 2 cv + 4 cw``; 0 where an edge is collapsed.
    """
    for e in prange(nets.shape[0]):
        for corner in range(8):
            out[e, corner] = _corner_det(nets, e, corner)


@njit(cache=True)
def _face_flux_one(nets, f, Bs, dBs, Bt, dBt, weights, T0, T1):
    A, B = nets.shape[1], nets.shape[2]
    q = Bs.shape[0]
    # stage over s: T0[i, b, c] = sum_a Bs[i, a] H[a, b, c], T1 with dBs
    T0[:] = 0.0
    T1[:] = 0.0
    for i in range(q):
        for a in range(A):
            b0 = Bs[i, a]
            b1 = dBs[i, a]
            for b in range(B):
                for c in range(4):
                    h = nets[f, a, b, c]
                    T0[i, b, c] += b0 * h
                    T1[i, b, c] += b1 * h
    acc = 0.0
    for i in range(q):
        for j in range(q):
            v0 = v1 = v2 = v3 = 0.0
            s0 = s1 = s2 = s3 = 0.0
            t0 = t1 = t2 = t3 = 0.0
            for b in range(B):
                c0 = Bt[j, b]
                c1 = dBt[j, b]
                v0 += c0 * T0[i, b, 0]
                v1 += c0 * T0[i, b, 1]
                v2 += c0 * T0[i, b, 2]
                v3 += c0 * T0[i, b, 3]
                s0 += c0 * T1[i, b, 0]
                s1 += c0 * T1[i, b, 1]
                s2 += c0 * T1[i, b, 2]
                s3 += c0 * T1[i, b, 3]
                t0 += c1 * T0[i, b, 0]
                t1 += c1 * T0[i, b, 1]
                t2 += c1 * T0[i, b, 2]
                t3 += c1 * T0[i, b, 3]
            iw = 1.0 / v3
            x0, x1, x2 = v0 * iw, v1 * iw, v2 * iw
            xs0, xs1, xs2 = (s0 - x0 * s3) * iw, (s1 - x1 * s3) * iw, (s2 - x2 * s3) * iw
            xt0, xt1, xt2 = (t0 - x0 * t3) * iw, (t1 - x1 * t3) * iw, (t2 - x2 * t3) * iw
            n0 = xs1 * xt2 - xs2 * xt1
            n1 = xs2 * xt0 - xs0 * xt2
            n2 = xs0 * xt1 - xs1 * xt0
            acc += weights[i, j] * (x0 * n0 + x1 * n1 + x2 * n2)
    return acc


@njit(parallel=True, cache=True)
def face_flux(nets, Bs, dBs, Bt, dBt, weights, out):
    """``int x . (x_s x x_t) ds dt`` over every Bézier face (Gauss quadrature).

    Twin of the NumPy quadrature in ``tests/test_quadrature.py``.

    Parameters
    ----------
    nets : (F, a+1, b+1, 4) float64
        Homogeneous face nets.
    Bs, dBs : (q, a+1) float64
        Bernstein values / derivatives at the Gauss points in s.
    Bt, dBt : (q, b+1) float64
    weights : (q, q) float64
        Tensor Gauss weights.
    out : (F,) float64
    """
    F = nets.shape[0]
    q, B = Bs.shape[0], nets.shape[2]
    n_chunks = (F + 511) // 512
    for chunk in prange(n_chunks):
        T0 = np.empty((q, B, 4))  # scratch once per chunk of faces
        T1 = np.empty((q, B, 4))
        for f in range(chunk * 512, min(F, chunk * 512 + 512)):
            out[f] = _face_flux_one(nets, f, Bs, dBs, Bt, dBt, weights, T0, T1)


@njit(cache=True)
def _tensor_dets(nets, e, Bu, dBu, Bv, dBv, Bw, dBw, A, C, D, out, row, col0):
    """det J of element ``e`` at the tensor grid, written to ``out[row, col0:]``."""
    P1, Q1, R1 = nets.shape[1], nets.shape[2], nets.shape[3]
    gu, gv, gw = Bu.shape[0], Bv.shape[0], Bw.shape[0]
    A[:] = 0.0
    C[:] = 0.0
    for i in range(gu):
        for a in range(P1):
            b0 = Bu[i, a]
            b1 = dBu[i, a]
            for b in range(Q1):
                for c in range(R1):
                    for x in range(4):
                        h = nets[e, a, b, c, x]
                        A[0, i, b, c, x] += b0 * h
                        A[1, i, b, c, x] += b1 * h
    for i in range(gu):
        for j in range(gv):
            for b in range(Q1):
                c0 = Bv[j, b]
                c1 = dBv[j, b]
                for c in range(R1):
                    for x in range(4):
                        C[0, i, j, c, x] += c0 * A[0, i, b, c, x]
                        C[1, i, j, c, x] += c0 * A[1, i, b, c, x]
                        C[2, i, j, c, x] += c1 * A[0, i, b, c, x]
    for i in range(gu):
        for j in range(gv):
            for k in range(gw):
                D[:] = 0.0
                for c in range(R1):
                    e0 = Bw[k, c]
                    e1 = dBw[k, c]
                    for x in range(4):
                        D[0, x] += e0 * C[0, i, j, c, x]
                        D[1, x] += e0 * C[1, i, j, c, x]
                        D[2, x] += e0 * C[2, i, j, c, x]
                        D[3, x] += e1 * C[0, i, j, c, x]
                iw = 1.0 / D[0, 3]
                x0, x1, x2 = D[0, 0] * iw, D[0, 1] * iw, D[0, 2] * iw
                a00 = (D[1, 0] - x0 * D[1, 3]) * iw
                a10 = (D[1, 1] - x1 * D[1, 3]) * iw
                a20 = (D[1, 2] - x2 * D[1, 3]) * iw
                a01 = (D[2, 0] - x0 * D[2, 3]) * iw
                a11 = (D[2, 1] - x1 * D[2, 3]) * iw
                a21 = (D[2, 2] - x2 * D[2, 3]) * iw
                a02 = (D[3, 0] - x0 * D[3, 3]) * iw
                a12 = (D[3, 1] - x1 * D[3, 3]) * iw
                a22 = (D[3, 2] - x2 * D[3, 3]) * iw
                out[row, col0 + (i * gv + j) * gw + k] = (
                    a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20)
                    + a02 * (a10 * a21 - a11 * a20))


@njit(parallel=True, cache=True)
def tensor_jacobians(nets, Bu, dBu, Bv, dBv, Bw, dBw, out):
    """det J at a tensor grid of element-local points of every Bézier element.

    Sum factorization (contract u, then v, then w) in homogeneous
    coordinates, then the quotient rule.  Twin: the naive triple sum in
    ``tests/_naive.py``.

    Parameters
    ----------
    nets : (E, p+1, q+1, r+1, K >= 4) float64
    Bu, dBu : (gu, p+1) float64
        Bernstein values and derivatives at the points in u; likewise v, w.
    out : (E, gu * gv * gw) float64
        Point ``(i, j, k)`` at ``i * gv * gw + j * gw + k``.
    """
    E, P1, Q1, R1, _ = nets.shape
    gu, gv = Bu.shape[0], Bv.shape[0]
    n_chunks = (E + 255) // 256
    for chunk in prange(n_chunks):
        # scratch buffers once per chunk of elements, not per element
        A = np.empty((2, gu, Q1, R1, 4))
        C = np.empty((3, gu, gv, R1, 4))
        D = np.empty((4, 4))
        for e in range(chunk * 256, min(E, chunk * 256 + 256)):
            _tensor_dets(nets, e, Bu, dBu, Bv, dBv, Bw, dBw, A, C, D, out, e, 0)


@njit(parallel=True, cache=True)
def element_summary(flat, corner_rows, corner_scale, weights, tol, emin, emax, degenerate):
    """Per element: min / max of the dimensionless det J samples, and degeneracy.

    Samples are the 8 corners and the points whose evaluation weights are
    given, divided by the cube of the diagonal of the box of the 8 corner
    points.  An element is degenerate when a corner sample is within ``tol``
    of zero.  Working on flattened nets with precomputed index and weight
    tables keeps the inner loops short and contiguous.

    Parameters
    ----------
    flat : (E, n_b, K >= 4) float64
        Homogeneous nets with the Bézier points flattened (C order).
    corner_rows : (8, 4) int64
        Per corner ``cu + 2 cv + 4 cw``: the flat rows of the corner and of its
        neighbours along u, v and w.
    corner_scale : (8, 3) float64
        ``+-p, +-q, +-r``: the one-sided difference factors at each corner.
    weights : (S, 4, n_b) float64
        Per sample point, the Bernstein weights of the value and of d/du, d/dv,
        d/dw (``S`` may be 0).
    tol : float
    emin, emax : (E,) float64 ; degenerate : (E,) bool
    """
    E, nb = flat.shape[0], flat.shape[1]
    S = weights.shape[0]
    for e in prange(E):
        lo0 = lo1 = lo2 = np.inf
        hi0 = hi1 = hi2 = -np.inf
        for corner in range(8):
            r0 = corner_rows[corner, 0]
            iw = 1.0 / flat[e, r0, 3]
            x0, x1, x2 = flat[e, r0, 0] * iw, flat[e, r0, 1] * iw, flat[e, r0, 2] * iw
            lo0, lo1, lo2 = min(lo0, x0), min(lo1, x1), min(lo2, x2)
            hi0, hi1, hi2 = max(hi0, x0), max(hi1, x1), max(hi2, x2)
        d2 = (hi0 - lo0) ** 2 + (hi1 - lo1) ** 2 + (hi2 - lo2) ** 2
        inv_scale = 1.0 / d2 ** 1.5 if d2 > 0 else 1.0
        lo = np.inf
        hi = -np.inf
        deg = False
        for corner in range(8):
            r0 = corner_rows[corner, 0]
            w = flat[e, r0, 3]
            iw = 1.0 / w
            x0 = flat[e, r0, 0] * iw
            x1 = flat[e, r0, 1] * iw
            x2 = flat[e, r0, 2] * iw
            # J[:, d] = s_d (h_nb - h_0)[:3] - x s_d (w_nb - w_0), all over w
            r = corner_rows[corner, 1]
            s_ = corner_scale[corner, 0]
            dw = s_ * (flat[e, r, 3] - w)
            a00 = (s_ * (flat[e, r, 0] - flat[e, r0, 0]) - x0 * dw) * iw
            a10 = (s_ * (flat[e, r, 1] - flat[e, r0, 1]) - x1 * dw) * iw
            a20 = (s_ * (flat[e, r, 2] - flat[e, r0, 2]) - x2 * dw) * iw
            r = corner_rows[corner, 2]
            s_ = corner_scale[corner, 1]
            dw = s_ * (flat[e, r, 3] - w)
            a01 = (s_ * (flat[e, r, 0] - flat[e, r0, 0]) - x0 * dw) * iw
            a11 = (s_ * (flat[e, r, 1] - flat[e, r0, 1]) - x1 * dw) * iw
            a21 = (s_ * (flat[e, r, 2] - flat[e, r0, 2]) - x2 * dw) * iw
            r = corner_rows[corner, 3]
            s_ = corner_scale[corner, 2]
            dw = s_ * (flat[e, r, 3] - w)
            a02 = (s_ * (flat[e, r, 0] - flat[e, r0, 0]) - x0 * dw) * iw
            a12 = (s_ * (flat[e, r, 1] - flat[e, r0, 1]) - x1 * dw) * iw
            a22 = (s_ * (flat[e, r, 2] - flat[e, r0, 2]) - x2 * dw) * iw
            d = (a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20)
                 + a02 * (a10 * a21 - a11 * a20)) * inv_scale
            lo = min(lo, d)
            hi = max(hi, d)
            if abs(d) <= tol:
                deg = True
        for q in range(S):
            h0 = h1 = h2 = h3 = 0.0
            u0 = u1 = u2 = u3 = 0.0
            v0 = v1 = v2 = v3 = 0.0
            t0 = t1 = t2 = t3 = 0.0
            for a in range(nb):
                c0, c1, c2, c3 = flat[e, a, 0], flat[e, a, 1], flat[e, a, 2], flat[e, a, 3]
                b = weights[q, 0, a]
                h0 += b * c0
                h1 += b * c1
                h2 += b * c2
                h3 += b * c3
                b = weights[q, 1, a]
                u0 += b * c0
                u1 += b * c1
                u2 += b * c2
                u3 += b * c3
                b = weights[q, 2, a]
                v0 += b * c0
                v1 += b * c1
                v2 += b * c2
                v3 += b * c3
                b = weights[q, 3, a]
                t0 += b * c0
                t1 += b * c1
                t2 += b * c2
                t3 += b * c3
            iw = 1.0 / h3
            x0, x1, x2 = h0 * iw, h1 * iw, h2 * iw
            a00 = (u0 - x0 * u3) * iw
            a10 = (u1 - x1 * u3) * iw
            a20 = (u2 - x2 * u3) * iw
            a01 = (v0 - x0 * v3) * iw
            a11 = (v1 - x1 * v3) * iw
            a21 = (v2 - x2 * v3) * iw
            a02 = (t0 - x0 * t3) * iw
            a12 = (t1 - x1 * t3) * iw
            a22 = (t2 - x2 * t3) * iw
            d = (a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20)
                 + a02 * (a10 * a21 - a11 * a20)) * inv_scale
            lo = min(lo, d)
            hi = max(hi, d)
        emin[e] = lo
        emax[e] = hi
        degenerate[e] = deg


@njit(parallel=True, cache=True)
def net_boxes(nets, out):
    """Axis-aligned box of every Euclidean control net (contains the element).

    Parameters
    ----------
    nets : (E, n, K >= 4) float64
        Homogeneous nets flattened over the control points.
    out : (E, 2, 3) float64
        ``out[e, 0]`` minimum, ``out[e, 1]`` maximum corner.
    """
    for e in prange(nets.shape[0]):
        for c in range(3):
            out[e, 0, c] = np.inf
            out[e, 1, c] = -np.inf
        for a in range(nets.shape[1]):
            iw = 1.0 / nets[e, a, 3]
            for c in range(3):
                v = nets[e, a, c] * iw
                if v < out[e, 0, c]:
                    out[e, 0, c] = v
                if v > out[e, 1, c]:
                    out[e, 1, c] = v


@njit(parallel=True, cache=True)
def gather_rows4(src, rows, out):
    """``out[i, :] = src[rows[i], :4]``: the face nets cut from the element nets.

    Twin of ``np.take(src[:, :4], rows, axis=0)``, parallel over rows.

    Parameters
    ----------
    src : (R, K >= 4) float64 ; rows : (M,) int64 ; out : (M, 4) float64
    """
    for i in prange(rows.shape[0]):
        r = rows[i]
        out[i, 0] = src[r, 0]
        out[i, 1] = src[r, 1]
        out[i, 2] = src[r, 2]
        out[i, 3] = src[r, 3]


@njit(parallel=True, cache=True)
def frames_net_box(indptr, indices, data, points, w, out):
    """Box of the Euclidean nets ``op @ homogeneous(points[t])`` of every frame ``t``.

    The fused twin of :func:`csr_matmul` (geometry columns) followed by
    :func:`net_boxes` over all rows, without the nets: the same products and
    sums in the same order, so the same box to the last bit.

    Parameters
    ----------
    indptr, indices, data : CSR operator (rows = control points of the nets)
    points : (T, N, 3) float64
        Control points of T frames.
    w : (N,) float64
        Weights.
    out : (T, 2, 3) float64
        Output: per frame the minimum and maximum corner.
    """
    for t in prange(points.shape[0]):
        for c in range(3):
            out[t, 0, c] = np.inf
            out[t, 1, c] = -np.inf
        for r in range(indptr.shape[0] - 1):
            a0 = a1 = a2 = a3 = 0.0
            for j in range(indptr[r], indptr[r + 1]):
                v = data[j]
                c = indices[j]
                wc = w[c]
                a0 += v * (points[t, c, 0] * wc)
                a1 += v * (points[t, c, 1] * wc)
                a2 += v * (points[t, c, 2] * wc)
                a3 += v * wc
            iw = 1.0 / a3
            for c, a in ((0, a0), (1, a1), (2, a2)):
                x = a * iw
                if x < out[t, 0, c]:
                    out[t, 0, c] = x
                if x > out[t, 1, c]:
                    out[t, 1, c] = x
