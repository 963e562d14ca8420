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

import math

import numpy as np
from numba import njit, prange

from ...jit import HOT, TASK_CONTRACT
from ...threads import chunk_tasks

from ...derived import derive_point, quantity_code
from ..bezeval import CONTRACT, MAX_P1, eval_bezier_point, locate

__all__ = ["gauss_lagrange", "support_points", "eval_at", "derive_codes",
           "scatter_fields", "gauss_fields", "point_fields", "lagrange_denominators"]


@njit(**HOT)
def _element_local(p, u0, u1, u2, elem_shape, elem_off, breaks, break_ptr, xi):
    """Global element of patch ``p`` containing ``u`` and element-local ``xi``."""
    e = 0
    for d in range(3):
        x = u0 if d == 0 else (u1 if d == 1 else u2)
        lo = locate(breaks, break_ptr[p, d], elem_shape[p, d], x)
        a0, a1 = breaks[break_ptr[p, d] + lo], breaks[break_ptr[p, d] + lo + 1]
        xi[d] = (x - a0) / (a1 - a0)
        e = e * elem_shape[p, d] + lo
    return elem_off[p] + e


@njit(**HOT)
def _lagrange(g, inv_den, x, out):
    # inv_den[a] = 1 / prod_{b != a} (g[a] - g[b]): no division per voxel
    n = g.shape[0]
    if n == 3:  # the common 3-point rule, unrolled
        d0, d1, d2 = x - g[0], x - g[1], x - g[2]
        out[0] = inv_den[0] * d1 * d2
        out[1] = inv_den[1] * d0 * d2
        out[2] = inv_den[2] * d0 * d1
        return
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


@njit(**HOT)
def _gauss_point(values, e, xi, gu, gv, gw, du, dv, dw, Lu, Lv, Lw, wts, acc):
    """Tensor Lagrange interpolant of element ``e``'s Gauss values at ``xi`` into acc.

    The tensor weights go to ``wts`` first; then each component is one dot
    product accumulated in a register (accumulating all components at once in
    ``acc`` makes every step wait on a store to memory).
    """
    C = values.shape[2]
    nv, nw = gv.shape[0], gw.shape[0]
    _lagrange(gu, du, xi[0], Lu)
    _lagrange(gv, dv, xi[1], Lv)
    _lagrange(gw, dw, xi[2], Lw)
    if gu.shape[0] == 3 and nv == 3 and nw == 3:
        _sum_factorized_27(values, e, Lu, Lv, Lw, C, acc)
        return
    q = 0
    for a in range(gu.shape[0]):
        for b in range(nv):
            lab = Lu[a] * Lv[b]
            for k in range(nw):
                wts[q] = lab * Lw[k]
                q += 1
    _weighted_rows(wts, q, values, e, C, acc)


@njit(**HOT)
def _sum_factorized_27(values, e, Lu, Lv, Lw, C, acc):
    """The 3x3x3 rule by sum factorization: contract w, then v, then u.

    Dependency chains of length 3 instead of 27 (the tensor-weight form waits
    on each of its 27 accumulations in turn), and no weight array.
    """
    w0, w1, w2 = Lw[0], Lw[1], Lw[2]
    for c in range(C):
        r = 0.0
        for a in range(3):
            s = 0.0
            for b in range(3):
                j = (a * 3 + b) * 3
                t = w0 * values[e, j, c] + w1 * values[e, j + 1, c] + w2 * values[e, j + 2, c]
                s += Lv[b] * t
            r += Lu[a] * s
        acc[c] = r


@njit(**HOT)
def _weighted_rows(wts, q, values, e, C, acc):
    """``acc[:C] = sum_j wts[j] values[e, j, :C]``, accumulated in registers.

    Accumulating in ``acc`` itself makes every step wait on a store to memory
    (3x slower); the common widths get one register per component.
    """
    if C == 6:
        s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        for j in range(q):
            w = wts[j]
            s0 += w * values[e, j, 0]
            s1 += w * values[e, j, 1]
            s2 += w * values[e, j, 2]
            s3 += w * values[e, j, 3]
            s4 += w * values[e, j, 4]
            s5 += w * values[e, j, 5]
        acc[0], acc[1], acc[2], acc[3], acc[4], acc[5] = s0, s1, s2, s3, s4, s5
    elif C == 3:
        s0 = s1 = s2 = 0.0
        for j in range(q):
            w = wts[j]
            s0 += w * values[e, j, 0]
            s1 += w * values[e, j, 1]
            s2 += w * values[e, j, 2]
        acc[0], acc[1], acc[2] = s0, s1, s2
    else:
        for c in range(C):
            s0 = 0.0
            for j in range(q):
                s0 += wts[j] * values[e, j, c]
            acc[c] = s0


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


