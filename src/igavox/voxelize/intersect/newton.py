"""Numba kernels of the paper's ray/face intersection (Shah et al. 2022, Section 3).

Rays are axis-aligned.  Every kernel works in *ray coordinates*: the face nets
are permuted so that components ``(0, 1, 2, 3)`` are ``(w p, w q, w z, w)``
with ``p, q`` the two cross axes of the ray grid (``grid.cross_axes``) and ``z`` the
ray axis; ray ``(ia, ib)`` is the line ``p = oa + (ia + 0.5) h``,
``q = ob + (ib + 0.5) h`` and its parameter ``t`` is the world coordinate
``z``.  Faces are processed in parallel (``prange``), each writing into its
own slice of the output (sizes from a counting pass), so there are no races.

The helpers :func:`bernstein_d`, :func:`eval_face` and :func:`uniform2` are
shared with :mod:`igavox.voxelize.intersect.watertight`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ...jit import HOT_EXACT

__all__ = ["bernstein_d", "eval_face", "uniform2", "tri_hit", "newton_solve",
           "newton_count", "newton_fill", "N_COUNTERS"]

#: Columns of the per-face counters of :func:`newton_fill`:
#: rays in the dilated box, pairs with at least one seed, seeds, Newton
#: iterations, re-initialisations, converged seeds, failed seeds, duplicate roots.
N_COUNTERS = 8
#: Extra Newton steps after convergence, so that roots found from several seeds
#: agree to near machine precision and deduplicate cleanly.
_POLISH = 2
#: Faces per parallel work item (scratch buffers are allocated per item).
_CHUNK = 64
#: Two roots of one ray and face are the same when their parameters agree this well.
_SAME_UV = 1e-6


@njit(**HOT_EXACT)
def bernstein_d(n, x, B, dB):
    """Bernstein polynomials of degree ``n`` and their derivatives at ``x``.

    Parameters
    ----------
    n : int
    x : float
    B, dB : (>= n + 1,) float64
        Outputs; at ``x = 0`` (``1``) ``B`` is exactly ``e_0`` (``e_n``).
    """
    y = 1.0 - x
    B[0] = 1.0
    for j in range(1, n):
        saved = 0.0
        for i in range(j):
            tmp = B[i]
            B[i] = saved + y * tmp
            saved = x * tmp
        B[j] = saved
    if n == 0:
        dB[0] = 0.0
        return
    dB[0] = -n * B[0]
    for i in range(1, n):
        dB[i] = n * (B[i - 1] - B[i])
    dB[n] = n * B[n - 1]
    saved = 0.0
    for i in range(n):
        tmp = B[i]
        B[i] = saved + y * tmp
        saved = x * tmp
    B[n] = saved


@njit(**HOT_EXACT)
def eval_face(nets, f, s, t, Bs, dBs, Bt, dBt, out):
    """Homogeneous point and first derivatives of face ``f`` at ``(s, t)``.

    Parameters
    ----------
    nets : (F, A, B, 4) float64
        Homogeneous face nets.
    f : int
    s, t : float
    Bs, dBs : (A,) float64 scratch; Bt, dBt : (B,) float64 scratch
    out : (12,) float64
        Output ``[H, H_s, H_t]`` (four components each).
    """
    A = nets.shape[1]
    Bn = nets.shape[2]
    bernstein_d(A - 1, s, Bs, dBs)
    bernstein_d(Bn - 1, t, Bt, dBt)
    for c in range(12):
        out[c] = 0.0
    for i in range(A):
        r0 = 0.0
        r1 = 0.0
        r2 = 0.0
        r3 = 0.0
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        d3 = 0.0
        for j in range(Bn):
            b = Bt[j]
            db = dBt[j]
            h0 = nets[f, i, j, 0]
            h1 = nets[f, i, j, 1]
            h2 = nets[f, i, j, 2]
            h3 = nets[f, i, j, 3]
            r0 += b * h0
            r1 += b * h1
            r2 += b * h2
            r3 += b * h3
            d0 += db * h0
            d1 += db * h1
            d2 += db * h2
            d3 += db * h3
        a = Bs[i]
        da = dBs[i]
        out[0] += a * r0
        out[1] += a * r1
        out[2] += a * r2
        out[3] += a * r3
        out[4] += da * r0
        out[5] += da * r1
        out[6] += da * r2
        out[7] += da * r3
        out[8] += a * d0
        out[9] += a * d1
        out[10] += a * d2
        out[11] += a * d3


@njit(**HOT_EXACT)
def _mix64(z):
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(**HOT_EXACT)
def uniform2(seed, ray, face, k):
    """Two uniforms in [0, 1) from a splitmix64 hash of ``(seed, ray, face, k)``.

    Deterministic and independent of thread scheduling: the same ray/face pair
    always draws the same sequence.
    """
    z = _mix64(np.uint64(seed) + np.uint64(0x9E3779B97F4A7C15))
    z = _mix64(z ^ np.uint64(ray))
    z = _mix64(z ^ np.uint64(face))
    z = _mix64(z ^ np.uint64(k))
    z2 = _mix64(z + np.uint64(0x9E3779B97F4A7C15))
    scale = 1.0 / 9007199254740992.0
    return float(z >> np.uint64(11)) * scale, float(z2 >> np.uint64(11)) * scale


@njit(**HOT_EXACT)
def _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    return (a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20)
            + a02 * (a10 * a21 - a11 * a20))


@njit(**HOT_EXACT)
def _solve3(a00, a01, a02, a10, a11, a12, a20, a21, a22, b0, b1, b2):
    """Cramer's rule; returns ``(ok, x0, x1, x2)``."""
    d = _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22)
    if d == 0.0 or not np.isfinite(d):
        return False, 0.0, 0.0, 0.0
    x0 = _det3(b0, a01, a02, b1, a11, a12, b2, a21, a22) / d
    x1 = _det3(a00, b0, a02, a10, b1, a12, a20, b2, a22) / d
    x2 = _det3(a00, a01, b0, a10, a11, b1, a20, a21, b2) / d
    return True, x0, x1, x2


