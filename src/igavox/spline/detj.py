"""The fold check's per-element numerics, shared by the CPU kernels and the CUDA backend.

:mod:`igavox.spline.folds` runs these per Bézier element on the CPU (in its
parallel kernels) and :mod:`igavox.voxelize.cuda.kernels` calls the same
functions from its CUDA kernels, where numba-cuda compiles them as device
functions; so the screen, the Bernstein coefficients of det J and its exact
samples exist once.  Rules for that (as in the voxel stages): nothing here
allocates (the caller passes the scratch arrays, shaped by
:func:`exact_scratch_shapes`), and no NumPy scalar functions (``math``
instead).  A net is one element's homogeneous ``(p+1, q+1, r+1, K >= 4)``
array, columns ``(w x, w y, w z, w, ...)``.
"""

from __future__ import annotations

import math

from numba import njit
from numba.extending import register_jitable

from ..jit import HOT_EXACT

__all__ = ["screen_element", "exact_element", "det_numerator_into", "exact_scratch_shapes",
           "weights_range", "det_bounds", "sample_det", "RHO_MAX"]

RHO_MAX = 0.9

#: the larger shared functions: called, not inlined (inlined, the convolutions alone
#: copy one loop nest twenty times into every caller), and without reference counting
#: of their array arguments (they allocate nothing): per call that cost more than the work
_CALLED = dict(cache=True, _nrt=False, error_model="numpy")


@register_jitable
def exact_scratch_shapes(n0, n1, n2):
    """Shapes of the scratch arrays ``H, Hu, Hv, Hw, M, D, N, tabs`` of
    :func:`exact_element` for nets of shape ``(n0, n1, n2)`` (degrees ``n - 1``).

    Plain Python where Python calls it (the CUDA backend sizes its device scratch),
    compiled into the CPU kernels that allocate the scratch themselves."""
    P, Q, R = n0 - 1, n1 - 1, n2 - 1
    return ((4, n0, n1, n2), (4, P, n1, n2), (4, n0, Q, n2), (4, n0, n1, R),
            (6, 2 * P + 1, 2 * Q, 2 * R), (3 * P, 3 * Q, 3 * R), (4 * P, 4 * Q, 4 * R),
            (3, 4 * max(P, max(Q, R)) + 2))


@njit(**_CALLED)
def weights_range(net):
    """(rational, wmin, wmax) of one net's weights."""
    wmin = wmax = net[0, 0, 0, 3]
    for i in range(net.shape[0]):
        for j in range(net.shape[1]):
            for k in range(net.shape[2]):
                w = net[i, j, k, 3]
                wmin = min(wmin, w)
                wmax = max(wmax, w)
    return wmax - wmin > 1e-13 * wmax, wmin, wmax


@njit(**HOT_EXACT)
def det_bounds(nlo, nhi, wmin, wmax, rational):
    """Bounds of det J from bounds of its numerator (w^4 det J with w in [wmin, wmax])."""
    if not rational:
        return nlo, nhi
    return (nlo / (wmin if nlo < 0 else wmax) ** 4, nhi / (wmin if nhi > 0 else wmax) ** 4)


@njit(**HOT_EXACT)
def _binom_into(n, b):
    """``b[:n+1]`` = binomial coefficients C(n, i)."""
    b[0] = 1.0
    for i in range(1, n + 1):
        b[i] = b[i - 1] * (n - i + 1) / i


@njit(**HOT_EXACT)
def _bern_into(n, t, b):
    """``b[:n+1]`` = Bernstein polynomials of degree n at t (de Casteljau)."""
    for i in range(n + 1):
        b[i] = 0.0
    b[0] = 1.0
    for d in range(1, n + 1):
        for i in range(d, 0, -1):
            b[i] = (1.0 - t) * b[i] + t * b[i - 1]
        b[0] *= 1.0 - t


