"""Shared faces, edges and corners of one frame's boundary Bézier faces.

The watertight intersection needs every geometric entity that several faces
share to be *one* entity: a face shared by two patches is tessellated once, an
edge shared by two faces gets one set of vertices, a corner one position.
Extraction does not make shared control points bit-identical (different rows
of the extraction operators round differently), so entities are matched
geometrically, within ``1e-12`` of the model size, with a k-d tree on
invariant keys (centroids) and a full comparison of the candidates.

Faces are compared up to the 8 symmetries of the parameter square
(:func:`sym_net`); edges up to reversal.  Rational nets match when their
Euclidean points match and their weights are proportional.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["FaceClasses", "EdgeTable", "face_classes", "edge_table", "sym_net",
           "sym_uv_inverse", "sym_det"]


def sym_net(x: np.ndarray, k: int) -> np.ndarray:
    """Symmetry ``k`` (0..7) of nets ``(..., A, B, C)``: transpose (bit 2), then flip s (bit 0), t (bit 1).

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
    """Smallest member of the connected component of every node (``(n,)`` int64)."""
    if len(pairs) == 0:
        return np.arange(n, dtype=np.int64)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    rep = np.full(lab.max() + 1, n, np.int64)
    np.minimum.at(rep, lab, np.arange(n, dtype=np.int64))
    return rep[lab]


def _pairs(keys: np.ndarray, r: float) -> np.ndarray:
    if len(keys) < 2:
        return np.zeros((0, 2), np.int64)
    return cKDTree(keys).query_pairs(r, output_type="ndarray").astype(np.int64)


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


def _collapsed(P: np.ndarray, W: np.ndarray, tol: float) -> np.ndarray:
    sep = np.abs(W * W[:, :1, :1] - W[:, :, :1] * W[:, :1, :]).reshape(len(W), -1).max(1)
    sep = sep <= 1e-12
    ds = np.abs(P - P[:, :1]).reshape(len(P), -1).max(1)
    dt = np.abs(P - P[:, :, :1]).reshape(len(P), -1).max(1)
    return sep & ((ds <= tol) | (dt <= tol))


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


def face_classes(P_blocks, H_blocks, offsets, tol: float) -> FaceClasses:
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

    Returns
    -------
    FaceClasses
    """
    nF = int(offsets[-1])
    W_blocks = [_weights_normalized(H) for H in H_blocks]
    collapsed = np.concatenate([_collapsed(P, W, tol) for P, W in zip(P_blocks, W_blocks)]
                               or [np.zeros(0, bool)])
    blk = np.repeat(np.arange(len(P_blocks)), np.diff(offsets))
    loc = np.arange(nF) - offsets[blk]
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


@dataclass(frozen=True, eq=False)
class EdgeTable:
    """One entry per geometric edge of the tessellated faces.

    Attributes
    ----------
    polys : dict of L -> (E_L, L, 4) float64
        Canonical homogeneous control polygons, grouped by length.
    ids : dict of L -> (E_L,) int64
        Global edge class id of each polygon.
    start, end : (E,) int64
        Corner classes at the canonical start / end.
    collapsed : (E,) bool
        The edge is one point (its corner).
    face_edge : (n, 4) int64
        Edge class of each side of each face (``t = 0``, ``s = 1``, ``t = 1``,
        ``s = 0``).
    face_rev : (n, 4) bool
        Side's increasing parameter runs against the canonical direction.
    corners : (C, 3) float64
        Canonical position of each corner class (ray coordinates).
    """

    polys: dict
    ids: dict
    start: np.ndarray
    end: np.ndarray
    collapsed: np.ndarray
    face_edge: np.ndarray
    face_rev: np.ndarray
    corners: np.ndarray


def _lex_le(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise lexicographic ``a <= b`` of ``(n, ...)`` arrays."""
    d = (a - b).reshape(len(a), -1)
    nz = d != 0
    first = np.argmax(nz, axis=1)
    return ~nz.any(1) | (d[np.arange(len(d)), first] < 0)


_SIDE_CORNERS = ((0, 1), (1, 3), (2, 3), (0, 2))   # corners 00, 10, 01, 11


def _side_polys(H: np.ndarray) -> list:
    """The four boundary polygons of nets ``(n, A, B, 4)`` in increasing parameter."""
    return [H[:, :, 0], H[:, -1, :], H[:, :, -1], H[:, 0, :]]


