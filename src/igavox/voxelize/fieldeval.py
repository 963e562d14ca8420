"""Field values at voxel centres: ``exact``, ``shepard`` (paper Eq. 5), ``nearest``.

* ``exact``: control-point fields come out of the inversion kernel (the spline
  field evaluated at the voxel's parametric coordinates); Gauss-point fields
  are interpolated by tensor-product Lagrange polynomials through the Gauss
  points in the element's parametric coordinates (:func:`gauss_lagrange`).
* ``shepard``: inverse-distance weighting with power ``p`` over the owner
  element's points: the control points acting on the element (control-point
  fields) or its Gauss points mapped to space (Gauss-point fields).
* ``nearest``: the value of the closest of those points.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .bezeval import MAX_P1, eval_bezier_point, locate

__all__ = ["element_of", "gauss_lagrange", "idw_points", "support_points", "eval_at"]


@njit(parallel=True, cache=True)
def element_of(out_patch, out_u, elem_shape, elem_off, breaks, break_ptr, out_elem, out_xi):
    """Global element and element-local coordinates of every voxel.

    Parameters
    ----------
    breaks : (B,) float64
        Distinct knots (element boundaries) of every patch and direction, concatenated.
    break_ptr : (P, 3) int64
        Offset of each patch/direction in ``breaks`` (``elem_shape + 1`` values).
    out_elem : (V,) int64 ; out_xi : (V, 3) float64
    """
    for i in prange(out_patch.shape[0]):
        p = out_patch[i]
        e = 0
        for d in range(3):
            lo = locate(breaks, break_ptr[p, d], elem_shape[p, d], out_u[i, d])
            a0, a1 = breaks[break_ptr[p, d] + lo], breaks[break_ptr[p, d] + lo + 1]
            out_xi[i, d] = (out_u[i, d] - a0) / (a1 - a0)
            e = e * elem_shape[p, d] + lo
        out_elem[i] = elem_off[p] + e


@njit(cache=True, inline="always")
def _lagrange(g, inv_den, x, out):
    # inv_den[a] = 1 / prod_{b != a} (g[a] - g[b]): no division per voxel
    n = g.shape[0]
    for a in range(n):
        v = inv_den[a]
        for b in range(n):
            if b != a:
                v *= x - g[b]
        out[a] = v


def lagrange_denominators(g: np.ndarray) -> np.ndarray:
    """``1 / prod_{b != a} (g[a] - g[b])`` for the Lagrange basis through ``g``."""
    g = np.asarray(g, np.float64)
    return np.array([1.0 / np.prod([g[a] - g[b] for b in range(len(g)) if b != a])
                     for a in range(len(g))])


def gauss_lagrange(out_elem, out_xi, gu, gv, gw, values, out):
    """Tensor Lagrange interpolation of Gauss-point values at element coordinates.

    Parameters
    ----------
    out_elem : (V,) int64 ; out_xi : (V, 3) float64
    gu, gv, gw : (g,) float64
        Element-local Gauss positions per direction.
    values : (E, gu*gv*gw, C) float64
    out : (V, C) float64
    """
    _gauss_lagrange(out_elem, out_xi, gu, gv, gw, lagrange_denominators(gu),
                    lagrange_denominators(gv), lagrange_denominators(gw), values, out)


@njit(parallel=True, cache=True)
def _gauss_lagrange(out_elem, out_xi, gu, gv, gw, du, dv, dw, values, out):
    C = values.shape[2]
    nu, nv, nw = gu.shape[0], gv.shape[0], gw.shape[0]
    n = out_elem.shape[0]
    n_chunks = (n + 2047) // 2048
    for chunk in prange(n_chunks):
        Lu = np.empty(nu)  # scratch once per chunk of voxels
        Lv = np.empty(nv)
        Lw = np.empty(nw)
        acc = np.empty(C)
        for i in range(chunk * 2048, min(n, chunk * 2048 + 2048)):
            _lagrange(gu, du, out_xi[i, 0], Lu)
            _lagrange(gv, dv, out_xi[i, 1], Lv)
            _lagrange(gw, dw, out_xi[i, 2], Lw)
            e = out_elem[i]
            for c in range(C):
                acc[c] = 0.0
            for a in range(nu):
                for b in range(nv):
                    lab = Lu[a] * Lv[b]
                    row = (a * nv + b) * nw
                    for k in range(nw):
                        w = lab * Lw[k]
                        for c in range(C):
                            acc[c] += w * values[e, row + k, c]
            for c in range(C):
                out[i, c] = acc[c]


@njit(parallel=True, cache=True)
def idw_points(voxels, nx, ny, origin, h, owner, pts_ptr, pts, vals, power, nearest, out):
    """Shepard (inverse distance, power ``power``) or nearest value per voxel.

    Parameters
    ----------
    voxels : (V,) int64
        Flat indices into the ``(Z, Y, X)`` grid; centres are computed here.
    nx, ny : int ; origin : (3,) float64 ; h : float
        Grid size along x and y, lower corner and voxel size.
    owner : (V,) int64
        Index of the point set (element) of each voxel.
    pts_ptr : (S + 1,) int64 ; pts : (M, 3) float64 ; vals : (M, C) float64
        Point sets, CSR.
    nearest : bool
    out : (V, C) float64
    """
    C = vals.shape[1]
    for i in prange(voxels.shape[0]):
        v = voxels[i]
        iz = v // (nx * ny)
        rem = v - iz * nx * ny
        iy = rem // nx
        ix = rem - iy * nx
        cx = origin[0] + (ix + 0.5) * h
        cy = origin[1] + (iy + 0.5) * h
        cz = origin[2] + (iz + 0.5) * h
        s = owner[i]
        a, b = pts_ptr[s], pts_ptr[s + 1]
        for c in range(C):
            out[i, c] = 0.0
        best = np.inf
        best_j = a
        wsum = 0.0
        exact = -1
        for j in range(a, b):
            d2 = (cx - pts[j, 0]) ** 2 + (cy - pts[j, 1]) ** 2 + (cz - pts[j, 2]) ** 2
            if d2 < best:
                best = d2
                best_j = j
            if nearest:
                continue
            if d2 == 0.0:
                exact = j
                break
            w = d2 ** (-0.5 * power)
            wsum += w
            for c in range(C):
                out[i, c] += w * vals[j, c]
        if nearest or exact >= 0:
            j = best_j if nearest else exact
            for c in range(C):
                out[i, c] = vals[j, c]
        else:
            for c in range(C):
                out[i, c] /= wsum


def support_points(model) -> tuple[np.ndarray, np.ndarray]:
    """Control points acting on every Bézier element (the paper's element points).

    Parameters
    ----------
    model : Model

    Returns
    -------
    ptr : (E + 1,) int64
    index : (M,) int64
        Control point indices per element (``(p+1)(q+1)(r+1)`` each).
    """
    idx = []
    for pid, p in enumerate(model.patches):
        spans = p.element_spans
        nu, nv, nw = p.shape
        off = model.cp_offsets[pid]
        du = spans[0][:, None] - p.degrees[0] + np.arange(p.degrees[0] + 1)
        dv = spans[1][:, None] - p.degrees[1] + np.arange(p.degrees[1] + 1)
        dw = spans[2][:, None] - p.degrees[2] + np.arange(p.degrees[2] + 1)
        # (eu, ev, ew, a, b, c) -> flat control point index
        flat = (du[:, None, None, :, None, None] * nv * nw
                + dv[None, :, None, None, :, None] * nw
                + dw[None, None, :, None, None, :])
        idx.append(off + flat.reshape(p.n_elements, -1))
    sizes = np.array([a.shape[1] for a in idx for _ in range(a.shape[0])], np.int64)
    ptr = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    return ptr, np.concatenate([a.reshape(-1) for a in idx]).astype(np.int64)


@njit(parallel=True, cache=True)
def eval_at(patch, u, nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, out):
    """Control-point fields at given patch parameters (``igavox fields add``).

    Parameters
    ----------
    patch : (V,) int ; u : (V, 3) float64
    nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr
        Element nets with ``C`` field columns and the element table (see
        :mod:`igavox.voxelize.bezeval`).
    out : (V, C) float64
    """
    C = nets.shape[1] - 4
    n = patch.shape[0]
    n_chunks = (n + 1023) // 1024
    for chunk in prange(n_chunks):
        x = np.empty(3)
        J = np.empty((3, 3))
        fv = np.empty(C)
        uu = np.empty(3)
        B = np.empty((3, MAX_P1))
        dB = np.empty((3, MAX_P1))
        for i in range(chunk * 1024, min(n, chunk * 1024 + 1024)):
            for d in range(3):
                uu[d] = u[i, d]
            eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr,
                              patch[i], uu, x, J, fv, B, dB)
            for c in range(C):
                out[i, c] = fv[c]
