"""Newton inversion of the trivariate map at one point, and what to do when it fails.

The kernels here are inlined (by LLVM) into :func:`igavox.voxelize.rays.invert.invert_rays`, which
continues the solution from voxel to voxel along each ray.  A voxel whose
Newton fails goes through :func:`_recover`: a lattice restart, then a Newton
free to leave the domain a little (seams and boundaries of closed patches,
mirror images across collapsed faces, centres just outside their patch).
The status codes end up in the per-voxel flags (docs/voxelize.md).
"""

from __future__ import annotations

import math

from numba import njit

from ...jit import HOT

from ..bezeval import eval_bezier_point, eval_bezier_value

__all__ = ["STATUS_OK", "STATUS_MAXITER", "STATUS_SINGULAR", "STATUS_OUTSIDE",
           "STATUS_EXTENDED", "FAILED_STATUSES"]

STATUS_OK = 0
STATUS_MAXITER = 1        # failed: too many iterations
STATUS_SINGULAR = 2       # failed: singular Jacobian
STATUS_OUTSIDE = 3        # failed: Newton kept leaving the domain
STATUS_EXTENDED = 4       # the centre lies just outside its patch: solved on the extension
FAILED_STATUSES = (STATUS_MAXITER, STATUS_SINGULAR, STATUS_OUTSIDE)


@njit(**HOT)
def _inverse3(J, out):
    """``out = J^-1`` (3x3, adjugate); False when J is singular."""
    det = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
           - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
           + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
    if det == 0.0 or not math.isfinite(det):
        return False
    i = 1.0 / det
    out[0, 0] = (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1]) * i
    out[0, 1] = (J[0, 2] * J[2, 1] - J[0, 1] * J[2, 2]) * i
    out[0, 2] = (J[0, 1] * J[1, 2] - J[0, 2] * J[1, 1]) * i
    out[1, 0] = (J[1, 2] * J[2, 0] - J[1, 0] * J[2, 2]) * i
    out[1, 1] = (J[0, 0] * J[2, 2] - J[0, 2] * J[2, 0]) * i
    out[1, 2] = (J[0, 2] * J[1, 0] - J[0, 0] * J[1, 2]) * i
    out[2, 0] = (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]) * i
    out[2, 1] = (J[0, 1] * J[2, 0] - J[0, 0] * J[2, 1]) * i
    out[2, 2] = (J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]) * i
    return True


@njit(**HOT)
def _newton_step(J, f0, f1, f2):
    """Cramer's rule for ``J du = -f``: (solvable, du0, du1, du2)."""
    det = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
           - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
           + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
    if det == 0.0 or not math.isfinite(det):
        return False, 0.0, 0.0, 0.0
    idet = 1.0 / det
    d0 = -idet * (f0 * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
                  - J[0, 1] * (f1 * J[2, 2] - J[1, 2] * f2)
                  + J[0, 2] * (f1 * J[2, 1] - J[1, 1] * f2))
    d1 = -idet * (J[0, 0] * (f1 * J[2, 2] - J[1, 2] * f2)
                  - f0 * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
                  + J[0, 2] * (J[1, 0] * f2 - f1 * J[2, 0]))
    d2 = -idet * (J[0, 0] * (J[1, 1] * f2 - f1 * J[2, 1])
                  - J[0, 1] * (J[1, 0] * f2 - f1 * J[2, 0])
                  + f0 * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
    return True, d0, d1, d2


@njit(**HOT)
def _newton(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom, p,
            u, xc, x, J, fv, B, dB, tol, accept, max_iter, cheap_first):
    """Newton on x(u) = xc inside patch ``p``'s domain; returns (status, evaluations).

    A step that would leave the domain is shortened to land halfway to the
    boundary, never on it (a collapsed boundary has a singular Jacobian);
    eight shortened steps in a row mean the point lies outside.  With
    ``accept > 0`` (no fields evaluated along), a residual below ``accept``
    ends the iteration after one more step without evaluating again: Newton's
    quadratic convergence puts the next residual near ``accept**2 / L`` for an
    element of size ``L``, below ``tol`` when ``accept = sqrt(tol * h)``.
    ``cheap_first`` (a good predictor) first checks ``u`` with a value-only
    evaluation, 40 % of a full one, and iterates only if that misses ``tol``.
    """
    spent = 0
    if cheap_first:
        spent = 1
        eval_bezier_value(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, p,
                          u, x, fv, B, rational)
        if max(abs(x[0] - xc[0]), abs(x[1] - xc[1]), abs(x[2] - xc[2])) <= tol:
            return STATUS_OK, 1
    limited = 0
    for it in range(max_iter):
        eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, p,
                          u, x, J, fv, B, dB, rational)
        f0, f1, f2 = x[0] - xc[0], x[1] - xc[1], x[2] - xc[2]
        r = max(abs(f0), abs(f1), abs(f2))
        if r <= tol:
            return STATUS_OK, it + 1 + spent
        last_step = r <= accept
        ok, d0, d1, d2 = _newton_step(J, f0, f1, f2)
        if not ok:
            return STATUS_SINGULAR, it + 1 + spent
        alpha = 1.0
        for d, step in ((0, d0), (1, d1), (2, d2)):
            if step < 0.0 and u[d] + step < dom[p, d, 0]:
                alpha = min(alpha, 0.5 * (u[d] - dom[p, d, 0]) / -step)
            elif step > 0.0 and u[d] + step > dom[p, d, 1]:
                alpha = min(alpha, 0.5 * (dom[p, d, 1] - u[d]) / step)
        u[0] += alpha * d0
        u[1] += alpha * d1
        u[2] += alpha * d2
        if last_step and alpha == 1.0:
            return STATUS_OK, it + 1 + spent
        limited = limited + 1 if alpha < 1.0 else 0
        if limited >= 8:
            return STATUS_OUTSIDE, it + 1 + spent
    return STATUS_MAXITER, max_iter + spent


