"""Patch tables for the voxel kernels: trivariate B-spline / NURBS evaluation in numba.

A :class:`PatchTable` flattens a model's topology (degrees, knot vectors,
control point offsets) into plain arrays once; per frame the kernels get the
homogeneous control points ``(N, 4) = (w x, w y, w z, w)`` and homogeneous
field coefficients ``(N, C) = w f``.  Evaluation happens in patch parameter
space (``u, v, w`` in the knot domains), so a Newton iteration may cross
element boundaries freely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["PatchTable", "find_span", "basis_ders1", "eval_point", "MAX_P1"]

#: Largest supported degree + 1 in the voxel kernels (scratch arrays are this size).
MAX_P1 = 11


@dataclass(frozen=True, kw_only=True, eq=False)
class PatchTable:
    """Flattened topology of a model.

    Attributes
    ----------
    degrees : (P, 3) int64
    shape : (P, 3) int64
        Control point grid per patch.
    knot_ptr : (P, 3) int64
        Offset of each knot vector in ``knots``.
    knot_len : (P, 3) int64
    knots : (K,) float64
        All knot vectors concatenated.
    cp_offset : (P,) int64
    domain : (P, 3, 2) float64
        Parameter domain per patch and direction.
    element_shape : (P, 3) int64
    element_offset : (P,) int64
    weights : (N,) float64
    """

    degrees: np.ndarray
    shape: np.ndarray
    knot_ptr: np.ndarray
    knot_len: np.ndarray
    knots: np.ndarray
    cp_offset: np.ndarray
    domain: np.ndarray
    element_shape: np.ndarray
    element_offset: np.ndarray
    weights: np.ndarray

    @classmethod
    def from_model(cls, model) -> "PatchTable":
        P = model.n_patches
        deg = np.array([p.degrees for p in model.patches], np.int64).reshape(P, 3)
        if deg.max() + 1 > MAX_P1:
            raise ValueError(f"degree {deg.max()} exceeds the voxel kernels' limit "
                             f"{MAX_P1 - 1}")
        shape = np.array([p.shape for p in model.patches], np.int64).reshape(P, 3)
        kl = np.array([[len(k) for k in p.knots] for p in model.patches], np.int64)
        kp = np.cumsum(np.r_[0, kl.reshape(-1)])[:-1].reshape(P, 3)
        knots = np.concatenate([np.asarray(k, np.float64) for p in model.patches
                                for k in p.knots])
        dom = np.empty((P, 3, 2))
        for i, p in enumerate(model.patches):
            for d in range(3):
                dom[i, d] = p.knots[d][p.degrees[d]], p.knots[d][-p.degrees[d] - 1]
        es = np.array([p.element_shape for p in model.patches], np.int64).reshape(P, 3)
        return cls(degrees=deg, shape=shape, knot_ptr=kp, knot_len=kl, knots=knots,
                   cp_offset=np.asarray(model.cp_offsets[:-1], np.int64), domain=dom,
                   element_shape=es,
                   element_offset=np.asarray(model.element_offsets[:-1], np.int64),
                   weights=model.weights_flat())

    def homogeneous(self, points: np.ndarray) -> np.ndarray:
        """``(N, 4)`` ``(w x, w y, w z, w)`` of one frame's control points."""
        w = self.weights
        return np.ascontiguousarray(np.concatenate([points * w[:, None], w[:, None]], 1))


@njit(cache=True)
def find_span(knots, off, n_knots, p, u):
    """Knot span of ``u`` in ``knots[off:off+n_knots]`` (clamped to the domain)."""
    lo = off + p
    hi = off + n_knots - p - 2  # last non-empty span index (absolute)
    if u >= knots[hi + 1]:
        # the upper end belongs to the last non-empty span
        while hi > lo and knots[hi] == knots[hi + 1]:
            hi -= 1
        return hi - off
    if u <= knots[lo]:
        while lo < hi and knots[lo] == knots[lo + 1]:
            lo += 1
        return lo - off
    a, b = lo, hi + 1
    while b - a > 1:
        m = (a + b) // 2
        if u < knots[m]:
            b = m
        else:
            a = m
    return a - off


@njit(cache=True, fastmath=True)
def basis_ders1(knots, off, p, span, u, N, dN, left, right, ndu):
    """Non-zero basis functions and first derivatives at ``u`` (NURBS Book A2.3, n=1).

    Writes ``N[0:p+1]`` and ``dN[0:p+1]``; ``left``, ``right`` and ``ndu``
    ``(MAX_P1, MAX_P1)`` are scratch.  A span whose p knots on either side
    are all equal (a Bézier span, such as every Hermite element) takes the
    Bernstein recursion instead: no divisions.
    """
    a = knots[off + span]
    b = knots[off + span + 1]
    if knots[off + span - p + 1] == a and knots[off + span + p] == b:
        inv = 1.0 / (b - a)
        t = (u - a) * inv
        s1 = 1.0 - t
        # Bernstein polynomials of degree p - 1, then the derivative and degree p
        N[0] = 1.0
        for k in range(1, p):
            saved = 0.0
            for j in range(k):
                tmp = N[j]
                N[j] = saved + s1 * tmp
                saved = t * tmp
            N[k] = saved
        for j in range(p + 1):
            lo = N[j - 1] if j >= 1 else 0.0
            hi = N[j] if j < p else 0.0
            dN[j] = p * (lo - hi) * inv
        saved = 0.0
        for j in range(p):
            tmp = N[j]
            N[j] = saved + s1 * tmp
            saved = t * tmp
        N[p] = saved
        return
    ndu[0, 0] = 1.0
    for j in range(1, p + 1):
        left[j] = u - knots[off + span + 1 - j]
        right[j] = knots[off + span + j] - u
        saved = 0.0
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    for j in range(p + 1):
        N[j] = ndu[j, p]
    if p == 0:
        dN[0] = 0.0
        return
    for r in range(p + 1):
        d = 0.0
        if r >= 1:
            d += ndu[r - 1, p - 1] / ndu[p, r - 1]
        if r <= p - 1:
            d -= ndu[r, p - 1] / ndu[p, r]
        dN[r] = p * d


