"""Point evaluation on extracted Bézier element nets, for the voxel kernels.

Newton runs in a patch's parameter space ``(u, v, w)``; each evaluation finds
the element containing ``u`` (binary search over the patch's element
boundaries), maps to element-local ``t`` in [0, 1]^3 and evaluates the
element's homogeneous net with Bernstein polynomials by sum factorization.
Nets come from :meth:`BezierMesh.extract` of the frame (geometry and the
control-point fields in one sparse product), so there is no knot-span
arithmetic in the hot loop.  Loop bounds are compile-time constants for
degrees 1, 2 and 3 (LLVM unrolls them); a general path serves the others.
"""

from __future__ import annotations

import numpy as np
from numba import njit, uint64

from ..jit import CONTRACT, HOT

__all__ = ["ElementTable", "eval_bezier_point", "eval_bezier_value", "locate", "MAX_P1",
           "CONTRACT"]

MAX_P1 = 11

#: LLVM flags of the voxel kernels: fuse a * b + c into one FMA (one rounding
#: instead of two: as accurate or better, and half the instructions of the
#: contractions).  No reassociation: results do not depend on vector widths.


class ElementTable:
    """Where each element's net lives, and the element boundaries of each patch.

    Parameters
    ----------
    model : Model
    mesh : BezierMesh

    Attributes
    ----------
    degrees : (P, 3) int64
    element_shape : (P, 3) int64
    element_offset : (P,) int64
    breaks : (B,) float64 ; break_ptr : (P, 3) int64
        Distinct knots of every patch and direction (``element_shape + 1`` each).
    domain : (P, 3, 2) float64
        Parameter domain of every patch.
    rational : (P,) uint8
        1 where a patch has weights other than 1.
    """

    def __init__(self, model, mesh):
        P = model.n_patches
        self.degrees = np.array([p.degrees for p in model.patches], np.int64).reshape(P, 3)
        if self.degrees.max() + 1 > MAX_P1:
            raise ValueError(f"degree {self.degrees.max()} exceeds the voxel kernels' "
                             f"limit {MAX_P1 - 1}")
        self.element_shape = np.array([p.element_shape for p in model.patches],
                                      np.int64).reshape(P, 3)
        self.element_offset = np.asarray(model.element_offsets[:-1], np.int64)
        br, ptr, n = [], np.zeros((P, 3), np.int64), 0
        for i, p in enumerate(model.patches):
            for d in range(3):
                b = np.unique(p.knots[d][p.degrees[d]:len(p.knots[d]) - p.degrees[d]])
                ptr[i, d] = n
                br.append(b)
                n += len(b)
        self.breaks = np.concatenate(br)
        self.break_ptr = ptr
        self.domain = np.array([[(b[0], b[-1]) for b in br[3 * i:3 * i + 3]]
                                for i in range(P)]).reshape(P, 3, 2)
        self.rational = np.array([p.weights is not None and not np.all(p.weights == 1.0)
                                  for p in model.patches], np.uint8).reshape(P)
        self.mesh = mesh
        self.single_block = len(mesh.blocks) == 1
        self.net_ptr = net_layout(mesh)[1]    # per topology: the same for every frame

    def flat_nets(self, frame):
        """``(rows, K)`` nets of all elements and ``(E,)`` first row of each element
        (:func:`net_layout`)."""
        flat = [n.reshape(-1, n.shape[-1]) for n in frame.elements]
        return (flat[0] if self.single_block else np.concatenate(flat)), self.net_ptr


