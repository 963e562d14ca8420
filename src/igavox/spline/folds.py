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
from numba import njit
from numba.extending import register_jitable

from .basis import bernstein
from .detj import (det_bounds, det_numerator_into, exact_element, exact_scratch_shapes,
                   sample_det, screen_element, weights_range)
from .quadrature import patch_jacobian_ranges
from ..jit import TASK
from ..threads import chunk_tasks

__all__ = ["FoldCheck", "jacobian_sign_ranges", "element_bounds", "classify_folds",
           "det_bernstein", "screen_tables", "FOLD_RTOL"]

#: Relative tolerance: a sample counts as a sign only if
#: ``|det J| > FOLD_RTOL * max |det J|`` over its patch.  Round-off of the
#: coefficients is ~1e-14 of that maximum, so a collapsed edge or face (det J
#: = 0 there, e.g. a ventricle apex) stays below it, while real folds in the
#: reference data reach 1e-3 of the maximum.
FOLD_RTOL = 1e-9
_CHUNK = 256
_EXACT_CHUNK = 8


@register_jitable
def _exact_scratch(n0, n1, n2):
    """The exact step's scratch arrays ``H, Hu, Hv, Hw, M, D, N, tabs`` for nets of
    shape (n0, n1, n2) (:func:`~.detj.exact_scratch_shapes`), from Python or a kernel."""
    s = exact_scratch_shapes(n0, n1, n2)
    return (np.empty(s[0]), np.empty(s[1]), np.empty(s[2]), np.empty(s[3]), np.empty(s[4]),
            np.empty(s[5]), np.empty(s[6]), np.empty(s[7]))


@njit(cache=True)
def _det_numerator(net, rational, H, Hu, Hv, Hw, M, D, N, tabs):
    """Bernstein coefficients of det J (polynomial) or of w^4 det J (rational), a new array.

    ``net`` is one homogeneous element net (p+1, q+1, r+1, K >= 4); derivatives
    are with respect to the element-local coordinates in [0, 1]^3.
    """
    det_numerator_into(net, rational, H, Hu, Hv, Hw, M, D, N, tabs)
    return N.copy() if rational else D.copy()


def det_bernstein(net: np.ndarray) -> tuple[np.ndarray, bool]:
    """Exact Bernstein coefficients of the sign-determining numerator of det J.

    ``net`` is one homogeneous element net ``(p+1, q+1, r+1, K >= 4)``.  Returns
    the ``(3p, 3q, 3r)`` coefficients of det J (element-local coordinates) when
    the element's weights are all equal, else the ``(4p, 4q, 4r)`` ones of
    ``w^4 det J``; and whether the element is rational.
    """
    net = np.ascontiguousarray(net, dtype=np.float64)
    rational = bool(weights_range(net)[0])
    return _det_numerator(net, rational, *_exact_scratch(*net.shape[:3])), rational


def _screen_block(nets, tu, tv, tw, ok, lo, hi, centre):
    """Step 1 on every element of one block (threads over nogil calls, not a parfor:
    a third less cold compile)."""
    chunk_tasks(_screen_task, nets.shape[0], _CHUNK, nets, tu, tv, tw, ok, lo, hi, centre)


@njit(**TASK)
def _screen_task(c0, c1, nets, tu, tv, tw, ok, lo, hi, centre):
    n = nets.shape[0]
    h, dlo, dhi = np.empty((4, 4)), np.empty((3, 4)), np.empty((3, 4))
    J, A, W = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    blo, bhi = np.empty(3), np.empty(3)
    for e in range(c0 * _CHUNK, min(n, c1 * _CHUNK)):
        ok[e], lo[e], hi[e], centre[e] = screen_element(nets[e], tu, tv, tw, h, dlo, dhi,
                                                        J, A, W, blo, bhi)


def _exact_block(nets, idx, lo, hi, smin, smax):
    """Step 2 on elements ``idx``: coefficient bounds and exact samples of det J."""
    chunk_tasks(_exact_task, idx.shape[0], _EXACT_CHUNK, nets, idx, lo, hi, smin, smax)


@njit(**TASK)
def _exact_task(c0, c1, nets, idx, lo, hi, smin, smax):
    n = idx.shape[0]
    H, Hu, Hv, Hw, M, D, N, tabs = _exact_scratch(nets.shape[1], nets.shape[2], nets.shape[3])
    for m in range(c0 * _EXACT_CHUNK, min(n, c1 * _EXACT_CHUNK)):
        e = idx[m]
        lo[e], hi[e], smin[e], smax[e] = exact_element(nets[e], H, Hu, Hv, Hw, M, D, N, tabs)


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
    rational, wmin, wmax = weights_range(net)
    H, Hu, Hv, Hw, M, D, N, tabs = _exact_scratch(net.shape[0], net.shape[1], net.shape[2])
    C = _det_numerator(net, rational, H, Hu, Hv, Hw, M, D, N, tabs)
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
        v = sample_det(c, bad, box[0, 0], box[0, 1], box[1, 0], box[1, 1], box[2, 0],
                       box[2, 1], net, rational, tabs)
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
    lo, hi = det_bounds(nlo, nhi, wmin, wmax, rational)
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


def screen_tables(block) -> list:
    """The screen's ``(2, d + 1)`` Bernstein values and derivatives at 1/2, per direction."""
    return [np.ascontiguousarray(bernstein(d, np.array([0.5]), derivatives=1)[:, 0])
            for d in block.degrees]


def element_bounds(mesh, frame) -> tuple[np.ndarray, ...]:
    """Steps 1 and 2 on every element: ``lo, hi, smin, smax`` of det J (element-local
    units), each ``(n_elements,)`` concatenated over ``mesh.blocks`` in order.

    ``lo, hi`` bound det J over the element; ``smin, smax`` are the smallest and
    largest of its exact samples (the centre only, where the screen certified it).
    """
    parts = []
    for blk, nets in zip(mesh.blocks, frame.elements):
        nets = np.ascontiguousarray(nets)
        E = blk.n_elements
        ok, lo, hi, smin = np.empty(E, bool), np.empty(E), np.empty(E), np.empty(E)
        _screen_block(nets, *screen_tables(blk), ok, lo, hi, smin)
        smax = smin.copy()
        _exact_block(nets, np.flatnonzero(~ok), lo, hi, smin, smax)
        parts.append(np.stack([lo, hi, smin, smax]))
    return tuple(np.concatenate(parts, axis=1))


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
    return classify_folds(mesh, *element_bounds(mesh, frame),
                          lambda b, r: np.ascontiguousarray(frame.elements[b][r]),
                          rtol=rtol, max_depth=max_depth, n_patches=n_patches)


def classify_folds(mesh, lo, hi, smin, smax, net_of, *, rtol: float = FOLD_RTOL,
                   max_depth: int = 12, n_patches: int | None = None) -> FoldCheck:
    """Step 3 and the per-patch classification from :func:`element_bounds`' arrays.

    ``net_of(b, r)`` returns element ``r`` of block ``b``'s homogeneous net
    ``(p+1, q+1, r+1, K)`` (C-contiguous), for the few doubtful elements that
    are subdivided; the CUDA backend copies just those from the device.
    Options as :func:`jacobian_sign_ranges`.
    """
    vol = np.concatenate([np.prod(b.domain[:, :, 1] - b.domain[:, :, 0], axis=1)
                          for b in mesh.blocks])
    lo, hi, smin, smax = lo / vol, hi / vol, smin / vol, smax / vol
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
            f, u, l, h, a, c = _refine_one(net_of(b, r), sigma[pid[e]], t[pid[e]] * vol[e],
                                           max_depth)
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
