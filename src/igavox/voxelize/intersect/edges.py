"""Shared edges and corners of the faces the watertight method tessellates.

Every geometric edge gets one entry (matched within ``1e-12`` of the model
size, up to reversal: extraction does not make shared control points
bit-identical), a canonical direction from its corner classes and one
canonical control polygon; every corner one position.  Faces copy their edge
vertices from this table, so neighbouring faces share bit-identical boundary
vertices.  The index tables are built once per mesh (k-d tree on polygon
centroids) and re-checked on every frame against that frame's geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .topology import _components, _pairs

__all__ = ["EdgeTable", "edge_table"]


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