@njit(**_CALLED)
def _scale3(a, inverse, tabs):
    """Multiply (or divide) coefficients by C(n0, i) C(n1, j) C(n2, k), in place."""
    _binom_into(a.shape[0] - 1, tabs[0])
    _binom_into(a.shape[1] - 1, tabs[1])
    _binom_into(a.shape[2] - 1, tabs[2])
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                f = tabs[0, i] * tabs[1, j] * tabs[2, k]
                a[i, j, k] = a[i, j, k] / f if inverse else a[i, j, k] * f


@njit(**_CALLED)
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


@njit(**HOT_EXACT)
def _pair(a, b):
    """Index of the 2x2 minor of rows ``a < b`` (of 4) in ``M``."""
    return a * (7 - a) // 2 + b - a - 1


@njit(**HOT_EXACT)
def _zero3(a):
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                a[i, j, k] = 0.0


@njit(**_CALLED)
def _minor3(Hu, M, a0, a1, a2, D):
    """D += det of rows a0, a1, a2 of (H_u; H_v; H_w) by expansion along H_u."""
    _conv(Hu[a0], M[_pair(a1, a2)], 1.0, D)
    _conv(Hu[a1], M[_pair(a0, a2)], -1.0, D)
    _conv(Hu[a2], M[_pair(a0, a1)], 1.0, D)


@njit(**_CALLED)
def det_numerator_into(net, rational, H, Hu, Hv, Hw, M, D, N, tabs):
    """Bernstein coefficients of det J (polynomial: into ``D``) or of w^4 det J
    (rational: into ``N``); derivatives with respect to the element-local
    coordinates in [0, 1]^3.  Scratch as :func:`exact_scratch_shapes`.
    """
    P, Q, R = net.shape[0] - 1, net.shape[1] - 1, net.shape[2] - 1
    w0 = net[0, 0, 0, 3]
    for i in range(P + 1):
        for j in range(Q + 1):
            for k in range(R + 1):
                w = net[i, j, k, 3]
                H[3, i, j, k] = w
                for c in range(3):  # translate to the first control point: less cancellation
                    H[c, i, j, k] = net[i, j, k, c] - net[0, 0, 0, c] / w0 * w
    # loops, not array expressions: numba's code for those is large, and every caller
    # links it and optimizes and compiles it again (12 s of cold compile)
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
        _scale3(H[c], False, tabs)
        _scale3(Hu[c], False, tabs)
        _scale3(Hv[c], False, tabs)
        _scale3(Hw[c], False, tabs)
    for m in range(6):
        _zero3(M[m])
    ncol = 4 if rational else 3
    for a in range(ncol):   # 2x2 minors of the rows H_v, H_w
        for b in range(a + 1, ncol):
            _conv(Hv[a], Hw[b], 1.0, M[_pair(a, b)])
            _conv(Hv[b], Hw[a], -1.0, M[_pair(a, b)])
    _zero3(D)
    if not rational:   # 3x3 minors of H_u, H_v, H_w
        _minor3(Hu, M, 0, 1, 2, D)
        _scale3(D, True, tabs)
        s = w0 ** 3
        for i in range(D.shape[0]):
            for j in range(D.shape[1]):
                for k in range(D.shape[2]):
                    D[i, j, k] = D[i, j, k] / s
        return
    _zero3(N)
    for c in range(4):  # expansion along the row H; N = -det4 = w^4 det J
        a0, a1, a2 = (1, 2, 3) if c == 0 else ((0, 2, 3) if c == 1 else
                                               ((0, 1, 3) if c == 2 else (0, 1, 2)))
        _zero3(D)
        _minor3(Hu, M, a0, a1, a2, D)
        _conv(H[c], D, 1.0 if c % 2 else -1.0, N)
    _scale3(N, True, tabs)


@njit(**_CALLED)
def _eval3(a, u, v, w, tabs):
    """Value at (u, v, w) of the trivariate Bernstein polynomial with coefficients a."""
    _bern_into(a.shape[0] - 1, u, tabs[0])
    _bern_into(a.shape[1] - 1, v, tabs[1])
    _bern_into(a.shape[2] - 1, w, tabs[2])
    s = 0.0
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            t = 0.0
            for k in range(a.shape[2]):
                t += tabs[2, k] * a[i, j, k]
            s += tabs[0, i] * tabs[1, j] * t
    return s


