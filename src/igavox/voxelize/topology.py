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
from numba import njit, prange

__all__ = ["FaceClasses", "EdgeTable", "face_classes", "edge_table", "sym_net",
           "sym_uv_inverse", "sym_det"]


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


@dataclass(frozen=True, eq=False)
class EdgeTable:
    """One entry per geometric edge of the tessellated faces (this frame's values).

    Rows of classes not used by a face tessellated this frame are not filled.

    Attributes
    ----------
    canon : (E, Lmax, 4) float64
        Canonical homogeneous control polygons (the first ``length[e]`` rows).
    length : (E,) int64
        Control points of each edge.
    used : (E,) bool
        Edges of the faces tessellated this frame.
    start, end : (E,) int64
        Corner classes at the canonical start / end.
    collapsed : (E,) bool
        The edge is one point (its corner); valid where ``used``.
    face_edge : (n, 4) int64
        Edge class of each side of each face (``t = 0``, ``s = 1``, ``t = 1``,
        ``s = 0``).
    face_rev : (n, 4) bool
        Side's increasing parameter runs against the canonical direction.
    corners : (C, 3) float64
        Canonical position of each corner class (ray coordinates), valid for
        the corners of the faces tessellated this frame.
    """

    canon: np.ndarray
    length: np.ndarray
    used: np.ndarray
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


def _corner_points(H_list) -> np.ndarray:
    ch = np.concatenate([np.stack([H[:, 0, 0], H[:, -1, 0], H[:, 0, -1], H[:, -1, -1]], 1)
                         for H in H_list] or [np.zeros((0, 4, 4))]).reshape(-1, 4)
    return ch[:, :3] / ch[:, 3:4]


def _instances(H_list) -> dict:
    """Edge instances grouped by polygon length: ``L -> (n_L, L, 4)``, in instance-id order.

    Instance ``4 x + side`` is side ``side`` of face ``x``.
    """
    polys, ids = {}, {}
    base = 0
    for H in H_list:
        m = len(H)
        for side, poly in enumerate(_side_polys(H)):
            polys.setdefault(poly.shape[1], []).append(poly)
            ids.setdefault(poly.shape[1], []).append(4 * (base + np.arange(m)) + side)
        base += m
    out = {}
    for L in polys:
        i = np.concatenate(ids[L])
        o = np.argsort(i, kind="stable")
        out[L] = (np.concatenate(polys[L])[o], i[o])
    return out


