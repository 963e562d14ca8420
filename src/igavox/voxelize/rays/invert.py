"""Parametric coordinates of the owned voxels along the rays (paper Section 4, and beyond).

:func:`invert`: per ray and interval (from :func:`~.infill.infill`), Newton
inversion of the trivariate map at every owned voxel centre, seeded at the
entry crossing and continued from voxel to voxel along the ray by
extrapolation (cubic after the first voxels, so that a value-only evaluation
usually confirms the prediction: 1.1 evaluations per voxel on the 256R
heart), with an early exit; the exact control-point fields come out of the
same evaluation.  Voxels are written to compact arrays (ray by ray, in ray
order).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ...jit import BODY, HOT
from ...threads import run_chunks

from ..bezeval import MAX_P1, eval_bezier_point
from .infill import ray_base
from .pointinv import (STATUS_EXTENDED, STATUS_MAXITER, STATUS_OK, STATUS_OUTSIDE,
                       STATUS_SINGULAR, _inverse3, _newton, _recover)

__all__ = ["invert", "invert_rays", "accept_radius", "STATUS_OK", "STATUS_MAXITER",
           "STATUS_SINGULAR", "STATUS_OUTSIDE"]


@njit(**HOT)
def _entry_param(f, s, tt, face_axis, face_end, face_dom, dom, p, out):
    ax = face_axis[f]
    j = 0
    for d in range(3):
        if d == ax:
            out[d] = dom[p, d, 1] if face_end[f] else dom[p, d, 0]
        else:
            st = s if j == 0 else tt
            out[d] = face_dom[f, d, 0] + st * (face_dom[f, d, 1] - face_dom[f, d, 0])
            j += 1


@njit(**HOT)
def _clamp_inside(u, dom, p, ref):
    """Keep an extrapolated u inside the domain (halfway from ``ref`` to the boundary)."""
    for q in range(3):
        lo, hi = dom[p, q, 0], dom[p, q, 1]
        if u[q] < lo:
            u[q] = lo + 0.5 * (ref[q] - lo)
        elif u[q] > hi:
            u[q] = hi - 0.5 * (hi - ref[q])


@njit(**HOT)
def _predict(J, axis, h, u, dom, p):
    """u += J^{-1} (h e_axis), kept inside the patch domain."""
    det = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
           - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
           + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
    if det == 0.0 or not math.isfinite(det):
        return
    # column `axis` of J^{-1} times h: cofactors of row `axis` of J
    a, b = (1, 2) if axis == 0 else ((0, 2) if axis == 1 else (0, 1))
    sign = 1.0 if axis != 1 else -1.0
    c0 = sign * (J[a, 1] * J[b, 2] - J[a, 2] * J[b, 1])
    c1 = -sign * (J[a, 0] * J[b, 2] - J[a, 2] * J[b, 0])
    c2 = sign * (J[a, 0] * J[b, 1] - J[a, 1] * J[b, 0])
    f = h / det
    d = (c0 * f, c1 * f, c2 * f)
    for q in range(3):
        v = u[q] + d[q]
        lo, hi = dom[p, q, 0], dom[p, q, 1]
        u[q] = min(max(v, lo + 0.5 * (u[q] - lo)), hi - 0.5 * (hi - u[q]))


@njit(**HOT)
def accept_radius(C, tol, h):
    """Radius within which a value-only evaluation accepts a prediction.

    Zero when ``C`` control-point field columns ride along: their values need a
    final evaluation at the converged point.
    """
    return 0.0 if C > 0 else math.sqrt(tol * h)


#: rays per call of the inversion kernel per thread: large enough that the call (53
#: arguments unboxed) costs nothing, small enough that the threads stay balanced
_RAYS_PER_TASK = 2048


def invert(ray_ptr, patch, face, uv, interval_k0, interval_k1, labels, n_b, stride_a,
           stride_b, stride_k, t0, h, axis, cross, ray_xy, offsets,
           face_axis, face_end, face_dom,
           nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom,
           tol, max_iter, do_invert,
           out_voxel, out_patch, out_u, out_status, out_f, out_iters, out_flags):
    """Pass 2: parametric coordinates (and exact control-point fields) per owned voxel.

    Parameters
    ----------
    cross : (2,) int64
        The two cross axes (world axis indices, ``grid.cross_axes``).
    ray_xy : (n_rays, 2) float64
        World coordinates of each ray on the two cross axes.
    offsets : (n_rays + 1,) int64
        Start of each ray's voxels in the compact outputs.
    face_axis, face_end : (F,) int64
        Side of each global face: parameter axis and end (0 or 1).
    face_dom : (F, 3, 2) float64
        Parametric box of the face's element in its patch.
    nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational
        Element nets ``(rows, 4 + C)`` of the frame (geometry and ``C``
        control-point field columns, homogeneous) and the element table (see
        :mod:`igavox.voxelize.bezeval`).
    dom : (P, 3, 2) float64
        Patch domains.
    tol : float
        Convergence: ``|x(u) - x_c|_inf <= tol`` (world units).
    do_invert : bool
        False: only voxel indices and owners (modes that need no coordinates).
    out_voxel : (V,) int64 ; out_patch : (V,) int32 ; out_u : (V, 3) float64
    out_status : (V,) uint8 ; out_f : (V, C) float64 ; out_iters : (n_rays,) int64
    out_flags : (Z*Y*X,) uint8
        Dense status per voxel (zero on entry; written where inversion ran).
    """
    C = nets.shape[1] - 4
    accept = accept_radius.py_func(C, tol, h)
    args = (ray_ptr, patch, face, uv, interval_k0, interval_k1, labels, n_b, stride_a,
            stride_b, stride_k, t0, h, axis, cross, ray_xy, offsets,
            face_axis, face_end, face_dom,
            nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom,
            tol, accept, max_iter, do_invert,
            out_voxel, out_patch, out_u, out_status, out_f, out_iters, out_flags)

    def task(r0, r1):
        # the calling thread's scratch, once per task of rays
        invert_rays(r0, r1, *args, *_scratch(C))

    # threads over tasks of rays, each a nogil call of the per-ray body itself: a parfor
    # here took half a minute more to compile cold (its gufunc linking and optimizing
    # the whole body again), and so did a compiled wrapper that allocated the scratch
    # (numba optimizes a kernel's module again with every callee linked in)
    run_chunks(task, ray_ptr.shape[0] - 1, _RAYS_PER_TASK)


def _scratch(C):
    """One thread's scratch of :func:`invert_rays` (its last thirteen arguments)."""
    v3 = [np.empty(3) for _ in range(7)]
    m3 = [np.empty((3, 3)) for _ in range(3)]
    x, u, xc, u_start, ucorr, u_lat, u_near = v3
    J, hist, Jinv = m3
    return (x, J, np.empty(max(C, 1)), u, np.empty((3, MAX_P1)), np.empty((3, MAX_P1)), xc,
            u_start, hist, Jinv, ucorr, u_lat, u_near)