@njit(parallel=True, cache=True, fastmath=CONTRACT)
def _gauss_lagrange(out_elem, out_xi, gu, gv, gw, du, dv, dw, values, out):
    n = out_elem.shape[0]
    n_chunks = (n + 2047) // 2048
    for chunk in prange(n_chunks):
        Lu = np.empty(gu.shape[0])  # scratch once per chunk of voxels
        Lv = np.empty(gv.shape[0])
        Lw = np.empty(gw.shape[0])
        wts = np.empty(values.shape[1])
        for i in range(chunk * 2048, min(n, chunk * 2048 + 2048)):
            _gauss_point(values, out_elem[i], out_xi[i], gu, gv, gw, du, dv, dw, Lu, Lv, Lw,
                         wts, out[i])


# --------------------------------------------------------------------------------------
# Fused kernels: evaluate a source field at each voxel, derive the requested scalars and
# store them straight into the dense float32 outputs.  No per-voxel (V, C) float64
# intermediate exists (276 MB for a tensor field on 5.7 M voxels).
#
# ``codes`` (n, 3) int64 rows are (output row in ``dense``, quantity code, component);
# see :func:`igavox.derived.quantity_code`.  ``dense`` is (n_outputs, Z*Y*X) float32.

@njit(**HOT)
def _store(acc, C, codes, dense, v):
    for j in range(codes.shape[0]):
        dense[codes[j, 0], v] = derive_point(acc, C, codes[j, 1], codes[j, 2])


def derive_codes(rows_and_quantities, kind: str) -> np.ndarray:
    """``(n, 3)`` int64 code table from ``[(output row, quantity), ...]``."""
    return np.array([(r, *quantity_code(kind, q)) for r, q in rows_and_quantities],
                    np.int64).reshape(-1, 3)


def scatter_fields(voxels, values, codes, dense):
    """Derived scalars of per-voxel values into the dense outputs.

    voxels : (V,) int64 ; values : (V, C) float64 ; codes : (n, 3) int64 ;
    dense : (n_outputs, N) float32
    """
    chunk_tasks(_scatter_task, voxels.shape[0], 4096, voxels, values, codes, dense)


@njit(**TASK_CONTRACT)
def _scatter_task(c0, c1, voxels, values, codes, dense):
    """:func:`scatter_fields` of chunks ``c0 .. c1 - 1`` of 4096 voxels (one thread's call)."""
    n = voxels.shape[0]
    acc = np.empty(max(values.shape[1], 6))
    for chunk in range(c0, c1):
        scatter_range(chunk * 4096, min(n, chunk * 4096 + 4096), voxels, values, codes, dense,
                      acc)


@njit(**HOT)
def scatter_range(i0, i1, voxels, values, codes, dense, acc):
    """:func:`scatter_fields` of voxels ``i0 .. i1 - 1`` (shared with the CUDA kernels);
    ``acc`` : (max(C, 6),) scratch."""
    C = values.shape[1]
    for i in range(i0, i1):
        for c in range(C):
            acc[c] = values[i, c]
        _store(acc, C, codes, dense, voxels[i])


def gauss_fields(voxels, patch, u, elem_shape, elem_off, breaks, break_ptr,
                 gu, gv, gw, du, dv, dw, values, codes, dense):
    """``exact`` for Gauss-point data: Lagrange interpolation at each voxel's ``u``.

    voxels : (V,) int64 ; patch : (V,) int ; u : (V, 3) float64 patch parameters ;
    gu, gv, gw : Gauss positions and du, dv, dw their :func:`lagrange_denominators` ;
    values : (E, G, C) float64 ; codes, dense : see the section comment.
    """
    chunk_tasks(_gauss_task, voxels.shape[0], 2048, voxels, patch, u, elem_shape, elem_off,
                breaks, break_ptr, gu, gv, gw, du, dv, dw, values, codes, dense)