@njit(**_CALLED)
def sample_det(c, idx, u0, u1, v0, v1, w0, w1, net, rational, tabs):
    """det J (local units) at the Greville point of coefficient ``idx`` (C order) of
    the coefficients ``c`` of sub-box ``[u0, u1] x [v0, v1] x [w0, w1]`` of ``net``."""
    n0, n1, n2 = c.shape[0], c.shape[1], c.shape[2]
    i, j, k = idx // (n1 * n2), (idx // n2) % n1, idx % n2
    t0, t1, t2 = i / (n0 - 1), j / (n1 - 1), k / (n2 - 1)
    corner = (i == 0 or i == n0 - 1) and (j == 0 or j == n1 - 1) and (k == 0 or k == n2 - 1)
    val = c[i, j, k] if corner else _eval3(c, t0, t1, t2, tabs)
    if rational:
        g0 = u0 + t0 * (u1 - u0)
        g1 = v0 + t1 * (v1 - v0)
        g2 = w0 + t2 * (w1 - w0)
        val /= _eval3(net[:, :, :, 3], g0, g1, g2, tabs) ** 4
    return val


@njit(**_CALLED)
def coef_extremes(c):
    """(min, max, argmin, argmax) of a 3-D array (C-order positions, the first one;
    NaN wins, as NumPy's)."""
    lo = hi = c[0, 0, 0]
    ilo = ihi = 0
    m = 0
    for i in range(c.shape[0]):
        for j in range(c.shape[1]):
            for k in range(c.shape[2]):
                v = c[i, j, k]
                if math.isnan(v):
                    if not math.isnan(lo):
                        lo, ilo = v, m
                    if not math.isnan(hi):
                        hi, ihi = v, m
                elif v < lo:
                    lo, ilo = v, m
                elif v > hi:
                    hi, ihi = v, m
                m += 1
    return lo, hi, ilo, ihi


@njit(**_CALLED)
def exact_element(net, H, Hu, Hv, Hw, M, D, N, tabs):
    """The exact step on one element: (lo, hi) bounds of det J from its Bernstein
    coefficients and (smin, smax) of ten exact samples (the 8 corners, the
    extreme coefficients' Greville points); local units.  Scratch as
    :func:`exact_scratch_shapes`."""
    rational, wmin, wmax = weights_range(net)
    det_numerator_into(net, rational, H, Hu, Hv, Hw, M, D, N, tabs)
    C = N if rational else D
    cmin, cmax, imin, imax = coef_extremes(C)
    lo, hi = det_bounds(cmin, cmax, wmin, wmax, rational)
    n0, n1, n2 = C.shape[0], C.shape[1], C.shape[2]
    smin, smax = math.inf, -math.inf
    for q in range(10):   # the 8 corners (coefficients = values), the two extremes
        f = (((q & 1) * (n0 - 1) * n1 + ((q >> 1) & 1) * (n1 - 1)) * n2
             + ((q >> 2) & 1) * (n2 - 1)) if q < 8 else (imin if q == 8 else imax)
        v = sample_det(C, f, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, net, rational, tabs)
        smin, smax = min(smin, v), max(smax, v)
    return lo, hi, smin, smax


@njit(**_CALLED)
def _perron_bound(B, v):
    """Spectral radius bound of a nonnegative 3x3 B: ``max_i (B v)_i / v_i``, v > 0
    (Collatz-Wielandt), v from a few power steps."""
    v[0] = v[1] = v[2] = 1.0
    rho = math.inf
    for it in range(4):
        b0 = B[0, 0] * v[0] + B[0, 1] * v[1] + B[0, 2] * v[2]
        b1 = B[1, 0] * v[0] + B[1, 1] * v[1] + B[1, 2] * v[2]
        b2 = B[2, 0] * v[0] + B[2, 1] * v[1] + B[2, 2] * v[2]
        rho = min(rho, max(b0 / v[0], max(b1 / v[1], b2 / v[2])))
        eps = 1e-6 * (b0 + b1 + b2) + 1e-300   # keep v positive
        v[0], v[1], v[2] = b0 + eps, b1 + eps, b2 + eps
    return rho


