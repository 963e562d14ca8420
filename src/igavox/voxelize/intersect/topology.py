"""Faces shared by several patches, and collapsed faces, of one frame.

A face shared by two patches is intersected once and reported for both.
Extraction does not make shared control points bit-identical (different rows
of the extraction operators round differently), so faces are matched
geometrically, within ``1e-12`` of the model size, with a sweep over
invariant keys (centroids, :func:`_pairs`) and a full comparison of the candidates up to the
8 symmetries of the parameter square (:func:`sym_net`).  Rational nets match
when their Euclidean points match and their weights are proportional.  Edges
and corners are matched the same way in :mod:`igavox.voxelize.intersect.edges`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ... import linalg

__all__ = ["FaceClasses", "face_classes", "sym_net", "sym_uv_inverse", "sym_det"]


def sym_net(x: np.ndarray, k: int) -> np.ndarray:
    """Symmetry ``k`` (0..7) of nets ``(..., A, B, C)``.

    Transpose (bit 2), then flip ``s`` (bit 0) and ``t`` (bit 1).

    If ``net_g = sym_net(net_f, k)`` then ``S_g(s, t) = S_f(m_k(s, t))`` where
    ``m_k`` flips ``s -> 1 - s`` (bit 0), ``t -> 1 - t`` (bit 1), then swaps the
    two (bit 2).
    """
    if k & 4:
        x = np.swapaxes(x, -3, -2)
    if k & 1:
        x = x[..., ::-1, :, :]
    if k & 2:
        x = x[..., :, ::-1, :]
    return x


def sym_uv_inverse(uv: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Parameters on face ``g`` of the points ``uv`` (``(H, 2)``) of its class representative."""
    k = np.asarray(k)
    a = np.where((k & 4)[:, None] > 0, uv[:, ::-1], uv)
    s = np.where(k & 1, 1.0 - a[:, 0], a[:, 0])
    t = np.where(k & 2, 1.0 - a[:, 1], a[:, 1])
    return np.stack([s, t], axis=1)


def sym_det(k: np.ndarray) -> np.ndarray:
    """Orientation (+1 / -1) of the parameter map of symmetry ``k``."""
    k = np.asarray(k)
    return 1.0 - 2.0 * (((k & 1) + ((k >> 1) & 1) + ((k >> 2) & 1)) % 2)


def _components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Smallest member of the connected component of every node (``(n,)`` int64).

    Label propagation with hooking and pointer jumping: every label is a member
    of its node's component and only decreases, and a component's smallest
    member keeps its own label, so the fixed point labels each component by it.
    The labels' own nodes are lowered too (hooking: a tree's root joins the
    other tree), so a long chain takes a few dozen rounds, not one per link.
    """
    lab = np.arange(n, dtype=np.int64)
    if len(pairs) == 0:
        return lab
    a, b = pairs[:, 0], pairs[:, 1]
    while True:
        la, lb = lab[a], lab[b]
        low = np.minimum(la, lb)
        new = lab.copy()
        for x in (a, b, la, lb):
            np.minimum.at(new, x, low)
        while True:   # jump to the label's label until every chain is one step
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, lab):
            return lab
        lab = new


#: the sweep's direction: no axis, no lattice diagonal (1, sqrt 2, sqrt 3 are
#: rationally independent), so distinct points of a grid project apart
_SWEEP = np.array([1.0, np.sqrt(2.0), np.sqrt(3.0)]) / np.sqrt(6.0)


def _pairs(keys: np.ndarray, r: float) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, of rows of ``keys`` (``(n, 3)``) within distance ``r``.

    ``(M, 2)`` int64 in lexicographic order, the pairs of
    ``scipy.spatial.cKDTree.query_pairs``.  Points within ``r`` project within
    ``r`` onto a unit direction, so a sweep over the sorted projections finds
    every candidate; the distances then decide.  ``r`` is a rounding tolerance,
    so a window holds only the coincident points and an occasional near miss.
    """
    keys = np.asarray(keys, np.float64).reshape(-1, 3)
    z = linalg.matvec(keys, _SWEEP)
    order = np.flatnonzero(np.isfinite(z))        # a NaN point is near nothing
    order = order[np.argsort(z[order], kind="stable")]
    zs = z[order]
    n = len(order)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    # the projection's rounding scales with the coordinates, not with the projection
    # (a model far from the origin, across the sweep's direction, projects near 0)
    slack = r * (1 + 1e-9) + 8 * np.finfo(float).eps * float(
        linalg.matvec(np.abs(keys[order]), np.abs(_SWEEP)).max())
    count = np.searchsorted(zs, zs + slack, side="right") - np.arange(n) - 1
    first = np.repeat(np.arange(n), count)
    second = first + 1 + np.arange(len(first)) - np.repeat(np.cumsum(count) - count, count)
    i, j = order[first], order[second]
    d = keys[i] - keys[j]
    near = np.einsum("ij,ij->i", d, d) <= r * r
    out = np.sort(np.stack([i[near], j[near]], axis=1), axis=1)
    return out[np.lexsort((out[:, 1], out[:, 0]))].astype(np.int64)