@njit(nogil=True, **BODY)
def invert_rays(r0, r1, ray_ptr, patch, face, uv, interval_k0, interval_k1, labels, n_b,
                stride_a, stride_b, stride_k, t0, h, axis, cross, ray_xy, offsets,
                face_axis, face_end, face_dom,
                nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom,
                tol, accept, max_iter, do_invert,
                out_voxel, out_patch, out_u, out_status, out_f, out_iters, out_flags,
                x, J, fv, u, B, dB, xc, u_start, hist, Jinv, ucorr, u_lat, u_near):
    """:func:`invert` of rays ``r0 .. r1 - 1``: the body that the CPU and CUDA kernels share.

    ``accept`` is the value-only acceptance radius (0 when fields ride along);
    the last thirteen arguments are the calling thread's scratch: ``x``, ``u``,
    ``xc``, ``u_start``, ``ucorr``, ``u_lat``, ``u_near`` (3,); ``J``, ``hist``,
    ``Jinv`` (3, 3); ``fv`` (C,) or longer; ``B``, ``dB`` (3, MAX_P1).
    """
    C = nets.shape[1] - 4
    for r in range(r0, r1):
        base = ray_base(r, n_b, stride_a, stride_b)
        pos = offsets[r]
        iters = 0
        for c in range(ray_ptr[r], ray_ptr[r + 1]):
            k0, k1 = interval_k0[c], interval_k1[c]
            if k1 <= k0:
                continue
            p = patch[c]
            lab = p + 1
            if do_invert:
                _entry_param(face[c], uv[c, 0], uv[c, 1], face_axis, face_end, face_dom,
                             dom, p, u)
            xc[cross[0]] = ray_xy[r, 0]
            xc[cross[1]] = ray_xy[r, 1]
            n_hist = 0
            last_k = -10
            # u holds a cubic extrapolation: check it with a cheap evaluation.  False, as a
            # runtime bool (max_iter >= 1): a literal False compiled _newton a second time
            cheap = max_iter < 0
            have_jinv = False
            for k in range(k0, k1):
                v = base + k * stride_k
                if labels[v] != lab:
                    continue
                out_voxel[pos] = v
                out_patch[pos] = p
                if not do_invert:
                    pos += 1
                    continue
                xc[axis] = t0 + (k + 0.5) * h
                for d in range(3):
                    u_start[d] = u[d]
                status, it = _newton(nets, net_ptr, degrees, elem_shape, elem_off, breaks,
                                     break_ptr, rational, dom, p, u, xc, x, J, fv, B, dB, tol,
                                     accept, max_iter, cheap)
                iters += it
                # a cubic prediction accepted by the value-only check: its residual f
                # (<= tol) times the inverse Jacobian of the last full evaluation in this
                # interval corrects the history, so that the extrapolation (which
                # amplifies history errors 15-fold) keeps passing the check
                corrected = cheap and it == 1 and status == STATUS_OK and have_jinv
                if corrected:
                    f0, f1, f2 = x[0] - xc[0], x[1] - xc[1], x[2] - xc[2]
                    for d in range(3):
                        ucorr[d] = u[d] - (Jinv[d, 0] * f0 + Jinv[d, 1] * f1
                                           + Jinv[d, 2] * f2)
                fresh = False  # Jinv is the inverse Jacobian at this voxel's solution
                if status == STATUS_OK and not (cheap and it == 1):
                    have_jinv = _inverse3(J, Jinv)
                    fresh = have_jinv
                if status != STATUS_OK:
                    status, it = _recover(nets, net_ptr, degrees, elem_shape, elem_off,
                                          breaks, break_ptr, rational, dom, p, u, xc, x, J,
                                          fv, B, dB, tol, accept, max_iter, h, u_start,
                                          ucorr, u_lat, u_near, status)
                    iters += it
                    if status == STATUS_OK:
                        have_jinv = _inverse3(J, Jinv)
                        fresh = have_jinv
                if status != STATUS_OK:
                    # fields on the extension (STATUS_EXTENDED) or at a failure's best
                    # iterate (the pipeline replaces those by NaN), flagged by the status
                    eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks,
                                      break_ptr, p, u, x, J, fv, B, dB, rational)
                for d in range(3):
                    out_u[pos, d] = u[d]
                    if corrected:
                        u[d] = ucorr[d]
                for q in range(C):
                    out_f[pos, q] = fv[q]
                flag = status
                if status == STATUS_OK:
                    # the continuation can carry a solution just outside the domain
                    # (a prediction clamped towards an outside history, accepted by the
                    # value-only check): a centre on the extension, flagged as such; the
                    # continuation goes on as for any solved voxel
                    for d in range(3):
                        if out_u[pos, d] < dom[p, d, 0] or out_u[pos, d] > dom[p, d, 1]:
                            flag = STATUS_EXTENDED
                out_status[pos] = flag
                out_flags[v] = flag
                # predictor for the next voxel: cubic (error O(h^4)) or quadratic (O(h^3))
                # extrapolation from the last converged voxels of this interval, else one
                # free Newton step J^-1 (h e_ray) with the Jacobian of the converged
                # evaluation.  A cubic prediction is checked with a value-only evaluation.
                if status == STATUS_OK and k + 1 < k1:
                    if last_k != k - 1:
                        n_hist = 0
                    if n_hist >= 2:
                        for d in range(3):
                            if n_hist >= 3:
                                pred = (4.0 * u[d] - 6.0 * hist[0, d] + 4.0 * hist[1, d]
                                        - hist[2, d])
                            elif fresh:  # cubic Hermite: the last three and the slope
                                pred = (-1.5 * u[d] + 3.0 * hist[0, d] - 0.5 * hist[1, d]
                                        + 3.0 * h * Jinv[d, axis])
                            else:
                                pred = 3.0 * u[d] - 3.0 * hist[0, d] + hist[1, d]
                            hist[2, d] = hist[1, d]
                            hist[1, d] = hist[0, d]
                            hist[0, d] = u[d]
                            u[d] = pred
                        _clamp_inside(u, dom, p, hist[0])
                        cheap = n_hist >= 3 or fresh
                        n_hist = min(n_hist + 1, 3)
                    elif n_hist == 1 and fresh:
                        # the slope and the previous voxel: u(k+1) = u(k-1) + 2 h u'(k)
                        cheap = False
                        for d in range(3):
                            pred = hist[0, d] + 2.0 * h * Jinv[d, axis]
                            hist[1, d] = hist[0, d]
                            hist[0, d] = u[d]
                            u[d] = pred
                        _clamp_inside(u, dom, p, hist[0])
                        n_hist = 2
                    else:
                        cheap = False
                        for d in range(3):
                            hist[1, d] = hist[0, d]
                            hist[0, d] = u[d]
                        n_hist += 1
                        _predict(J, axis, h, u, dom, p)
                    last_k = k
                else:
                    n_hist = 0
                    last_k = -10
                    cheap = False
                pos += 1
        out_iters[r] = iters