def net_layout(mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(row_start, net_ptr)`` of the flat nets: the first row of each element block
    (and the total, last) and the first row of each element (model order); the blocks'
    nets one after the other, each element's ``prod(net_shape)`` rows in C order."""
    sizes = [int(np.prod(b.net_shape)) for b in mesh.blocks]
    starts = np.cumsum([0] + [b.n_elements * s for b, s in zip(mesh.blocks, sizes)])
    ptr = np.empty(mesh.n_elements, np.int64)
    for k, (blk, s) in enumerate(zip(mesh.blocks, sizes)):
        ptr[blk.elements] = starts[k] + np.arange(blk.n_elements) * s
    return starts.astype(np.int64), ptr


@njit(**HOT)
def locate(breaks, b0, n, x):
    """Element ``a`` in ``0..n-1`` with ``breaks[b0+a] <= x < breaks[b0+a+1]`` (clamped)."""
    lo, hi = 0, n
    while hi - lo > 1:
        m = (lo + hi) // 2
        if x < breaks[b0 + m]:
            hi = m
        else:
            lo = m
    return lo


@njit(**HOT)
def _bernstein_step(B, row, k, s, t):
    """Degree k - 1 to k in place: one step of the Bernstein recursion at t (s = 1 - t)."""
    saved = 0.0
    for j in range(k):
        tmp = B[row, j]
        B[row, j] = saved + s * tmp
        saved = t * tmp
    B[row, k] = saved


@njit(**HOT)
def _bernstein_value(p, t, B, row):
    """Bernstein values of degree p at t into row (no derivatives)."""
    s = 1.0 - t
    if p == 3:
        B[row, 0] = s * s * s
        B[row, 1] = 3.0 * t * s * s
        B[row, 2] = 3.0 * t * t * s
        B[row, 3] = t * t * t
    elif p == 2:
        B[row, 0] = s * s
        B[row, 1] = 2.0 * t * s
        B[row, 2] = t * t
    elif p == 1:
        B[row, 0] = s
        B[row, 1] = t
    else:
        B[row, 0] = 1.0
        for k in range(1, p + 1):
            _bernstein_step(B, row, k, s, t)


@njit(**HOT)
def _bernstein(p, t, B, dB, row, scale):
    """Bernstein values and derivatives (times ``scale``) of degree p at t into row."""
    s = 1.0 - t
    if p <= 3:
        _bernstein_value(p, t, B, row)
    if p == 3:
        dB[row, 0] = -3.0 * s * s * scale
        dB[row, 1] = (3.0 * s * s - 6.0 * t * s) * scale
        dB[row, 2] = (6.0 * t * s - 3.0 * t * t) * scale
        dB[row, 3] = 3.0 * t * t * scale
    elif p == 2:
        dB[row, 0] = -2.0 * s * scale
        dB[row, 1] = (2.0 * s - 2.0 * t) * scale
        dB[row, 2] = 2.0 * t * scale
    elif p == 1:
        dB[row, 0] = -scale
        dB[row, 1] = scale
    else:
        # degree p - 1 by the de Casteljau-like recursion, then derivative and degree p
        B[row, 0] = 1.0
        for k in range(1, p):
            _bernstein_step(B, row, k, s, t)
        prev = 0.0
        for j in range(p + 1):
            cur = B[row, j] if j < p else 0.0
            dB[row, j] = p * (prev - cur) * scale
            prev = cur
        _bernstein_step(B, row, p, s, t)


@njit(**HOT)
def _add_fields(nets, base, wab, B, R1, C, out_f):
    """Homogeneous field columns of one (a, b) row of a net, weighted, into out_f."""
    for c in range(R1):
        wv = wab * B[2, c]
        for k in range(C):
            out_f[k] += wv * nets[base + c, 4 + k]


@njit(**HOT)
def _contract(nets, r0, B, dB, P1, Q1, R1, out_x, out_J, out_f, rat):
    """Sum-factorized value, Jacobian (quotient rule) and fields of one net.

    ``rat`` False (all weights 1) skips the weight coordinate: a quarter less work.
    """
    K = nets.shape[1]
    C = K - 4
    for k in range(C):
        out_f[k] = 0.0
    h0 = h1 = h2 = h3 = 0.0
    u0 = u1 = u2 = u3 = 0.0
    v0 = v1 = v2 = v3 = 0.0
    w0 = w1 = w2 = w3 = 0.0
    for a in range(P1):
        s0 = s1 = s2 = s3 = 0.0
        sv0 = sv1 = sv2 = sv3 = 0.0
        sw0 = sw1 = sw2 = sw3 = 0.0
        for b in range(Q1):
            t0 = t1 = t2 = t3 = 0.0
            tw0 = tw1 = tw2 = tw3 = 0.0
            base = r0 + (a * Q1 + b) * R1
            for c in range(R1):
                r = base + c
                x0, x1, x2 = nets[r, 0], nets[r, 1], nets[r, 2]
                nc, dc = B[2, c], dB[2, c]
                t0 += nc * x0
                t1 += nc * x1
                t2 += nc * x2
                tw0 += dc * x0
                tw1 += dc * x1
                tw2 += dc * x2
                if rat:
                    x3 = nets[r, 3]
                    t3 += nc * x3
                    tw3 += dc * x3
            nb, db = B[1, b], dB[1, b]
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
                _add_fields(nets, base, B[0, a] * nb, B, R1, C, out_f)
        na, da = B[0, a], dB[0, a]
        h0 += na * s0
        h1 += na * s1
        h2 += na * s2
        h3 += na * s3
        u0 += da * s0
        u1 += da * s1
        u2 += da * s2
        u3 += da * s3
        v0 += na * sv0
        v1 += na * sv1
        v2 += na * sv2
        v3 += na * sv3
        w0 += na * sw0
        w1 += na * sw1
        w2 += na * sw2
        w3 += na * sw3
    if not rat:
        h3 = 1.0
    iw = 1.0 / h3
    x0, x1, x2 = h0 * iw, h1 * iw, h2 * iw
    out_x[0], out_x[1], out_x[2] = x0, x1, x2
    out_J[0, 0] = (u0 - x0 * u3) * iw
    out_J[1, 0] = (u1 - x1 * u3) * iw
    out_J[2, 0] = (u2 - x2 * u3) * iw
    out_J[0, 1] = (v0 - x0 * v3) * iw
    out_J[1, 1] = (v1 - x1 * v3) * iw
    out_J[2, 1] = (v2 - x2 * v3) * iw
    out_J[0, 2] = (w0 - x0 * w3) * iw
    out_J[1, 2] = (w1 - x1 * w3) * iw
    out_J[2, 2] = (w2 - x2 * w3) * iw
    for k in range(C):
        out_f[k] *= iw


@njit(**HOT)
def eval_bezier_point(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, p, u,
                      out_x, out_J, out_f, B, dB, rational):
    """Point, Jacobian d x / d u (patch parameters) and fields of patch ``p`` at ``u``.

    Parameters
    ----------
    nets : (rows, 4 + C) float64
        Homogeneous element nets, flattened (see :meth:`ElementTable.flat_nets`).
    net_ptr : (E,) int64
        First row of each element's net.
    u : (3,) float64
        Patch parameters (inside the patch domain).
    out_x : (3,) ; out_J : (3, 3) ; out_f : (C,) ; B, dB : (3, MAX_P1) scratch.
    rational : (P,) uint8
        0 for patches whose weights are all 1 (the weight coordinate is skipped).

    Returns
    -------
    element : int
        Global element evaluated.
    """
    e = 0
    for d in range(3):
        lo = locate(breaks, break_ptr[p, d], elem_shape[p, d], u[d])
        a0, a1 = breaks[break_ptr[p, d] + lo], breaks[break_ptr[p, d] + lo + 1]
        inv = 1.0 / (a1 - a0)
        _bernstein(degrees[p, d], (u[d] - a0) * inv, B, dB, d, inv)
        e = e * elem_shape[p, d] + lo
    e += elem_off[p]
    r0 = net_ptr[e]
    rat = rational[p] != 0
    P1, Q1, R1 = degrees[p, 0] + 1, degrees[p, 1] + 1, degrees[p, 2] + 1
    if P1 == 4 and Q1 == 4 and R1 == 4:
        _contract(nets, r0, B, dB, 4, 4, 4, out_x, out_J, out_f, rat)
    elif P1 == 3 and Q1 == 3 and R1 == 3:
        _contract(nets, r0, B, dB, 3, 3, 3, out_x, out_J, out_f, rat)
    elif P1 == 2 and Q1 == 2 and R1 == 2:
        _contract(nets, r0, B, dB, 2, 2, 2, out_x, out_J, out_f, rat)
    else:
        _contract(nets, r0, B, dB, P1, Q1, R1, out_x, out_J, out_f, rat)
    return e


@njit(**HOT)
def _contract_value(nets, r0, B, P1, Q1, R1, out_x, out_f, rat):
    """Sum-factorized value and fields of one net (40 % of :func:`_contract`'s work)."""
    K = nets.shape[1]
    C = K - 4
    for k in range(C):
        out_f[k] = 0.0
    h0 = h1 = h2 = h3 = 0.0
    for a in range(P1):
        s0 = s1 = s2 = s3 = 0.0
        for b in range(Q1):
            t0 = t1 = t2 = t3 = 0.0
            base = r0 + (a * Q1 + b) * R1
            for c in range(R1):
                r = uint64(base + c)
                nc = B[2, c]
                t0 += nc * nets[r, 0]
                t1 += nc * nets[r, 1]
                t2 += nc * nets[r, 2]
                if rat:
                    t3 += nc * nets[r, 3]
            nb = B[1, b]
            s0 += nb * t0
            s1 += nb * t1
            s2 += nb * t2
            s3 += nb * t3
            if C:
                _add_fields(nets, base, B[0, a] * nb, B, R1, C, out_f)
        na = B[0, a]
        h0 += na * s0
        h1 += na * s1
        h2 += na * s2
        h3 += na * s3
    iw = 1.0 / h3 if rat else 1.0
    out_x[0], out_x[1], out_x[2] = h0 * iw, h1 * iw, h2 * iw
    for k in range(C):
        out_f[k] *= iw


@njit(**HOT)
def eval_bezier_value(nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, p, u,
                      out_x, out_f, B, rational):
    """Point and fields of patch ``p`` at ``u`` without the Jacobian.

    Same arguments as :func:`eval_bezier_point` less ``out_J`` and ``dB``; for a
    check of a good predictor, which usually needs no Newton step.
    """
    e = 0
    for d in range(3):
        lo = locate(breaks, break_ptr[p, d], elem_shape[p, d], u[d])
        a0, a1 = breaks[break_ptr[p, d] + lo], breaks[break_ptr[p, d] + lo + 1]
        _bernstein_value(degrees[p, d], (u[d] - a0) / (a1 - a0), B, d)
        e = e * elem_shape[p, d] + lo
    e += elem_off[p]
    r0 = net_ptr[e]
    rat = rational[p] != 0
    P1, Q1, R1 = degrees[p, 0] + 1, degrees[p, 1] + 1, degrees[p, 2] + 1
    if P1 == 4 and Q1 == 4 and R1 == 4:
        _contract_value(nets, r0, B, 4, 4, 4, out_x, out_f, rat)
    elif P1 == 3 and Q1 == 3 and R1 == 3:
        _contract_value(nets, r0, B, 3, 3, 3, out_x, out_f, rat)
    elif P1 == 2 and Q1 == 2 and R1 == 2:
        _contract_value(nets, r0, B, 2, 2, 2, out_x, out_f, rat)
    else:
        _contract_value(nets, r0, B, P1, Q1, R1, out_x, out_f, rat)
    return e