def _weights_normalized(H: np.ndarray) -> np.ndarray:
    w = H[..., 3]
    return w / w.reshape(len(w), -1).max(axis=1).reshape((-1,) + (1,) * (w.ndim - 1))


@dataclass(frozen=True, eq=False)
class FaceClasses:
    """Faces that are the same geometric face (global face ids).

    Attributes
    ----------
    rep : (F,) int64
        Smallest face id of the face's class (itself when unshared).
    sym : (F,) int64
        ``net_g = sym_net(net_rep, sym[g])``.
    collapsed : (F,) bool
        The net does not depend on one parameter (the face is a curve or a
        point); such faces are never matched.
    size : (F,) int64
        Number of faces in the class.
    """

    rep: np.ndarray
    sym: np.ndarray
    collapsed: np.ndarray
    size: np.ndarray


@njit(parallel=True, cache=True)
def _collapsed_kernel(P, H, tol, out):
    F, A, B = P.shape[0], P.shape[1], P.shape[2]
    for f in prange(F):
        wmax = 0.0
        for i in range(A):
            for j in range(B):
                wmax = max(wmax, H[f, i, j, 3])
        sep = True
        ds = 0.0
        dt = 0.0
        for i in range(A):
            for j in range(B):
                w = H[f, i, j, 3] * H[f, 0, 0, 3] - H[f, i, 0, 3] * H[f, 0, j, 3]
                if abs(w) > 1e-12 * wmax * wmax:
                    sep = False
                for c in range(3):
                    ds = max(ds, abs(P[f, i, j, c] - P[f, 0, j, c]))
                    dt = max(dt, abs(P[f, i, j, c] - P[f, i, 0, c]))
        out[f] = sep and (ds <= tol or dt <= tol)


def _collapsed(P: np.ndarray, H: np.ndarray, tol: float) -> np.ndarray:
    """Faces whose net does not depend on one parameter (points equal along it,
    weights separable): a curve or a point.  ``(F,)`` bool."""
    out = np.empty(len(P), bool)
    _collapsed_kernel(P, H, tol, out)
    return out


def _sym_errors(Pf, Wf, Pg, Wg):
    """``(n, 8)`` max point / weight mismatch of ``g`` against the 8 symmetries of ``f``."""
    err = np.full((len(Pf), 8), np.inf)
    werr = np.full((len(Pf), 8), np.inf)
    for k in range(8):
        T = sym_net(Pf, k)
        if T.shape[1:3] != Pg.shape[1:3]:
            continue
        err[:, k] = np.abs(T - Pg).reshape(len(T), -1).max(1)
        werr[:, k] = np.abs(sym_net(Wf[..., None], k)[..., 0] - Wg).reshape(len(T), -1).max(1)
    return err, werr