@njit(**_CALLED)
def screen_element(net, tu, tv, tw, h, dlo, dhi, J, A, E, blo, bhi):
    """The screen on one element: (certified, lo, hi, det J at the centre), local units.

    With ``J0`` the Jacobian at the centre and interval enclosures
    ``|J - J0| <= E`` (convex hulls of the derivative nets, the quotient rule in
    interval arithmetic), a spectral radius ``rho(|J0^-1| E) < RHO_MAX`` puts
    det J in ``det J0 [(1 - rho)^3, (1 + rho)^3]``.  ``tu, tv, tw``: (2, n)
    Bernstein values and derivatives at 1/2 (``d + 1`` columns); the rest is scratch: ``h`` (4, 4),
    ``dlo, dhi`` (3, 4), ``J, A, E`` (3, 3), ``blo, bhi`` (3,).
    """
    for r in range(4):   # h[0]: H at the centre, h[1 + d]: its derivative in direction d
        for c in range(4):
            h[r, c] = 0.0
    n0, n1, n2 = net.shape[0], net.shape[1], net.shape[2]
    for i in range(n0):
        for j in range(n1):
            for k in range(n2):
                b = (tu[0, i] * tv[0, j] * tw[0, k], tu[1, i] * tv[0, j] * tw[0, k],
                     tu[0, i] * tv[1, j] * tw[0, k], tu[0, i] * tv[0, j] * tw[1, k])
                for r in range(4):
                    for c in range(4):
                        h[r, c] += b[r] * net[i, j, k, c]
    rational, wmin, wmax = weights_range(net)
    iw = 1.0 / h[0, 3]
    for c in range(3):
        for d in range(3):
            J[c, d] = (h[1 + d, c] - h[0, c] * iw * h[1 + d, 3]) * iw
    det0 = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
            - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
            + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
    if not (wmin > 0 and math.isfinite(det0) and det0 != 0.0):
        return False, 0.0, 0.0, det0
    for r in range(3):   # |J0^-1| = |adjugate| / |det|
        for c in range(3):
            r1, r2, c1, c2 = (c + 1) % 3, (c + 2) % 3, (r + 1) % 3, (r + 2) % 3
            A[r, c] = abs(J[r1, c1] * J[r2, c2] - J[r1, c2] * J[r2, c1]) / abs(det0)
    # enclosures of x - x_c over the element and of the derivative nets of (X - x_c w, w)
    for c in range(3):
        blo[c], bhi[c] = math.inf, -math.inf
        for q in range(4):
            dlo[c, q], dhi[c, q] = math.inf, -math.inf
    deg = (n0 - 1, n1 - 1, n2 - 1)
    for i in range(n0):
        for j in range(n1):
            for k in range(n2):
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
            q0, q1 = blo[c] * dlo[d, 3], blo[c] * dhi[d, 3]
            q2, q3 = bhi[c] * dlo[d, 3], bhi[c] * dhi[d, 3]
            p0, p1 = min(min(q0, q1), min(q2, q3)), max(max(q0, q1), max(q2, q3))
            n_lo, n_hi = dlo[d, c] - p1, dhi[d, c] - p0
            lo = min(n_lo / wmin, n_lo / wmax)
            hi = max(n_hi / wmin, n_hi / wmax)
            E[c, d] = max(hi - J[c, d], J[c, d] - lo)
    for r in range(3):      # B = |J0^-1| E, stored in J
        for d in range(3):
            J[r, d] = A[r, 0] * E[0, d] + A[r, 1] * E[1, d] + A[r, 2] * E[2, d]
    rho = _perron_bound(J, blo)
    if not rho < RHO_MAX:
        return False, 0.0, 0.0, det0
    a, b = det0 * (1.0 - rho) ** 3, det0 * (1.0 + rho) ** 3
    return True, min(a, b), max(a, b), det0
