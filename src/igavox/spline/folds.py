"""Certified detection of folded patches (det J changing sign), per Bézier element.

1. Screen, every element: with ``J0`` the Jacobian at the centre and interval
   enclosures ``|J - J0| <= E`` (convex hulls of the derivative nets, the
   quotient rule in interval arithmetic when rational), a spectral radius
   ``rho(|J0^-1| E) < 0.9`` puts det J in ``det J0 [(1 - rho)^3, (1 + rho)^3]``.
2. Exact Bernstein form, elements the screen cannot certify: the coefficients
   of ``det J`` (degree ``(3p-1, 3q-1, 3r-1)``) or, when rational, of
   ``w^4 det J = -det[H; H_u; H_v; H_w]`` (``H = (w x, w y, w z, w)``, degree
   ``(4p-1, 4q-1, 4r-1)``, same sign as ``w > 0``) from products of the
   derivative nets' Bernstein forms.  They bound det J; the corner
   coefficients and det J at the extreme coefficients' Greville points are
   exact samples.
3. Subdivision (rare): coefficients of the wrong sign beyond the tolerance
   but no such sample: de Casteljau halving in the worst direction, depth
   first, until certified, a wrong-sign sample is found, or ``max_depth``.

det J is taken w.r.t. the *patch* parameters (the local det J divided by the
element's parametric volume), as G+Smo samples it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from .basis import bernstein
from .quadrature import patch_jacobian_ranges

__all__ = ["FoldCheck", "jacobian_sign_ranges", "det_bernstein", "FOLD_RTOL"]

#: Relative tolerance: a sample counts as a sign only if
#: ``|det J| > FOLD_RTOL * max |det J|`` over its patch.  Round-off of the
#: coefficients is ~1e-14 of that maximum, so a collapsed edge or face (det J
#: = 0 there, e.g. a ventricle apex) stays below it, while real folds in the
#: reference data reach 1e-3 of the maximum.
FOLD_RTOL = 1e-9
_RHO_MAX = 0.9
_CHUNK = 256


@njit(cache=True)
def _binom(n):
    out = np.ones(n + 1)
    for i in range(1, n + 1):
        out[i] = out[i - 1] * (n - i + 1) / i
    return out


@njit(cache=True)
def _bern(n, t):
    """Bernstein polynomials of degree n at t, by de Casteljau: (n + 1,)."""
    b = np.zeros(n + 1)
    b[0] = 1.0
    for d in range(1, n + 1):
        for i in range(d, 0, -1):
            b[i] = (1.0 - t) * b[i] + t * b[i - 1]
        b[0] *= 1.0 - t
    return b


@njit(cache=True)
def _eval3(a, u, v, w):
    """Value at (u, v, w) of the trivariate Bernstein polynomial with coefficients a."""
    bu, bv, bw = _bern(a.shape[0] - 1, u), _bern(a.shape[1] - 1, v), _bern(a.shape[2] - 1, w)
    s = 0.0
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            t = 0.0
            for k in range(a.shape[2]):
                t += bw[k] * a[i, j, k]
            s += bu[i] * bv[j] * t
    return s


@njit(cache=True)
def _scale3(a, inverse):
    """Multiply (or divide) coefficients by C(n0, i) C(n1, j) C(n2, k), in place."""
    bu, bv, bw = _binom(a.shape[0] - 1), _binom(a.shape[1] - 1), _binom(a.shape[2] - 1)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                f = bu[i] * bv[j] * bw[k]
                a[i, j, k] = a[i, j, k] / f if inverse else a[i, j, k] * f


@njit(cache=True)
def _conv(a, b, s, out):
    """out += s * (a * b) for binomially scaled Bernstein coefficients (3-D convolution)."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                v = s * a[i, j, k]
                if v == 0.0:
                    continue
                for ii in range(b.shape[0]):
                    for jj in range(b.shape[1]):
                        for kk in range(b.shape[2]):
                            out[i + ii, j + jj, k + kk] += v * b[ii, jj, kk]