def _verify_faces(fc: FaceClasses, P_blocks, collapsed, blk, loc, vtol) -> bool:
    if len(fc.rep) != len(collapsed) or not np.array_equal(fc.collapsed, collapsed):
        return False
    members = np.flatnonzero(fc.rep != np.arange(len(fc.rep)))
    r = fc.rep[members]
    key = (blk[r] * 64 + blk[members]) * 8 + fc.sym[members]
    for kk in np.unique(key).tolist():
        sel = np.flatnonzero(key == kk)
        a, b, k = kk // 512, (kk // 8) % 64, kk % 8
        T = sym_net(P_blocks[a][loc[r[sel]]], k)
        G = P_blocks[b][loc[members[sel]]]
        if T.shape != G.shape or np.abs(T - G).max() > vtol:
            return False
    return True


def face_classes(P_blocks, H_blocks, offsets, tol: float,
                 cached: FaceClasses | None = None) -> FaceClasses:
    """Match faces shared by several patches.

    Parameters
    ----------
    P_blocks : list of (F_k, A, B, 3) float64
        Euclidean face nets per face block.
    H_blocks : list of (F_k, A, B, 4) float64
        Homogeneous face nets (for the weights).
    offsets : (n_blocks + 1,) int64
        Global face id of each block's first face.
    tol : float
        Absolute matching tolerance.
    cached : FaceClasses, optional
        Classes of an earlier frame, reused when the same faces are collapsed
        and every face still matches its representative within ``1000 tol``
        (new coincidences are then not looked for).

    Returns
    -------
    FaceClasses
    """
    nF = int(offsets[-1])
    collapsed = np.concatenate([_collapsed(P, H, tol) for P, H in zip(P_blocks, H_blocks)]
                               or [np.zeros(0, bool)])
    blk = np.repeat(np.arange(len(P_blocks)), np.diff(offsets))
    loc = np.arange(nF) - offsets[blk]
    if cached is not None and len(P_blocks) < 64 and _verify_faces(
            cached, P_blocks, collapsed, blk, loc, 1e3 * tol):
        return cached
    W_blocks = [_weights_normalized(H) for H in H_blocks]
    keys = np.concatenate([P.reshape(len(P), -1, 3).mean(1) for P in P_blocks]
                          or [np.zeros((0, 3))])
    cand = np.flatnonzero(~collapsed)
    pairs = cand[_pairs(keys[cand], 2.0 * tol)]
    good = np.zeros(len(pairs), bool)
    if len(pairs):
        bf, bg = blk[pairs[:, 0]], blk[pairs[:, 1]]
        for a, b in set(zip(bf.tolist(), bg.tolist())):
            sel = np.flatnonzero((bf == a) & (bg == b))
            lf, lg = loc[pairs[sel, 0]], loc[pairs[sel, 1]]
            err, werr = _sym_errors(P_blocks[a][lf], W_blocks[a][lf], P_blocks[b][lg],
                                    W_blocks[b][lg])
            ok = (err <= tol) & (werr <= 1e-12)
            good[sel] = ok.any(1)
    rep = _components(nF, pairs[good])
    sym = np.zeros(nF, np.int64)
    members = np.flatnonzero(rep != np.arange(nF))
    if len(members):
        r = rep[members]
        br, bm = blk[r], blk[members]
        for a, b in set(zip(br.tolist(), bm.tolist())):
            sel = np.flatnonzero((br == a) & (bm == b))
            err, werr = _sym_errors(P_blocks[a][loc[r[sel]]], W_blocks[a][loc[r[sel]]],
                                    P_blocks[b][loc[members[sel]]],
                                    W_blocks[b][loc[members[sel]]])
            sym[members[sel]] = np.argmin(err + werr, axis=1)
    size = np.bincount(rep, minlength=nF)[rep]
    return FaceClasses(rep=rep, sym=sym, collapsed=collapsed, size=size)