@njit(**TASK_CONTRACT)
def _gauss_task(c0, c1, voxels, patch, u, elem_shape, elem_off, breaks, break_ptr,
                gu, gv, gw, du, dv, dw, values, codes, dense):
    """:func:`gauss_fields` of chunks ``c0 .. c1 - 1`` of 2048 voxels (one thread's call)."""
    n = voxels.shape[0]
    Lu = np.empty(gu.shape[0])
    Lv = np.empty(gv.shape[0])
    Lw = np.empty(gw.shape[0])
    wts = np.empty(values.shape[1])
    xi = np.empty(3)
    acc = np.empty(max(values.shape[2], 6))
    for chunk in range(c0, c1):
        gauss_range(chunk * 2048, min(n, chunk * 2048 + 2048), voxels, patch, u, elem_shape,
                    elem_off, breaks, break_ptr, gu, gv, gw, du, dv, dw, values, codes, dense,
                    Lu, Lv, Lw, wts, xi, acc)


@njit(**HOT)
def gauss_range(i0, i1, voxels, patch, u, elem_shape, elem_off, breaks, break_ptr,
                gu, gv, gw, du, dv, dw, values, codes, dense, Lu, Lv, Lw, wts, xi, acc):
    """:func:`gauss_fields` of voxels ``i0 .. i1 - 1`` (shared with the CUDA kernels).

    Scratch: ``Lu``, ``Lv``, ``Lw`` as long as ``gu``, ``gv``, ``gw``; ``wts``
    (G,); ``xi`` (3,); ``acc`` (max(C, 6),).
    """
    C = values.shape[2]
    for i in range(i0, i1):
        e = _element_local(patch[i], u[i, 0], u[i, 1], u[i, 2], elem_shape, elem_off,
                           breaks, break_ptr, xi)
        _gauss_point(values, e, xi, gu, gv, gw, du, dv, dw, Lu, Lv, Lw, wts, acc)
        _store(acc, C, codes, dense, voxels[i])


def point_fields(offsets, voxels, patch, u, use_u, elem_shape, elem_off, breaks, break_ptr,
                 nx, ny, origin, h, axis, pts_ptr, pts_idx, pts, vals, power, nearest, codes,
                 dense):
    """``shepard`` (paper Eq. 5) or ``nearest`` over the owner element's points.

    Parameters
    ----------
    offsets : (n_rays + 1,) int64
        Start of each ray's voxels in ``voxels`` (as written by :func:`invert`).
    voxels : (V,) int64
        Flat indices into the ``(Z, Y, X)`` grid, in ray order; centres are
        computed here.
    patch : (V,) int ; u : (V, 3) float64 ; use_u : bool
        Owner patch and parameters; the owner element is the patch's only one when
        ``use_u`` is False.
    nx, ny : int ; origin : (3,) float64 ; h : float ; axis : int
        Grid size along x and y, lower corner, voxel size and the ray axis.
    pts_ptr : (E + 1,) int64 ; pts_idx : (M,) int64
        Points of every element, CSR, as rows of ``pts`` and ``vals``.
    pts : (N, 3) float64 ; vals : (N, C) float64  For ``nearest`` the values may already be
        the derived scalars (the nearest point's scalar is the scalar of its value).
    nearest : bool
    codes, dense : see the section comment.

    Notes
    -----
    ``nearest`` follows the rays: along ``c + s e`` the difference of the squared
    distances to point ``j`` and to the current winner ``b`` is linear in ``s``,
    ``D_j + 2 s e.(p_b - p_j)``, so one scan gives the exact distance ``s*``
    along the ray at which another point overtakes; the voxels before it keep
    the winner without computing any distance.  Ties resolve as in the full
    scan (the first point wins) because the scan repeats at ``s*``.
    """
    chunk_tasks(_point_task, offsets.shape[0] - 1, POINT_RAY_CHUNK, offsets, voxels, patch, u,
                use_u, elem_shape, elem_off, breaks, break_ptr, nx, ny, origin, h, axis,
                pts_ptr, pts_idx, pts, vals, power, nearest, codes, dense)


@njit(**TASK_CONTRACT)
def _point_task(c0, c1, offsets, voxels, patch, u, use_u, elem_shape, elem_off, breaks,
                break_ptr, nx, ny, origin, h, axis, pts_ptr, pts_idx, pts, vals, power, nearest,
                codes, dense):
    """:func:`point_fields` of chunks ``c0 .. c1 - 1`` of rays (one thread's call)."""
    n_rays = offsets.shape[0] - 1
    acc = np.empty(max(vals.shape[1], 6))
    xi = np.empty(3)
    c = np.empty(3)
    for chunk in range(c0, c1):
        for r in range(chunk * POINT_RAY_CHUNK,
                       min(n_rays, chunk * POINT_RAY_CHUNK + POINT_RAY_CHUNK)):
            point_ray(offsets[r], offsets[r + 1], voxels, patch, u, use_u, elem_shape,
                      elem_off, breaks, break_ptr, nx, ny, origin, h, axis, pts_ptr, pts_idx,
                      pts, vals, power, nearest, codes, dense, acc, xi, c)