@njit(cache=True)
def _weights(net):
    """(rational, wmin, wmax) of one homogeneous net."""
    w = net[:, :, :, 3]
    wmin, wmax = w.min(), w.max()
    return wmax - wmin > 1e-13 * wmax, wmin, wmax


@njit(cache=True)
def _det_numerator(net, rational):
    """Bernstein coefficients of det J (polynomial) or of w^4 det J (rational).

    ``net`` is one homogeneous element net (p+1, q+1, r+1, K >= 4); derivatives
    are with respect to the element-local coordinates in [0, 1]^3.
    """
    P, Q, R = net.shape[0] - 1, net.shape[1] - 1, net.shape[2] - 1
    H = np.empty((4, P + 1, Q + 1, R + 1))
    w0 = net[0, 0, 0, 3]
    for i in range(P + 1):
        for j in range(Q + 1):
            for k in range(R + 1):
                w = net[i, j, k, 3]
                H[3, i, j, k] = w
                for c in range(3):  # translate to the first control point: less cancellation
                    H[c, i, j, k] = net[i, j, k, c] - net[0, 0, 0, c] / w0 * w
    # loops, not array expressions: numba's code for those is large, and every caller
    # (this is linked into three) optimizes and compiles it again (12 s of cold compile)
    Hu = np.empty((4, P, Q + 1, R + 1))
    Hv = np.empty((4, P + 1, Q, R + 1))
    Hw = np.empty((4, P + 1, Q + 1, R))
    for c in range(4):
        for i in range(P + 1):
            for j in range(Q + 1):
                for k in range(R + 1):
                    h = H[c, i, j, k]
                    if i < P:
                        Hu[c, i, j, k] = P * (H[c, i + 1, j, k] - h)
                    if j < Q:
                        Hv[c, i, j, k] = Q * (H[c, i, j + 1, k] - h)
                    if k < R:
                        Hw[c, i, j, k] = R * (H[c, i, j, k + 1] - h)
    for c in range(4):
        _scale3(H[c], False)
        _scale3(Hu[c], False)
        _scale3(Hv[c], False)
        _scale3(Hw[c], False)
    ncol = 4 if rational else 3
    M = np.zeros((4, 4, 2 * P + 1, 2 * Q, 2 * R))   # 2x2 minors of the rows H_v, H_w
    for a in range(ncol):
        for b in range(a + 1, ncol):
            _conv(Hv[a], Hw[b], 1.0, M[a, b])
            _conv(Hv[b], Hw[a], -1.0, M[a, b])
    D = np.zeros((3 * P, 3 * Q, 3 * R))              # 3x3 minors of H_u, H_v, H_w
    if not rational:
        _conv(Hu[0], M[1, 2], 1.0, D)
        _conv(Hu[1], M[0, 2], -1.0, D)
        _conv(Hu[2], M[0, 1], 1.0, D)
        _scale3(D, True)
        s = w0 ** 3
        for i in range(D.shape[0]):
            for j in range(D.shape[1]):
                for k in range(D.shape[2]):
                    D[i, j, k] = D[i, j, k] / s
        return D
    N = np.zeros((4 * P, 4 * Q, 4 * R))
    for c in range(4):  # expansion along the row H; N = -det4 = w^4 det J
        a0, a1, a2 = (1, 2, 3) if c == 0 else ((0, 2, 3) if c == 1 else
                                               ((0, 1, 3) if c == 2 else (0, 1, 2)))
        D[:] = 0.0
        _conv(Hu[a0], M[a1, a2], 1.0, D)
        _conv(Hu[a1], M[a0, a2], -1.0, D)
        _conv(Hu[a2], M[a0, a1], 1.0, D)
        _conv(H[c], D, 1.0 if c % 2 else -1.0, N)
    _scale3(N, True)
    return N


def det_bernstein(net: np.ndarray) -> tuple[np.ndarray, bool]:
    """Exact Bernstein coefficients of the sign-determining numerator of det J.

    ``net`` is one homogeneous element net ``(p+1, q+1, r+1, K >= 4)``.  Returns
    the ``(3p, 3q, 3r)`` coefficients of det J (element-local coordinates) when
    the element's weights are all equal, else the ``(4p, 4q, 4r)`` ones of
    ``w^4 det J``; and whether the element is rational.
    """
    net = np.ascontiguousarray(net, dtype=np.float64)
    rational = bool(_weights(net)[0])
    return _det_numerator(net, rational), rational