@njit(cache=True)
def _newton_free(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational,
                 dom, p, u, xc, x, J, fv, B, dB, tol, max_iter):
    """Newton on x(u) = xc that may leave the domain by half a boundary element.

    The fallback after :func:`_newton` gave up: its steps stop halfway to the
    boundary, so a path that must bend outside the domain to reach a point
    inside never arrives, and a voxel centre just outside its patch (owned
    within the crossing tolerance) has no solution inside.  Beyond the domain
    the boundary element's polynomial (rational) map continues smoothly, so a
    converged ``u`` there gives the fields' natural extension at the centre.
    Returns (converged, evaluations); converged means ``|x(u) - x_c|_inf <= tol``
    with ``x``, ``J``, ``fv`` at ``u``.
    """
    for it in range(max_iter):
        eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, p,
                          u, x, J, fv, B, dB, rational)
        f0, f1, f2 = x[0] - xc[0], x[1] - xc[1], x[2] - xc[2]
        if max(abs(f0), abs(f1), abs(f2)) <= tol:
            return True, it + 1
        ok, d0, d1, d2 = _newton_step(J, f0, f1, f2)
        if not ok:
            return False, it + 1
        for d, step in ((0, d0), (1, d1), (2, d2)):
            b0 = break_ptr[p, d]
            n_e = elem_shape[p, d]
            lo = dom[p, d, 0] - 0.5 * (breaks[b0 + 1] - breaks[b0])
            hi = dom[p, d, 1] + 0.5 * (breaks[b0 + n_e] - breaks[b0 + n_e - 1])
            v = u[d] + step
            if v < lo or v > hi:
                return False, it + 1  # the point is not within reach of the extension
            u[d] = v
    return False, max_iter


@njit(cache=True)
def _free_clamped(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational,
                  dom, p, u, xc, x, J, fv, B, dB, tol, max_iter, u_ext):
    """:func:`_newton_free` from ``u``, then the clamp test; (outcome, evaluations).

    Outcome 1: solved, ``u`` in the domain (converged inside, or converged
    just outside and the point clamped into the domain is a solution too: a
    centre on a boundary or on the seam between two patches, which the
    halfway steps approach but never reach), ``x``, ``J``, ``fv`` at ``u``.
    Outcome 2: converged outside only, the extension's solution in ``u_ext``.
    Outcome 0: not converged.
    """
    ok, spent = _newton_free(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr,
                             rational, dom, p, u, xc, x, J, fv, B, dB, tol, max_iter)
    if not ok:
        return 0, spent
    inside = True
    for d in range(3):
        inside = inside and dom[p, d, 0] <= u[d] <= dom[p, d, 1]
    if inside:
        return 1, spent
    for d in range(3):
        u_ext[d] = u[d]
        u[d] = min(max(u[d], dom[p, d, 0]), dom[p, d, 1])
    eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, p,
                      u, x, J, fv, B, dB, rational)
    spent += 1
    if max(abs(x[0] - xc[0]), abs(x[1] - xc[1]), abs(x[2] - xc[2])) <= tol:
        return 1, spent
    return 2, spent