POINT_RAY_CHUNK = 32


@njit(**HOT)
def point_ray(i0, i1, voxels, patch, u, use_u, elem_shape, elem_off, breaks, break_ptr,
              nx, ny, origin, h, axis, pts_ptr, pts_idx, pts, vals, power, nearest, codes,
              dense, acc, xi, c):
    """:func:`point_fields` of one ray's voxels ``i0 .. i1 - 1`` (shared with the CUDA kernels).

    A function of the ray alone (the ray-following ``nearest`` starts afresh at
    every ray), so any split of the rays among threads gives the same values.
    Scratch: ``acc`` (max(C, 6),), ``xi`` and ``c`` (3,).
    """
    C = vals.shape[1]
    nxy = nx * ny
    stride = 1 if axis == 0 else (nx if axis == 1 else nxy)
    prev_e = -1
    prev_v = -2 * nxy - 2  # no voxel is a neighbour of this
    best_j = 0
    travel = 0.0  # distance along the ray since the last scan
    keep = -1.0   # the winner is unchanged while travel < keep
    for i in range(i0, i1):
        v = voxels[i]
        along = v - prev_v == stride
        if along:  # the next voxel on the ray: one addition, no integer division
            c[axis] += h
        else:
            iz = v // nxy
            rem = v - iz * nxy
            iy = rem // nx
            c[0] = origin[0] + (rem - iy * nx + 0.5) * h
            c[1] = origin[1] + (iy + 0.5) * h
            c[2] = origin[2] + (iz + 0.5) * h
        prev_v = v
        p = patch[i]
        if use_u:
            e = _element_local(p, u[i, 0], u[i, 1], u[i, 2], elem_shape, elem_off,
                               breaks, break_ptr, xi)
        else:
            e = elem_off[p]
        a, b = pts_ptr[e], pts_ptr[e + 1]
        if nearest:
            travel += h
            if not (along and e == prev_e and travel < keep):
                b1 = math.inf
                best_j = pts_idx[a]
                for jj in range(a, b):
                    j = pts_idx[jj]
                    d2 = ((c[0] - pts[j, 0]) ** 2 + (c[1] - pts[j, 1]) ** 2
                          + (c[2] - pts[j, 2]) ** 2)
                    if d2 < b1:
                        b1 = d2
                        best_j = j
                keep = math.inf
                for jj in range(a, b):
                    j = pts_idx[jj]
                    rate = 2.0 * (pts[j, axis] - pts[best_j, axis])  # -dD_j/ds
                    if rate > 0.0:
                        d2 = ((c[0] - pts[j, 0]) ** 2 + (c[1] - pts[j, 1]) ** 2
                              + (c[2] - pts[j, 2]) ** 2)
                        keep = min(keep, (d2 - b1) / rate)
                travel = 0.0
                for q in range(C):
                    acc[q] = vals[best_j, q]
            prev_e = e
        else:
            wsum = 0.0
            exact = -1
            for q in range(C):
                acc[q] = 0.0
            for jj in range(a, b):
                j = pts_idx[jj]
                d2 = ((c[0] - pts[j, 0]) ** 2 + (c[1] - pts[j, 1]) ** 2
                      + (c[2] - pts[j, 2]) ** 2)
                if d2 == 0.0:
                    exact = j
                    break
                w = d2 ** (-0.5 * power)
                wsum += w
                for q in range(C):
                    acc[q] += w * vals[j, q]
            if exact >= 0:
                for q in range(C):
                    acc[q] = vals[exact, q]
            else:
                for q in range(C):
                    acc[q] /= wsum
        _store(acc, C, codes, dense, v)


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


@njit(parallel=True, cache=True, fastmath=CONTRACT)
def eval_at(patch, u, nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr,
            rational, out):
    """Control-point fields at given patch parameters (``igavox fields add``).

    Parameters
    ----------
    patch : (V,) int ; u : (V, 3) float64
    nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational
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
            # int64 patch as in the inversion: one compiled evaluator for both callers
            eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr,
                              np.int64(patch[i]), uu, x, J, fv, B, dB, rational)
            for c in range(C):
                out[i, c] = fv[c]