@njit(cache=True)
def _det_bounds(nlo, nhi, wmin, wmax, rational):
    """Bounds of det J from bounds of its numerator (w^4 det J with w in [wmin, wmax])."""
    if not rational:
        return nlo, nhi
    return (nlo / (wmin if nlo < 0 else wmax) ** 4, nhi / (wmin if nhi > 0 else wmax) ** 4)


@njit(cache=True)
def _perron_bound(B, v):
    """Spectral radius bound of a nonnegative 3x3 B: ``max_i (B v)_i / v_i``, v > 0
    (Collatz-Wielandt), v from a few power steps."""
    v[:] = 1.0
    rho = np.inf
    for it in range(4):
        b0 = B[0, 0] * v[0] + B[0, 1] * v[1] + B[0, 2] * v[2]
        b1 = B[1, 0] * v[0] + B[1, 1] * v[1] + B[1, 2] * v[2]
        b2 = B[2, 0] * v[0] + B[2, 1] * v[1] + B[2, 2] * v[2]
        rho = min(rho, max(b0 / v[0], max(b1 / v[1], b2 / v[2])))
        eps = 1e-6 * (b0 + b1 + b2) + 1e-300   # keep v positive
        v[0], v[1], v[2] = b0 + eps, b1 + eps, b2 + eps
    return rho


@njit(cache=True)
def _screen_one(net, tu, tv, tw, h, dlo, dhi, J, A, E, blo, bhi):
    """Step 1 on one element: (certified, lo, hi, det J at the centre)."""
    h[:] = 0.0   # h[0]: H at the centre, h[1 + d]: its derivative in direction d
    for i in range(net.shape[0]):
        for j in range(net.shape[1]):
            for k in range(net.shape[2]):
                b = (tu[0, i] * tv[0, j] * tw[0, k], tu[1, i] * tv[0, j] * tw[0, k],
                     tu[0, i] * tv[1, j] * tw[0, k], tu[0, i] * tv[0, j] * tw[1, k])
                for r in range(4):
                    for c in range(4):
                        h[r, c] += b[r] * net[i, j, k, c]
    wmin, wmax = _weights(net)[1:]
    iw = 1.0 / h[0, 3]
    for c in range(3):
        for d in range(3):
            J[c, d] = (h[1 + d, c] - h[0, c] * iw * h[1 + d, 3]) * iw
    det0 = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
            - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
            + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
    if not (wmin > 0 and np.isfinite(det0) and det0 != 0.0):
        return False, 0.0, 0.0, det0
    # |J0^-1| = |adjugate| / |det|
    for r in range(3):
        for c in range(3):
            r1, r2, c1, c2 = (c + 1) % 3, (c + 2) % 3, (r + 1) % 3, (r + 2) % 3
            A[r, c] = abs(J[r1, c1] * J[r2, c2] - J[r1, c2] * J[r2, c1]) / abs(det0)
    # enclosures of x - x_c over the element and of the derivative nets of (X - x_c w, w)
    blo[:], bhi[:], dlo[:], dhi[:] = np.inf, -np.inf, np.inf, -np.inf
    deg = (net.shape[0] - 1, net.shape[1] - 1, net.shape[2] - 1)
    for i in range(net.shape[0]):
        for j in range(net.shape[1]):
            for k in range(net.shape[2]):
                w = net[i, j, k, 3]
                for c in range(3):
                    x = net[i, j, k, c] / w - h[0, c] * iw
                    blo[c], bhi[c] = min(blo[c], x), max(bhi[c], x)
                for d in range(3):
                    i1, j1, k1 = i + (d == 0), j + (d == 1), k + (d == 2)
                    if i1 > deg[0] or j1 > deg[1] or k1 > deg[2]:
                        continue
                    dw = deg[d] * (net[i1, j1, k1, 3] - w)
                    for c in range(4):
                        v = dw if c == 3 else deg[d] * (net[i1, j1, k1, c] - net[i, j, k, c]
                                                        - h[0, c] * iw * (net[i1, j1, k1, 3] - w))
                        dlo[d, c], dhi[d, c] = min(dlo[d, c], v), max(dhi[d, c], v)
    for c in range(3):
        for d in range(3):  # x_d = (X'_d - x' w_d) / w in interval arithmetic
            q = (blo[c] * dlo[d, 3], blo[c] * dhi[d, 3], bhi[c] * dlo[d, 3], bhi[c] * dhi[d, 3])
            p0, p1 = min(min(q[0], q[1]), min(q[2], q[3])), max(max(q[0], q[1]), max(q[2], q[3]))
            n0, n1 = dlo[d, c] - p1, dhi[d, c] - p0
            lo = min(n0 / wmin, n0 / wmax)
            hi = max(n1 / wmin, n1 / wmax)
            E[c, d] = max(hi - J[c, d], J[c, d] - lo)
    for r in range(3):      # B = |J0^-1| E, stored in J
        for d in range(3):
            J[r, d] = A[r, 0] * E[0, d] + A[r, 1] * E[1, d] + A[r, 2] * E[2, d]
    rho = _perron_bound(J, blo)
    if not rho < _RHO_MAX:
        return False, 0.0, 0.0, det0
    a, b = det0 * (1.0 - rho) ** 3, det0 * (1.0 + rho) ** 3
    return True, min(a, b), max(a, b), det0