@njit(**HOT_EXACT)
def tri_hit(P, f, i0, j0, i1, j1, i2, j2, pc, qc):
    """Paper Eq. 2: the ray ``(pc, qc, t)`` against a control-net triangle.

    Solves ``[-l_ab, P01, P02] (t, u, v)^T = l_a - P0`` with ``l_ab = e_z`` and
    ``l_a = (pc, qc, 0)`` in floating point (no epsilon, as in the paper).

    Parameters
    ----------
    P : (F, A, B, 3) float64
        Euclidean control points in ray coordinates.
    f : int
    i0, j0, i1, j1, i2, j2 : int
        Net indices of the triangle's vertices.
    pc, qc : float

    Returns
    -------
    hit : bool
    t, u, v : float
        Ray parameter and barycentrics of vertices 1 and 2.
    """
    e1x = P[f, i1, j1, 0] - P[f, i0, j0, 0]
    e1y = P[f, i1, j1, 1] - P[f, i0, j0, 1]
    e1z = P[f, i1, j1, 2] - P[f, i0, j0, 2]
    e2x = P[f, i2, j2, 0] - P[f, i0, j0, 0]
    e2y = P[f, i2, j2, 1] - P[f, i0, j0, 1]
    e2z = P[f, i2, j2, 2] - P[f, i0, j0, 2]
    ok, t, u, v = _solve3(0.0, e1x, e2x, 0.0, e1y, e2y, -1.0, e1z, e2z,
                          pc - P[f, i0, j0, 0], qc - P[f, i0, j0, 1], -P[f, i0, j0, 2])
    if not ok or u < 0.0 or v < 0.0 or u + v > 1.0:
        return False, 0.0, 0.0, 0.0
    return True, t, u, v