def edge_table(H_list, tol: float) -> EdgeTable:
    """Edge and corner classes of the faces to tessellate.

    Parameters
    ----------
    H_list : list of (n_k, A_k, B_k, 4) float64
        Homogeneous nets (ray coordinates) of the faces, in tessellation order
        (their concatenation defines the face index ``x`` of the outputs).
    tol : float
        Absolute matching tolerance.

    Returns
    -------
    EdgeTable
    """
    n = sum(len(H) for H in H_list)
    # corners: 00, 10, 01, 11 per face
    ch = np.concatenate([np.stack([H[:, 0, 0], H[:, -1, 0], H[:, 0, -1], H[:, -1, -1]], 1)
                         for H in H_list] or [np.zeros((0, 4, 4))]).reshape(-1, 4)
    cx = ch[:, :3] / ch[:, 3:4]
    uniq, inv = np.unique(cx, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    urep = _components(len(uniq), _pairs(uniq, tol))
    cclass = urep[inv]                      # class id = representative unique point
    _, cclass = np.unique(cclass, return_inverse=True)
    cclass = cclass.reshape(-1)
    cfirst = np.full(cclass.max() + 1 if len(cclass) else 0, len(cx), np.int64)
    np.minimum.at(cfirst, cclass, np.arange(len(cx)))
    corners = cx[cfirst]
    # edge instances, grouped by polygon length
    inst_poly, inst_c0, inst_c1, inst_id = {}, {}, {}, {}
    base = 0
    for H in H_list:
        m = len(H)
        for side, poly in enumerate(_side_polys(H)):
            L = poly.shape[1]
            a, b = _SIDE_CORNERS[side]
            ids = 4 * (base + np.arange(m)) + side
            inst_poly.setdefault(L, []).append(poly)
            inst_c0.setdefault(L, []).append(cclass[4 * (base + np.arange(m)) + a])
            inst_c1.setdefault(L, []).append(cclass[4 * (base + np.arange(m)) + b])
            inst_id.setdefault(L, []).append(ids)
        base += m
    face_edge = np.zeros(4 * n, np.int64)
    face_rev = np.zeros(4 * n, bool)
    polys, cls_ids, starts, ends, coll = {}, {}, [], [], []
    n_cls = 0
    for L in sorted(inst_poly):
        Hp = np.concatenate(inst_poly[L])
        c0 = np.concatenate(inst_c0[L])
        c1 = np.concatenate(inst_c1[L])
        ids = np.concatenate(inst_id[L])
        o = np.argsort(ids, kind="stable")
        Hp, c0, c1, ids = Hp[o], c0[o], c1[o], ids[o]
        X = Hp[..., :3] / Hp[..., 3:4]
        Wn = Hp[..., 3] / Hp[..., 3].max(axis=1, keepdims=True)
        pr = _pairs(X.mean(1), 2.0 * tol)
        if len(pr):
            a, b = pr[:, 0], pr[:, 1]
            fwd = ((np.abs(X[a] - X[b]).reshape(len(a), -1).max(1) <= tol)
                   & (np.abs(Wn[a] - Wn[b]).max(1) <= 1e-12))
            bwd = ((np.abs(X[a] - X[b][:, ::-1]).reshape(len(a), -1).max(1) <= tol)
                   & (np.abs(Wn[a] - Wn[b][:, ::-1]).max(1) <= 1e-12))
            pr = pr[fwd | bwd]
        rep = _components(len(Hp), pr)
        reps, cid = np.unique(rep, return_inverse=True)
        cid = cid.reshape(-1)
        # canonical direction of each class from its representative
        rs, re_ = c0[reps], c1[reps]
        Xr = X[reps]
        forward = np.where(rs != re_, rs < re_, _lex_le(Xr, Xr[:, ::-1]))
        canon = np.where(forward[:, None, None], Hp[reps], Hp[reps][:, ::-1])
        cs = np.where(forward, rs, re_)
        ce = np.where(forward, re_, rs)
        # orientation of every instance against its class
        Xc = canon[..., :3] / canon[..., 3:4]
        Xc_i = Xc[cid]
        ef = np.abs(X - Xc_i).reshape(len(X), -1).max(1)
        eb = np.abs(X[:, ::-1] - Xc_i).reshape(len(X), -1).max(1)
        open_ = cs[cid] != ce[cid]
        rev = np.where(open_, c0 != cs[cid], eb < ef)
        face_edge[ids] = n_cls + cid
        face_rev[ids] = rev
        coll.append((cs == ce) & (np.abs(Xc - corners[cs][:, None]).reshape(len(cs), -1)
                                  .max(1, initial=0.0) <= tol))
        polys[L] = np.ascontiguousarray(canon)
        cls_ids[L] = n_cls + np.arange(len(reps))
        starts.append(cs)
        ends.append(ce)
        n_cls += len(reps)
    return EdgeTable(polys=polys, ids=cls_ids,
                     start=np.concatenate(starts) if starts else np.zeros(0, np.int64),
                     end=np.concatenate(ends) if ends else np.zeros(0, np.int64),
                     collapsed=np.concatenate(coll) if coll else np.zeros(0, bool),
                     face_edge=face_edge.reshape(n, 4), face_rev=face_rev.reshape(n, 4),
                     corners=corners)