@njit(parallel=True, cache=True)
def _screen_block(nets, tu, tv, tw, ok, lo, hi, centre):
    n = nets.shape[0]
    for ch in prange((n + _CHUNK - 1) // _CHUNK):
        h, dlo, dhi = np.empty((4, 4)), np.empty((3, 4)), np.empty((3, 4))
        J, A, W = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
        blo, bhi = np.empty(3), np.empty(3)
        for e in range(ch * _CHUNK, min(n, (ch + 1) * _CHUNK)):
            ok[e], lo[e], hi[e], centre[e] = _screen_one(nets[e], tu, tv, tw, h, dlo, dhi,
                                                         J, A, W, blo, bhi)


@njit(cache=True)
def _sample(c, flat, box, net, rational):
    """det J (local) at the Greville point of coefficient ``flat`` of sub-box ``box``."""
    n0, n1, n2 = c.shape
    i, j, k = flat // (n1 * n2), (flat // n2) % n1, flat % n2
    t = (i / (n0 - 1), j / (n1 - 1), k / (n2 - 1))
    corner = (i == 0 or i == n0 - 1) and (j == 0 or j == n1 - 1) and (k == 0 or k == n2 - 1)
    val = c[i, j, k] if corner else _eval3(c, t[0], t[1], t[2])
    if rational:
        g0 = box[0, 0] + t[0] * (box[0, 1] - box[0, 0])
        g1 = box[1, 0] + t[1] * (box[1, 1] - box[1, 0])
        g2 = box[2, 0] + t[2] * (box[2, 1] - box[2, 0])
        val /= _eval3(net[:, :, :, 3], g0, g1, g2) ** 4
    return val


@njit(parallel=True, cache=True)
def _exact_block(nets, idx, lo, hi, smin, smax):
    """Step 2 on elements ``idx``: coefficient bounds and exact samples of det J."""
    for n in prange(idx.shape[0]):
        e = idx[n]
        net = nets[e]
        rational, wmin, wmax = _weights(net)
        N = _det_numerator(net, rational)
        lo[e], hi[e] = _det_bounds(N.min(), N.max(), wmin, wmax, rational)
        box = np.zeros((3, 2))
        box[:, 1] = 1.0
        n0, n1, n2 = N.shape
        smin[e], smax[e] = np.inf, -np.inf
        for s in range(10):   # the 8 corners (coefficients = values), the two extremes
            f = (((s & 1) * (n0 - 1) * n1 + ((s >> 1) & 1) * (n1 - 1)) * n2
                 + ((s >> 2) & 1) * (n2 - 1)) if s < 8 else (np.argmin(N) if s == 8
                                                              else np.argmax(N))
            v = _sample(N, f, box, net, rational)
            smin[e], smax[e] = min(smin[e], v), max(smax[e], v)


@njit(cache=True)
def _split(c, axis, left, right):
    """de Casteljau at 1/2 along ``axis``: the two halves' coefficients."""
    n = c.shape[axis] - 1
    st = 1
    for a in range(axis + 1, 3):
        st *= c.shape[a]
    cf, lf, rf = c.reshape(-1), left.reshape(-1), right.reshape(-1)
    tmp = np.empty(n + 1)
    for f in range(cf.size):
        if (f // st) % (n + 1):
            continue
        for i in range(n + 1):
            tmp[i] = cf[f + i * st]
        for r in range(n + 1):
            lf[f + r * st] = tmp[0]
            rf[f + (n - r) * st] = tmp[n - r]
            for i in range(n - r):
                tmp[i] = 0.5 * (tmp[i] + tmp[i + 1])


@njit(cache=True)
def _refine_one(net, sigma, t_loc, max_depth):
    """Step 3: (fold found, undecided, lo, hi, smin, smax) of det J (local units)."""
    rational, wmin, wmax = _weights(net)
    C = _det_numerator(net, rational)
    tN = t_loc * (wmin ** 4 if rational else 1.0)
    stack = np.empty((max_depth + 2,) + C.shape)
    boxes = np.zeros((max_depth + 2, 3, 2))
    depth = np.zeros(max_depth + 2, np.int64)
    left, right = np.empty_like(C), np.empty_like(C)
    stack[0] = C
    boxes[0, :, 1] = 1.0
    top = 0
    nlo, nhi, smin, smax = np.inf, -np.inf, np.inf, -np.inf
    fold = undecided = False
    while top >= 0:
        c, box, d = stack[top], boxes[top].copy(), depth[top]
        top -= 1
        cmin, cmax = c.min(), c.max()
        bad = np.argmin(c) if sigma > 0 else np.argmax(c)
        if sigma * c.reshape(-1)[bad] >= -tN:        # certified piece
            nlo, nhi = min(nlo, cmin), max(nhi, cmax)
            continue
        v = _sample(c, bad, box, net, rational)
        smin, smax = min(smin, v), max(smax, v)
        if sigma * v < -t_loc:
            fold = True
            break
        if d >= max_depth:
            undecided = True
            nlo, nhi = min(nlo, cmin), max(nhi, cmax)
            continue
        jumps = (np.abs(c[1:] - c[:-1]).max(), np.abs(c[:, 1:] - c[:, :-1]).max(),
                 np.abs(c[:, :, 1:] - c[:, :, :-1]).max())
        axis = 0 if jumps[0] >= max(jumps[1], jumps[2]) else (1 if jumps[1] >= jumps[2] else 2)
        _split(c, axis, left, right)
        mid = 0.5 * (box[axis, 0] + box[axis, 1])
        for half, sub in ((1, right), (0, left)):   # left explored first
            top += 1
            stack[top] = sub
            boxes[top] = box
            boxes[top, axis, 1 - half] = mid
            depth[top] = d + 1
    if fold:
        nlo, nhi = C.min(), C.max()
    lo, hi = _det_bounds(nlo, nhi, wmin, wmax, rational)
    return fold, undecided, lo, hi, smin, smax


@dataclass(frozen=True)
class FoldCheck:
    """Certified sign classification of det J per patch.

    Attributes
    ----------
    folded : list of int
        Sorted patch ids where det J takes both signs beyond the tolerance
        (each sign witnessed by an exact sample of det J).
    bounds : (n_patches, 2) float64
        Certified ``[lo, hi]`` containing det J over each patch (w.r.t. the
        patch parameters).
    samples : (n_patches, 2) float64
        Smallest and largest det J actually sampled: ``lo <= samples[:, 0]``
        and ``samples[:, 1] <= hi``.
    uncertain : list of int
        Patches not folded whose certification ran out of subdivision depth
        (no wrong-sign sample beyond the tolerance was found).
    """

    folded: list
    bounds: np.ndarray
    samples: np.ndarray
    uncertain: list


def _per_patch(mesh, lo, hi, n, offsets):
    """Per-element ``lo``, ``hi`` (concatenated over blocks) to ``(n, 2)`` per patch."""
    per_block = np.split(np.stack([lo, hi], axis=1), offsets[1:-1])
    return patch_jacobian_ranges(mesh, per_block, n)


def jacobian_sign_ranges(mesh, frame, *, rtol: float = FOLD_RTOL, max_depth: int = 12,
                         n_patches: int | None = None) -> FoldCheck:
    """Certified classification of the sign of det J on every patch of one frame.

    Parameters
    ----------
    mesh : BezierMesh
    frame : BezierFrame
        From ``mesh.extract(points)``; ``frame.elements[b]`` is
        ``(E_b, p+1, q+1, r+1, K >= 4)`` homogeneous nets (positive weights).
    rtol : float
        A patch is folded when it has exact samples ``det J < -rtol * S`` and
        ``det J > rtol * S``, ``S`` its largest sampled ``|det J|``; smaller
        values count as zero (collapsed edges and faces are not folds).
    max_depth : int
        Subdivision levels per doubtful element (depth first, halving).
    n_patches : int, optional
        Default: one more than the largest patch id in ``mesh.blocks``.

    Returns
    -------
    FoldCheck
    """
    parts = []
    for blk, nets in zip(mesh.blocks, frame.elements):
        nets = np.ascontiguousarray(nets)
        E = blk.n_elements
        tabs = [bernstein(d, np.array([0.5]), derivatives=1)[:, 0] for d in blk.degrees]
        ok, lo, hi, smin = np.empty(E, bool), np.empty(E), np.empty(E), np.empty(E)
        _screen_block(nets, *tabs, ok, lo, hi, smin)
        smax = smin.copy()
        _exact_block(nets, np.flatnonzero(~ok), lo, hi, smin, smax)
        vol = np.prod(blk.domain[:, :, 1] - blk.domain[:, :, 0], axis=1)
        parts.append(np.stack([lo / vol, hi / vol, smin / vol, smax / vol, vol]))
    lo, hi, smin, smax, vol = np.concatenate(parts, axis=1)
    P = n_patches or 1 + max(int(b.patch.max()) for b in mesh.blocks)
    pid = np.concatenate([b.patch for b in mesh.blocks])
    offsets = np.cumsum([0] + [b.n_elements for b in mesh.blocks])
    undecided = np.zeros(len(pid), bool)
    for final in (False, True):
        pmin, pmax = _per_patch(mesh, smin, smax, P, offsets).T
        t = rtol * np.maximum(np.abs(pmin), np.abs(pmax))
        folded = (pmin < -t) & (pmax > t)
        if final:
            break
        sigma = np.where(pmax >= -pmin, 1.0, -1.0)   # the patch's orientation
        # elements whose certified bounds reach the other sign beyond the tolerance
        doubt = np.where(sigma[pid] > 0, lo < -t[pid], hi > t[pid]) & ~folded[pid]
        for e in np.flatnonzero(doubt):
            b = int(np.searchsorted(offsets, e, side='right')) - 1
            r = e - offsets[b]
            f, u, l, h, a, c = _refine_one(np.ascontiguousarray(frame.elements[b][r]),
                                           sigma[pid[e]], t[pid[e]] * vol[e], max_depth)
            lo[e], hi[e] = l / vol[e], h / vol[e]
            smin[e], smax[e] = min(smin[e], a / vol[e]), max(smax[e], c / vol[e])
            undecided[e] = u and not f
    unc = np.zeros(P, bool)
    unc[pid[undecided]] = True
    plo, phi = _per_patch(mesh, lo, hi, P, offsets).T
    return FoldCheck(folded=[int(p) for p in np.flatnonzero(folded)],
                     bounds=np.stack([np.minimum(plo, pmin), np.maximum(phi, pmax)],
                                     axis=1),   # samples are values: inside up to round-off
                     samples=np.stack([pmin, pmax], axis=1),
                     uncertain=[int(p) for p in np.flatnonzero(unc & ~folded)])