@njit(cache=True)
def newton_solve(H, f, pc, qc, t, u, v, eps, seed, ray, face, k0, max_reinit, max_iter,
                 Bs, dBs, Bt, dBt, ev):
    """Paper Eqs. 3-4: Newton on ``S(u, v) - R(t)`` with random re-initialisation.

    ``R(t) = (pc, qc, t)``; rational faces use the quotient rule on the
    homogeneous net.  When ``u`` or ``v`` leaves [0, 1] they are redrawn from
    :func:`uniform2`; at most ``max_reinit`` redraws and ``max_iter``
    iterations in all.  A converged root is polished by up to ``_POLISH``
    more steps (so that roots from several seeds agree to near machine
    precision).

    Returns
    -------
    status : int
        1 converged (``dist < eps``), 0 failed.
    t, u, v : float
    n_iter, n_reinit : int
    nz : float
        ``(S_u x S_v) . e_z`` at the root (in ray coordinates).
    """
    n_iter = 0
    n_re = 0
    polish = _POLISH
    while True:
        eval_face(H, f, u, v, Bs, dBs, Bt, dBt, ev)
        w = ev[3]
        if not w > 0.0:
            return 0, t, u, v, n_iter, n_re, 0.0
        iw = 1.0 / w
        sx = ev[0] * iw
        sy = ev[1] * iw
        sz = ev[2] * iw
        rx = sx - pc
        ry = sy - qc
        rz = sz - t
        sux = (ev[4] - sx * ev[7]) * iw
        suy = (ev[5] - sy * ev[7]) * iw
        suz = (ev[6] - sz * ev[7]) * iw
        svx = (ev[8] - sx * ev[11]) * iw
        svy = (ev[9] - sy * ev[11]) * iw
        svz = (ev[10] - sz * ev[11]) * iw
        if rx * rx + ry * ry + rz * rz < eps * eps:
            if polish == 0:
                return 1, t, u, v, n_iter, n_re, sux * svy - suy * svx
            polish -= 1   # converged: polish the root (quadratic convergence)
        if n_iter >= max_iter:
            if polish < _POLISH:   # converged before the budget ran out
                return 1, t, u, v, n_iter, n_re, sux * svy - suy * svx
            return 0, t, u, v, n_iter, n_re, 0.0
        # J = [-dR/dt, dS/du, dS/dv], dR/dt = e_z
        ok, dt, du, dv = _solve3(0.0, sux, svx, 0.0, suy, svy, -1.0, suz, svz, rx, ry, rz)
        n_iter += 1
        if not ok:
            du = 2.0  # singular Jacobian: force a re-initialisation
            dv = 0.0
            dt = 0.0
        t -= dt
        u -= du
        v -= dv
        if not (0.0 <= u <= 1.0 and 0.0 <= v <= 1.0):
            if polish < _POLISH:   # polishing stepped off the face: keep the root
                return 1, t + dt, min(max(u + du, 0.0), 1.0), min(max(v + dv, 0.0), 1.0), \
                    n_iter, n_re, sux * svy - suy * svx
            if n_re >= max_reinit:
                return 0, t, u, v, n_iter, n_re, 0.0
            u, v = uniform2(seed, ray, face, k0 + n_re)
            n_re += 1


@njit(cache=True)
def _ray_range(lo, hi, o, h, n):
    """Rays ``i`` with centre ``o + (i + 0.5) h`` in ``[lo, hi]``, clipped to ``[0, n)``."""
    i0 = int(np.ceil((lo - o) / h - 0.5))
    i1 = int(np.floor((hi - o) / h - 0.5))
    if i0 < 0:
        i0 = 0
    if i1 > n - 1:
        i1 = n - 1
    return i0, i1


@njit(**HOT_EXACT)
def _box(P, f, dil):
    A = P.shape[1]
    B = P.shape[2]
    p0 = p1 = P[f, 0, 0, 0]
    q0 = q1 = P[f, 0, 0, 1]
    for i in range(A):
        for j in range(B):
            p = P[f, i, j, 0]
            q = P[f, i, j, 1]
            p0 = min(p0, p)
            p1 = max(p1, p)
            q0 = min(q0, q)
            q1 = max(q1, q)
    return p0 - dil, p1 + dil, q0 - dil, q1 + dil


@njit(cache=True)
def _edge_ij(e, m, A, B):
    if e == 0:
        return m, 0
    if e == 1:
        return A - 1, m
    if e == 2:
        return m, B - 1
    return 0, m