def _edge_structure(H_list, tol: float, cx: np.ndarray, inst: dict) -> dict:
    """Corner and edge classes (index tables only; see :func:`edge_table`).

    ``cclass[4 x + c]`` is the class of corner ``c`` (00, 10, 01, 11) of face
    ``x``, ``cfirst`` the first corner instance of each class; edge instance
    ``4 x + side`` belongs to class ``face_edge[x, side]``.
    """
    n = sum(len(H) for H in H_list)
    uniq, inv = np.unique(cx, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    urep = _components(len(uniq), _pairs(uniq, tol))
    _, cclass = np.unique(urep[inv], return_inverse=True)
    cclass = cclass.reshape(-1)
    cfirst = np.full(cclass.max() + 1 if len(cclass) else 0, len(cx), np.int64)
    np.minimum.at(cfirst, cclass, np.arange(len(cx)))
    face_edge = np.zeros(4 * n, np.int64)
    face_rev = np.zeros(4 * n, bool)
    groups, starts, ends = {}, [], []
    n_cls = 0
    for L in sorted(inst):
        Hp, ids = inst[L]
        x, side = ids // 4, ids % 4
        corner_of = np.array(_SIDE_CORNERS)
        c0 = cclass[4 * x + corner_of[side, 0]]
        c1 = cclass[4 * x + corner_of[side, 1]]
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
        reps, cid = np.unique(_components(len(Hp), pr), return_inverse=True)
        cid = cid.reshape(-1)
        # canonical direction of each class from its representative
        rs, re_ = c0[reps], c1[reps]
        Xr = X[reps]
        forward = np.where(rs != re_, rs < re_, _lex_le(Xr, Xr[:, ::-1]))
        cs = np.where(forward, rs, re_)
        ce = np.where(forward, re_, rs)
        Xc = np.where(forward[:, None, None], Xr, Xr[:, ::-1])[cid]
        ef = np.abs(X - Xc).reshape(len(X), -1).max(1)
        eb = np.abs(X[:, ::-1] - Xc).reshape(len(X), -1).max(1)
        face_edge[ids] = n_cls + cid
        face_rev[ids] = np.where(cs[cid] != ce[cid], c0 != cs[cid], eb < ef)
        groups[L] = dict(reps=reps, forward=forward, cid=cid, ids=n_cls + np.arange(len(reps)),
                         inst_ids=ids)
        starts.append(cs)
        ends.append(ce)
        n_cls += len(reps)
    return dict(n=n, cclass=cclass, cfirst=cfirst, groups=groups,
                face_edge=face_edge.reshape(n, 4), face_rev=face_rev.reshape(n, 4),
                start=np.concatenate(starts) if starts else np.zeros(0, np.int64),
                end=np.concatenate(ends) if ends else np.zeros(0, np.int64))


@njit(cache=True)
def _side_ij(side, k, A, B):
    """Net index of the ``k``-th point (increasing parameter) of a face side."""
    if side == 0:
        return k, 0
    if side == 1:
        return A - 1, k
    if side == 2:
        return k, B - 1
    return 0, k


@njit(cache=True)
def _corner_ij(c, A, B):
    return (A - 1) * (c & 1), (B - 1) * (c >> 1)


@njit(cache=True)
def _fill_canon(H, cls, loc, side, fwd, length, canon):
    """Canonical polygons of the classes ``cls`` whose representative is in this block."""
    A, B = H.shape[1], H.shape[2]
    for q in range(cls.shape[0]):
        e = cls[q]
        L = length[e]
        for k in range(L):
            i, j = _side_ij(side[q], k if fwd[e] else L - 1 - k, A, B)
            for c in range(4):
                canon[e, k, c] = H[loc[q], i, j, c]


@njit(cache=True)
def _check_sides(H, loc, xs, inst_class, inst_rev, length, canon):
    """Largest distance of the active faces' sides from their classes' polygons."""
    A, B = H.shape[1], H.shape[2]
    err = 0.0
    for q in range(loc.shape[0]):
        for side in range(4):
            inst = 4 * xs[q] + side
            e = inst_class[inst]
            L = length[e]
            for k in range(L):
                i, j = _side_ij(side, L - 1 - k if inst_rev[inst] else k, A, B)
                w = H[loc[q], i, j, 3]
                for c in range(3):
                    err = max(err, abs(H[loc[q], i, j, c] / w - canon[e, k, c] / canon[e, k, 3]))
    return err


@njit(cache=True)
def _fill_corners(H, cc, loc, corner, corners):
    A, B = H.shape[1], H.shape[2]
    for q in range(cc.shape[0]):
        i, j = _corner_ij(corner[q], A, B)
        for c in range(3):
            corners[cc[q], c] = H[loc[q], i, j, c] / H[loc[q], i, j, 3]


@njit(cache=True)
def _check_corners(H, loc, xs, cclass, corners):
    A, B = H.shape[1], H.shape[2]
    err = 0.0
    for q in range(loc.shape[0]):
        for corner in range(4):
            i, j = _corner_ij(corner, A, B)
            cc = cclass[4 * xs[q] + corner]
            for c in range(3):
                err = max(err, abs(H[loc[q], i, j, c] / H[loc[q], i, j, 3] - corners[cc, c]))
    return err


@njit(cache=True)
def _collapsed_edges(canon, length, used, start, end, corners, tol, out):
    for q in range(used.shape[0]):
        e = used[q]
        ok = start[e] == end[e]
        for k in range(length[e]):
            for c in range(3):
                if abs(canon[e, k, c] / canon[e, k, 3] - corners[start[e], c]) > tol:
                    ok = False
        out[e] = ok


def _flat_structure(st: dict, sel) -> dict:
    """Per-class and per-face arrays for the per-frame kernels."""
    E = len(st["start"])
    rep_inst = np.zeros(E, np.int64)
    fwd = np.zeros(E, bool)
    length = np.zeros(E, np.int64)
    for L, g in st["groups"].items():
        rep_inst[g["ids"]] = g["inst_ids"][g["reps"]]
        fwd[g["ids"]] = g["forward"]
        length[g["ids"]] = L
    x_blk = np.concatenate([np.full(len(s), k) for k, s in enumerate(sel)] or [np.zeros(0)])
    x_loc = np.concatenate(list(sel) or [np.zeros(0, np.int64)])
    st.update(rep_inst=rep_inst, fwd=fwd, length=length, x_blk=x_blk.astype(np.int64),
              x_loc=x_loc.astype(np.int64), sel=[np.array(s) for s in sel],
              inst_class=st["face_edge"].reshape(-1), inst_rev=st["face_rev"].reshape(-1),
              Lmax=int(length.max(initial=1)))
    return st


def _edge_values(st: dict, H_blocks, active, tol: float, vtol: float):
    """This frame's canonical polygons and corners of the active faces' edges;
    ``None`` when ``st`` no longer fits the geometry."""
    E = len(st["start"])
    bases = np.cumsum([0] + [len(s) for s in st["sel"]])
    xs = [bases[k] + np.flatnonzero(a) for k, a in enumerate(active)]
    xa = np.concatenate(xs) if xs else np.zeros(0, np.int64)
    inst = (4 * xa[:, None] + np.arange(4)).reshape(-1)
    used = np.zeros(E, bool)
    used[st["inst_class"][inst]] = True
    used_idx = np.flatnonzero(used)
    ucc = np.zeros(len(st["cfirst"]), bool)
    ucc[st["cclass"][inst]] = True
    used_cc = np.flatnonzero(ucc)
    canon = np.empty((E, st["Lmax"], 4))
    corners = np.empty((len(st["cfirst"]), 3))
    rep = st["rep_inst"][used_idx]
    cf = st["cfirst"][used_cc]
    err = 0.0
    for k, H in enumerate(H_blocks):
        m = st["x_blk"][rep // 4] == k
        _fill_canon(H, used_idx[m], st["x_loc"][rep[m] // 4], rep[m] % 4, st["fwd"],
                    st["length"], canon)
        m = st["x_blk"][cf // 4] == k
        _fill_corners(H, used_cc[m], st["x_loc"][cf[m] // 4], cf[m] % 4, corners)
    for k, H in enumerate(H_blocks):
        loc = st["sel"][k][active[k]]
        err = max(err, _check_sides(H, loc, xs[k], st["inst_class"], st["inst_rev"],
                                    st["length"], canon),
                  _check_corners(H, loc, xs[k], st["cclass"], corners))
    if err > vtol:
        return None
    collapsed = np.zeros(E, bool)
    _collapsed_edges(canon, st["length"], used_idx, st["start"], st["end"], corners, tol,
                     collapsed)
    return EdgeTable(canon=canon, length=st["length"], used=used, start=st["start"],
                     end=st["end"], collapsed=collapsed, face_edge=st["face_edge"],
                     face_rev=st["face_rev"], corners=corners)


def edge_table(H_blocks, sel, active, tol: float, structure: dict | None = None):
    """Edge and corner classes of the faces to tessellate.

    Parameters
    ----------
    H_blocks : list of (F_k, A_k, B_k, 4) float64
        Homogeneous face nets (ray coordinates) per face block.
    sel : list of (n_k,) int64
        Faces of each block that may be tessellated (unique, not collapsed);
        their concatenation defines the face index ``x`` of the outputs, and
        the classes are computed over all of them.
    active : list of (n_k,) bool
        Faces tessellated this frame: only their edges and corners are filled
        in and checked against the cached structure.
    tol : float
        Absolute matching tolerance.
    structure : dict, optional
        The index tables returned by an earlier call for the same faces (an
        earlier frame): reused when every active edge and corner still matches
        its class within ``1000 tol``, recomputed otherwise.

    Returns
    -------
    table : EdgeTable
    structure : dict
        Index tables to pass to the next frame's call.
    """
    if structure is not None and len(structure["sel"]) == len(sel) and all(
            np.array_equal(a, b) for a, b in zip(structure["sel"], sel)):
        table = _edge_values(structure, H_blocks, active, tol, 1e3 * tol)
        if table is not None:
            return table, structure
    H_list = [H[s] for H, s in zip(H_blocks, sel)]
    structure = _flat_structure(
        _edge_structure(H_list, tol, _corner_points(H_list), _instances(H_list)), sel)
    return _edge_values(structure, H_blocks, active, tol, np.inf), structure