@njit(cache=True, fastmath=True)
def eval_point(tab_deg, tab_shape, tab_kp, tab_kl, knots, tab_cpoff, patch, u, H, F,
               out_x, out_J, out_f, spans, Nb, dNb, left, right, ndu):
    """Point, Jacobian and (optionally) homogeneous fields of one patch at (u, v, w).

    Parameters
    ----------
    H : (N, 4) float64
        Homogeneous control points of the frame.
    F : (N, C) float64
        Homogeneous field coefficients (``w f``); ``C`` may be 0.
    out_x : (3,) ; out_J : (3, 3) ``J[c, d] = d x_c / d u_d`` ; out_f : (C,)
    spans : (3,) int64 scratch/out ; Nb, dNb : (3, MAX_P1) scratch.
    """
    for d in range(3):
        p = tab_deg[patch, d]
        s = find_span(knots, tab_kp[patch, d], tab_kl[patch, d], p, u[d])
        spans[d] = s
        basis_ders1(knots, tab_kp[patch, d], p, s, u[d], Nb[d], dNb[d], left, right, ndu)
    pu, pv, pw = tab_deg[patch, 0], tab_deg[patch, 1], tab_deg[patch, 2]
    nv, nw = tab_shape[patch, 1], tab_shape[patch, 2]
    off = tab_cpoff[patch]
    C = F.shape[1]
    for c in range(C):
        out_f[c] = 0.0
    # sum factorization: contract w (value and d/dw), then v, then u
    h0 = h1 = h2 = h3 = 0.0
    du0 = du1 = du2 = du3 = 0.0
    dv0 = dv1 = dv2 = dv3 = 0.0
    dw0 = dw1 = dw2 = dw3 = 0.0
    for a in range(pu + 1):
        ia = spans[0] - pu + a
        # S*: contraction over (b, c) for this a
        s0 = s1 = s2 = s3 = 0.0      # N_v N_w
        sv0 = sv1 = sv2 = sv3 = 0.0  # dN_v N_w
        sw0 = sw1 = sw2 = sw3 = 0.0  # N_v dN_w
        for b in range(pv + 1):
            ib = spans[1] - pv + b
            row0 = off + (ia * nv + ib) * nw + spans[2] - pw
            t0 = t1 = t2 = t3 = 0.0
            tw0 = tw1 = tw2 = tw3 = 0.0
            for c in range(pw + 1):
                row = row0 + c
                nc, dc = Nb[2, c], dNb[2, c]
                x0, x1, x2, x3 = H[row, 0], H[row, 1], H[row, 2], H[row, 3]
                t0 += nc * x0
                t1 += nc * x1
                t2 += nc * x2
                t3 += nc * x3
                tw0 += dc * x0
                tw1 += dc * x1
                tw2 += dc * x2
                tw3 += dc * x3
            nb, db = Nb[1, b], dNb[1, b]
            s0 += nb * t0
            s1 += nb * t1
            s2 += nb * t2
            s3 += nb * t3
            sv0 += db * t0
            sv1 += db * t1
            sv2 += db * t2
            sv3 += db * t3
            sw0 += nb * tw0
            sw1 += nb * tw1
            sw2 += nb * tw2
            sw3 += nb * tw3
            if C:
                wab = Nb[0, a] * nb
                for c in range(pw + 1):
                    wv = wab * Nb[2, c]
                    for k in range(C):
                        out_f[k] += wv * F[row0 + c, k]
        na, da = Nb[0, a], dNb[0, a]
        h0 += na * s0
        h1 += na * s1
        h2 += na * s2
        h3 += na * s3
        du0 += da * s0
        du1 += da * s1
        du2 += da * s2
        du3 += da * s3
        dv0 += na * sv0
        dv1 += na * sv1
        dv2 += na * sv2
        dv3 += na * sv3
        dw0 += na * sw0
        dw1 += na * sw1
        dw2 += na * sw2
        dw3 += na * sw3
    iw = 1.0 / h3
    out_x[0], out_x[1], out_x[2] = h0 * iw, h1 * iw, h2 * iw
    out_J[0, 0] = (du0 - out_x[0] * du3) * iw
    out_J[1, 0] = (du1 - out_x[1] * du3) * iw
    out_J[2, 0] = (du2 - out_x[2] * du3) * iw
    out_J[0, 1] = (dv0 - out_x[0] * dv3) * iw
    out_J[1, 1] = (dv1 - out_x[1] * dv3) * iw
    out_J[2, 1] = (dv2 - out_x[2] * dv3) * iw
    out_J[0, 2] = (dw0 - out_x[0] * dw3) * iw
    out_J[1, 2] = (dw1 - out_x[1] * dw3) * iw
    out_J[2, 2] = (dw2 - out_x[2] * dw3) * iw
    for k in range(C):
        out_f[k] *= iw