@njit(cache=True)
def _edge_tri(k, A, B):
    """Net indices of the ``k``-th triple of boundary control points on each edge.

    Edges 0..3: ``t = 0``, ``s = 1``, ``t = 1``, ``s = 0``; triples in
    lexicographic order.  Returns ``(ok, i0, j0, i1, j1, i2, j2)``.
    """
    for e in range(4):
        L = A if e % 2 == 0 else B
        n3 = L * (L - 1) * (L - 2) // 6
        if k >= n3:
            k -= n3
            continue
        a = 0
        while True:
            c = (L - a - 1) * (L - a - 2) // 2
            if k < c:
                break
            k -= c
            a += 1
        b = a + 1
        while True:
            c = L - b - 1
            if k < c:
                break
            k -= c
            b += 1
        cc = b + 1 + k
        i0, j0 = _edge_ij(e, a, A, B)
        i1, j1 = _edge_ij(e, b, A, B)
        i2, j2 = _edge_ij(e, cc, A, B)
        return True, i0, j0, i1, j1, i2, j2
    return False, 0, 0, 0, 0, 0, 0


@njit(cache=True)
def _n_edge_tris(A, B):
    return 2 * (A * (A - 1) * (A - 2) // 6) + 2 * (B * (B - 1) * (B - 2) // 6)


@njit(cache=True)
def _seed(P, f, k, A, B, pc, qc):
    """Seed ``k`` of a face: control-mesh triangles first, then edge triangles.

    Returns ``(hit, t, s, t_param)`` with the barycentrics of Eq. 2 scaled to
    the face parameters (vertex ``(i, j)`` sits at ``(i / (A-1), j / (B-1))``).
    """
    m = A - 1
    n = B - 1
    n_mesh = 2 * m * n
    if k < n_mesh:
        q = k // 2
        i = q // n
        j = q % n
        if k % 2 == 0:
            i0, j0, i1, j1, i2, j2 = i, j, i + 1, j, i + 1, j + 1
        else:
            i0, j0, i1, j1, i2, j2 = i, j, i + 1, j + 1, i, j + 1
    else:
        ok, i0, j0, i1, j1, i2, j2 = _edge_tri(k - n_mesh, A, B)
        if not ok:
            return False, 0.0, 0.0, 0.0
    hit, t, u, v = tri_hit(P, f, i0, j0, i1, j1, i2, j2, pc, qc)
    if not hit:
        return False, 0.0, 0.0, 0.0
    s = ((1.0 - u - v) * i0 + u * i1 + v * i2) / m
    tt = ((1.0 - u - v) * j0 + u * j1 + v * j2) / n
    return True, t, min(max(s, 0.0), 1.0), min(max(tt, 0.0), 1.0)


@njit(parallel=True, cache=True)
def newton_count(P, faces, oa, ob, h, na, nb, dil, counts):
    """Counting pass: seeds (triangle hits) per face, an upper bound of its roots.

    Parameters
    ----------
    P : (F, A, B, 3) float64
        Euclidean control points in ray coordinates.
    faces : (n,) int64
        Faces of the block to intersect.
    oa, ob, h : float
        Grid origin on the two cross axes and voxel size.
    na, nb : int
        Rays along the cross axes.
    dil : float
        Dilation of the face bounding boxes.
    counts : (n,) int64
        Output.
    """
    A = P.shape[1]
    B = P.shape[2]
    n_seeds = 2 * (A - 1) * (B - 1) + _n_edge_tris(A, B)
    n_items = faces.shape[0]
    for chunk in prange((n_items + _CHUNK - 1) // _CHUNK):
        for x in range(chunk * _CHUNK, min(n_items, (chunk + 1) * _CHUNK)):
            f = faces[x]
            p0, p1, q0, q1 = _box(P, f, dil)
            ia0, ia1 = _ray_range(p0, p1, oa, h, na)
            ib0, ib1 = _ray_range(q0, q1, ob, h, nb)
            c = 0
            for ia in range(ia0, ia1 + 1):
                pc = oa + (ia + 0.5) * h
                for ib in range(ib0, ib1 + 1):
                    qc = ob + (ib + 0.5) * h
                    for k in range(n_seeds):
                        hit, _t, _s, _u = _seed(P, f, k, A, B, pc, qc)
                        if hit:
                            c += 1
            counts[x] = c


@njit(parallel=True, cache=True)
def newton_fill(H, P, faces, gids, offsets, factor, oa, ob, h, na, nb, dil, eps, seed,
                max_reinit, max_iter, o_ray, o_t, o_uv, o_ent, n_found, counters):
    """Intersection pass: Newton from every seed, roots deduplicated per ray and face.

    Parameters
    ----------
    H : (F, A, B, 4) float64
        Homogeneous nets in ray coordinates.
    P : (F, A, B, 3) float64
        Their Euclidean control points.
    faces : (n,) int64
        Faces of the block to intersect; ``gids`` (n,) int64 their global ids
        (hashed into the re-initialisation draws).
    offsets : (n,) int64
        First output slot of each face (capacity from :func:`newton_count`).
    factor : (n,) float64
        ``side sign * patch orientation * axis parity``: a root enters the
        patch when ``factor * nz < 0``.
    oa, ob, h, na, nb, dil
        As in :func:`newton_count`.
    eps : float
        Absolute convergence tolerance on ``|S - R|``.
    seed, max_reinit, max_iter : int
    o_ray : (C,) int64; o_t : (C,) float64; o_uv : (C, 2) float64; o_ent : (C,) bool
        Outputs (ray index ``ia * nb + ib``, world coordinate, face parameters,
        entering).
    n_found : (n,) int64
        Output: roots written per face.
    counters : (n, N_COUNTERS) int64
        Output, see :data:`N_COUNTERS`.
    """
    A = P.shape[1]
    B = P.shape[2]
    n_seeds = 2 * (A - 1) * (B - 1) + _n_edge_tris(A, B)
    n_items = faces.shape[0]
    for chunk in prange((n_items + _CHUNK - 1) // _CHUNK):
        Bs = np.empty(A)
        dBs = np.empty(A)
        Bt = np.empty(B)
        dBt = np.empty(B)
        ev = np.empty(12)
        for x in range(chunk * _CHUNK, min(n_items, (chunk + 1) * _CHUNK)):
            f = faces[x]
            base = offsets[x]
            w = 0
            c_box = c_pairs = c_seeds = c_it = c_re = c_conv = c_fail = c_dup = 0
            p0, p1, q0, q1 = _box(P, f, dil)
            ia0, ia1 = _ray_range(p0, p1, oa, h, na)
            ib0, ib1 = _ray_range(q0, q1, ob, h, nb)
            for ia in range(ia0, ia1 + 1):
                pc = oa + (ia + 0.5) * h
                for ib in range(ib0, ib1 + 1):
                    qc = ob + (ib + 0.5) * h
                    ray = ia * nb + ib
                    c_box += 1
                    first = w
                    any_seed = False
                    for k in range(n_seeds):
                        hit, t, s, u = _seed(P, f, k, A, B, pc, qc)
                        if not hit:
                            continue
                        any_seed = True
                        c_seeds += 1
                        st, t, s, u, it, re, nz = newton_solve(
                            H, f, pc, qc, t, s, u, eps, seed, ray, gids[x],
                            k * (max_reinit + 1), max_reinit, max_iter, Bs, dBs, Bt, dBt, ev)
                        c_it += it
                        c_re += re
                        if st == 0:
                            c_fail += 1
                            continue
                        c_conv += 1
                        ent = factor[x] * nz < 0.0
                        dup = False
                        for y in range(first, w):
                            if o_ent[base + y] == ent and (
                                    abs(o_t[base + y] - t) <= 4.0 * eps
                                    or max(abs(o_uv[base + y, 0] - s), abs(o_uv[base + y, 1] - u))
                                    <= _SAME_UV):
                                dup = True
                                break
                        if dup:
                            c_dup += 1
                            continue
                        o_ray[base + w] = ray
                        o_t[base + w] = t
                        o_uv[base + w, 0] = s
                        o_uv[base + w, 1] = u
                        o_ent[base + w] = ent
                        w += 1
                    if any_seed:
                        c_pairs += 1
            n_found[x] = w
            counters[x, 0] = c_box
            counters[x, 1] = c_pairs
            counters[x, 2] = c_seeds
            counters[x, 3] = c_it
            counters[x, 4] = c_re
            counters[x, 5] = c_conv
            counters[x, 6] = c_fail
            counters[x, 7] = c_dup