@njit(cache=True)
def _restart(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom, p,
             u, xc, x, J, fv, B, dB, tol, accept, max_iter, u_ext, u_near):
    """Newton from a 3x3x3 lattice of seeds in the patch domain; (solved, evaluations).

    When no seed converges, the seed whose Newton kept leaving the domain
    closest to the centre goes on with :func:`_free_clamped` from its last
    iterate: a centre exactly on a seam (the aorta's rays in the plane between
    two sectors, through the collapsed centre line) is approached by the
    halfway steps but never reached.  Once, not per seed: a centre truly
    outside (an extension voxel) pays one free Newton, not 27.  Only solutions
    in the domain count: one on the extension, found from a seed far off, may
    be a mirror image across a collapsed face.
    """
    spent = 0
    r_near = math.inf
    cold = max_iter < 0   # False, as a runtime bool: a literal False compiles _newton twice
    for seed in range(27):
        for d in range(3):
            frac = (((seed // (9 if d == 0 else (3 if d == 1 else 1))) % 3) + 0.5) / 3.0
            u[d] = dom[p, d, 0] + frac * (dom[p, d, 1] - dom[p, d, 0])
        st, it = _newton(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr,
                         rational, dom, p, u, xc, x, J, fv, B, dB, tol, accept, max_iter, cold)
        spent += it
        if st == STATUS_OK:
            return True, spent
        if st == STATUS_OUTSIDE:
            # x is at the iterate before the last (shortened) step: near enough to rank
            r = max(abs(x[0] - xc[0]), abs(x[1] - xc[1]), abs(x[2] - xc[2]))
            if r < r_near:
                r_near = r
                for d in range(3):
                    u_near[d] = u[d]
    if r_near < math.inf:
        for d in range(3):
            u[d] = u_near[d]
        outcome, it = _free_clamped(nets, net_ptr, degrees, elem_shape, elem_off, breaks,
                                    break_ptr, rational, dom, p, u, xc, x, J, fv, B, dB,
                                    tol, max_iter, u_ext)
        spent += it
        if outcome == 1:
            return True, spent
    return False, spent


@njit(cache=True)  # a rare path: compiled once, called, not inlined
def _recover(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom, p,
             u, xc, x, J, fv, B, dB, tol, accept, max_iter, h, u_start, u_best, u_lat, u_near,
             status):
    """After the continuation's Newton failed at a voxel: (status, evaluations).

    1. Newton free to leave the domain by half a boundary element
       (:func:`_newton_free`), from the failed iterate, or from the
       prediction where that failed far off (residual over 0.3 voxel).
       Converged inside: OK.  Converged outside, but the clamped point is a
       solution too: OK (the centre lies on a boundary or on a seam of a
       closed patch, which the halfway steps never reach).
    2. A lattice restart (:func:`_restart`): the continuation jumped (a
       solution across a collapsed axis), or Newton stalls on a collapsed
       face or finds the mirror image beyond it.  A seed whose Newton kept
       leaving the domain closest to the centre goes on as in 1: a centre
       exactly on a seam, seeded on a collapsed face (where the entry
       crossing's other parameters mean nothing), is reached from the seed
       next to the seam.
    3. Still unsolved but the free Newton converged outside: a centre just
       outside the patch, owned within the crossing tolerance: STATUS_EXTENDED
       with ``u`` there, so the fields take their natural extension.  Else the
       first failure's status, at its best iterate.
    On return ``x``, ``J``, ``fv`` are at ``u`` when the status is OK.
    ``u_best``, ``u_lat``, ``u_near`` are (3,) scratch of the caller's thread (no
    allocation here: the same code runs as a CUDA device function).
    """
    spent = 0
    if status != STATUS_OUTSIDE or max(abs(x[0] - xc[0]), abs(x[1] - xc[1]),
                                       abs(x[2] - xc[2])) > 0.3 * h:
        for d in range(3):   # failed far off: start again from the prediction
            u[d] = u_start[d]
    for d in range(3):
        u_best[d] = u[d]
    # u_start receives the extension's solution (it is free now)
    outcome, it = _free_clamped(nets, net_ptr, degrees, elem_shape, elem_off, breaks,
                                break_ptr, rational, dom, p, u, xc, x, J, fv, B, dB, tol,
                                max_iter, u_start)
    spent += it
    if outcome == 1:
        return STATUS_OK, spent
    # the continuation jumped (a solution across a collapsed axis), or Newton stalls on a
    # collapsed face or finds the mirror image beyond it: the lattice finds the one inside
    ok, it = _restart(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr,
                      rational, dom, p, u, xc, x, J, fv, B, dB, tol, accept, max_iter, u_lat,
                      u_near)
    spent += it
    if ok:
        return STATUS_OK, spent
    if outcome == 2:
        for d in range(3):
            u[d] = u_start[d]
        return STATUS_EXTENDED, spent
    for d in range(3):
        u[d] = u_best[d]
    return status, spent
