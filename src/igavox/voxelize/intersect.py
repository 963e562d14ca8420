"""Ray/face crossings of one frame (paper Section 3): ``newton`` or ``watertight``.

:func:`find_crossings` is the one entry point.  Both methods share the same
preparation (face nets in ray coordinates, faces shared by two patches found
once by :func:`igavox.voxelize.topology.face_classes` and intersected once,
their crossings reported for both patches with ``FLAG_DUPLICATE``) and the
same output order (per ray by ``t``, exits before entries on ties).

* ``newton`` is the paper's method: dilated face boxes, control-mesh and edge
  triangles (Eq. 2) for culling and seeds, Newton on ``S(u, v) - R(t)``
  (Eqs. 3-4) with seeded random re-initialisation, roots deduplicated per ray
  and face.  Fast, not guaranteed: rays through shared edges and vertices can
  be hit twice or not at all.
* ``watertight`` tessellates every unique face with a certified chordal error
  of at most a quarter voxel (shared edges get bit-identical vertices),
  rasterizes the projected triangles with fixed-point edge functions and a
  top-left rule, and refines each hit on the true face (2x2 Newton).  Per
  patch and ray, the crossings alternate by construction; a last pass orders
  them by the triangle depths (which a closed polyhedron orders consistently)
  and drops pairs whose refined depths collapse or invert (grazing hits).
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit, prange

from ..errors import IgavoxError
from .crossings import FLAG_DUPLICATE, Crossings
from . import newton as _nw
from . import tessellate as _ts
from . import watertight as _wt
from .topology import edge_table, face_classes, sym_det, sym_uv_inverse

__all__ = ["find_crossings", "METHODS", "DEFAULT_METHOD", "CHORD_FRACTION"]

METHODS = ("watertight", "newton")
#: Default method (watertight: at least as fast as newton in ``benchmarks/intersect.py``).
DEFAULT_METHOD = "watertight"
#: Certified chordal error of the watertight tessellation, in voxels.
CHORD_FRACTION = 0.25
_MATCH_RTOL = 1e-12
_NMAX_FACE = 512
_NMAX_EDGE = 1024
_REFINE_ITER = 8


def find_crossings(mesh, frame, grid, *, method: str = DEFAULT_METHOD, orientation,
                   tolerance: float = 1e-6, seed: int = 0, max_reinit: int = 8,
                   max_iter: int = 20) -> Crossings:
    """Crossings of every ray of ``grid`` with the boundary faces of one frame.

    Parameters
    ----------
    mesh : BezierMesh
    frame : BezierFrame
        From ``mesh.extract(points)``; only ``frame.faces`` is used.
    grid : VoxelGrid
    method : {"watertight", "newton"}
    orientation : (n_patches,) array_like
        +1 for right-handed patches, -1 for left-handed ones; a crossing enters
        a patch where ``orientation * sign * (x_s x x_t)`` points against the ray.
    tolerance : float
        Newton tolerance on the distance between the surface and the ray,
        relative to the diagonal of the frame's bounding box.
    seed : int
        Seed of the ``newton`` re-initialisations (hashed per ray and face).
    max_reinit, max_iter : int
        ``newton``: re-initialisations and iterations per seed.

    Returns
    -------
    Crossings
        ``stats`` holds the method's counters and stage timings (seconds).
    """
    if method not in METHODS:
        raise IgavoxError(f"intersection method must be one of {', '.join(METHODS)}, "
                          f"not {method!r}")
    if not tolerance > 0:
        raise IgavoxError(f"tolerance must be positive, not {tolerance!r}")
    orientation = np.asarray(orientation, dtype=np.float64).reshape(-1)
    n_patches = int(max((int(fb.patch.max()) + 1 for fb in mesh.face_blocks
                         if fb.n_faces), default=0))
    if len(orientation) < n_patches or not np.all(np.abs(orientation) == 1):
        raise IgavoxError("orientation must hold +1 or -1 for every patch")
    t0 = time.perf_counter()
    prep = _prepare(mesh, frame, grid)
    if prep is None:
        from .crossings import empty_crossings
        return empty_crossings(grid.n_rays)
    classes = face_classes(prep["P"], prep["H"], prep["offsets"], prep["match_tol"])
    t1 = time.perf_counter()
    stats = {"method": method, "faces": int(prep["offsets"][-1]),
             "unique_faces": int(np.sum(classes.rep == np.arange(len(classes.rep)))),
             "shared_faces": int(np.sum(classes.size > 1)),
             "collapsed_faces": int(classes.collapsed.sum()),
             "model_size": prep["size"]}
    eps = float(tolerance) * prep["size"]
    if method == "newton":
        hits = _run_newton(prep, classes, orientation, eps, int(seed), int(max_reinit),
                           int(max_iter), stats)
    else:
        hits = _run_watertight(prep, classes, orientation, eps, stats)
    t2 = time.perf_counter()
    rows = _expand(hits, prep, classes, orientation)
    eps_tie = 1e-6 * grid.spacing
    ptr, order, dropped, bad = _order(rows, grid.n_rays, method == "watertight", eps_tie)
    t3 = time.perf_counter()
    stats.update(crossings=int(len(order)), repaired_pairs=int(dropped) // 2,
                 unpaired_groups=int(bad),
                 seconds={"prepare": t1 - t0, "intersect": t2 - t1, "order": t3 - t2})
    return Crossings(ray_ptr=ptr, t=rows["t"][order], patch=rows["patch"][order],
                     entering=rows["ent"][order], face=rows["face"][order],
                     uv=rows["uv"][order], flags=rows["flag"][order], stats=stats)


# ------------------------------------------------------------------ preparation
def _prepare(mesh, frame, grid):
    """Face nets in ray coordinates ``(w p, w q, w z, w)`` and global face tables."""
    ax = grid.axis
    a, b = grid.cross_axes
    perm = [a, b, ax, 3]
    H, P = [], []
    for fb, Hf in zip(mesh.face_blocks, frame.faces):
        h = np.ascontiguousarray(np.asarray(Hf, dtype=np.float64)[..., perm])
        H.append(h)
        P.append(np.ascontiguousarray(h[..., :3] / h[..., 3:4]))
    offsets = mesh.face_offsets
    if offsets[-1] == 0:
        return None
    lo = np.min([p.reshape(-1, 3).min(0) for p in P if len(p)], axis=0)
    hi = np.max([p.reshape(-1, 3).max(0) for p in P if len(p)], axis=0)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise IgavoxError("face control points are not finite")
    size = float(np.linalg.norm(hi - lo)) or 1.0
    h = float(grid.spacing)
    oa, ob = float(grid.origin[a]), float(grid.origin[b])
    lim = 2.0 ** 30 / _wt.FIX
    if max(abs(lo[0] - oa), abs(hi[0] - oa), abs(lo[1] - ob), abs(hi[1] - ob)) / h > lim:
        raise IgavoxError("the model extends more than 4 million voxels beyond the grid")
    parity = -1.0 if ax == 1 else 1.0
    return dict(H=H, P=P, offsets=offsets, size=size, match_tol=_MATCH_RTOL * size,
                oa=oa, ob=ob, h=h, na=int(grid.shape[a]), nb=int(grid.shape[b]),
                parity=parity, blocks=mesh.face_blocks)


def _factor(prep, k, local, orientation):
    fb = prep["blocks"][k]
    return fb.sign[local] * orientation[fb.patch[local]] * prep["parity"]


# ----------------------------------------------------------------------- newton
def _run_newton(prep, classes, orientation, eps, seed, max_reinit, max_iter, stats):
    out = []
    counters = np.zeros(_nw.N_COUNTERS, np.int64)
    dil = max(eps, 1e-9 * prep["size"])
    for k, (H, P) in enumerate(zip(prep["H"], prep["P"])):
        g0 = prep["offsets"][k]
        gid = g0 + np.arange(len(H))
        local = np.flatnonzero(classes.rep[gid] == gid).astype(np.int64)
        if not len(local):
            continue
        cnt = np.zeros(len(local), np.int64)
        _nw.newton_count(P, local, prep["oa"], prep["ob"], prep["h"], prep["na"],
                         prep["nb"], dil, cnt)
        off = np.r_[0, np.cumsum(cnt)].astype(np.int64)
        C = int(off[-1])
        o_ray = np.empty(C, np.int64)
        o_t = np.empty(C)
        o_uv = np.empty((C, 2))
        o_ent = np.empty(C, bool)
        n_found = np.zeros(len(local), np.int64)
        ctr = np.zeros((len(local), _nw.N_COUNTERS), np.int64)
        _nw.newton_fill(H, P, local, g0 + local, off[:-1], _factor(prep, k, local, orientation),
                        prep["oa"], prep["ob"], prep["h"], prep["na"], prep["nb"], dil, eps,
                        seed, max_reinit, max_iter, o_ray, o_t, o_uv, o_ent, n_found, ctr)
        counters += ctr.sum(0)
        keep = _slots(off[:-1], n_found)
        out.append(dict(ray=o_ray[keep], t=o_t[keep], ttri=o_t[keep], uv=o_uv[keep],
                        ent=o_ent[keep], flag=np.zeros(len(keep), np.uint8),
                        face=np.repeat(g0 + local, n_found)))
    names = ("box_pairs", "seeded_pairs", "seeds", "newton_iterations", "reinits",
             "converged", "failed", "duplicate_roots")
    stats.update({n: int(v) for n, v in zip(names, counters)})
    return out


def _slots(starts, n):
    """Indices ``starts[i] .. starts[i] + n[i] - 1`` for every ``i``, concatenated."""
    n = np.asarray(n, np.int64)
    return np.repeat(np.asarray(starts, np.int64) - (np.cumsum(n) - n), n) + np.arange(n.sum())


# ------------------------------------------------------------------- watertight
def _run_watertight(prep, classes, orientation, eps, stats):
    tol = CHORD_FRACTION * prep["h"]
    oa, ob, h, na, nb = prep["oa"], prep["ob"], prep["h"], prep["na"], prep["nb"]
    sel = []
    for k, H in enumerate(prep["H"]):
        gid = prep["offsets"][k] + np.arange(len(H))
        sel.append(np.flatnonzero((classes.rep[gid] == gid)
                                  & ~classes.collapsed[gid]).astype(np.int64))
    et = edge_table([H[s] for H, s in zip(prep["H"], sel)], prep["match_tol"])
    # edge vertices: counts from each edge alone, positions from its canonical polygon
    n_cls = len(et.start)
    nseg = np.ones(n_cls, np.int64)
    for L, polys in et.polys.items():
        cnt = np.empty(len(polys), np.int64)
        _ts.curve_counts(polys, tol, _NMAX_EDGE, cnt)
        nseg[et.ids[L]] = cnt
    eptr = np.r_[0, np.cumsum(nseg + 1)].astype(np.int64)
    EX = np.empty(eptr[-1], np.int64)
    EY = np.empty(eptr[-1], np.int64)
    EZ = np.empty(eptr[-1])
    for L, polys in et.polys.items():
        ids = et.ids[L]
        sub = np.r_[0, np.cumsum(nseg[ids] + 1)].astype(np.int64)
        vx = np.empty(sub[-1], np.int64)
        vy = np.empty(sub[-1], np.int64)
        vz = np.empty(sub[-1])
        _ts.edge_points(polys, sub, oa, ob, h, vx, vy, vz)
        dst = _slots(eptr[ids], nseg[ids] + 1)
        EX[dst], EY[dst], EZ[dst] = vx, vy, vz
    cfx = np.floor((et.corners[:, 0] - oa) / h * _wt.FIX + 0.5).astype(np.int64)
    cfy = np.floor((et.corners[:, 1] - ob) / h * _wt.FIX + 0.5).astype(np.int64)
    for pos, cls in ((eptr[:-1], et.start), (eptr[1:] - 1, et.end)):
        EX[pos], EY[pos], EZ[pos] = cfx[cls], cfy[cls], et.corners[cls, 2]
    out = []
    counters = np.zeros(_wt.W_COUNTERS, np.int64)
    n_tri = n_vert = 0
    worst = 0.0
    base = 0
    for k, (H, local) in enumerate(zip(prep["H"], sel)):
        n = len(local)
        if not n:
            continue
        fe = np.ascontiguousarray(et.face_edge[base:base + n])
        fr = np.ascontiguousarray(et.face_rev[base:base + n])
        base += n
        Ns = np.empty(n, np.int64)
        Nt = np.empty(n, np.int64)
        nv = np.empty(n, np.int64)
        nt = np.empty(n, np.int64)
        bound = np.empty(n)
        ecnt = np.empty((n, 4), np.int64)
        _ts.face_plan(H, local, np.where(et.collapsed[fe], -1, nseg[fe]), tol, _NMAX_FACE,
                      Ns, Nt, ecnt, nv, nt, bound)
        vptr = np.r_[0, np.cumsum(nv)].astype(np.int64)
        tptr = np.r_[0, np.cumsum(nt)].astype(np.int64)
        V, T = int(vptr[-1]), int(tptr[-1])
        VX, VY = np.empty(V, np.int64), np.empty(V, np.int64)
        VZ, VS, VT = np.empty(V), np.empty(V), np.empty(V)
        TRI = np.empty((T, 3), np.int64)
        _ts.face_build(H, local, Ns, Nt, ecnt, vptr, tptr, EX, EY, EZ, eptr, fe, fr, oa, ob,
                       h, VX, VY, VZ, VS, VT, TRI)
        cnt = np.empty(n, np.int64)
        _wt.raster_count(tptr, TRI, VX, VY, na, nb, cnt)
        off = np.r_[0, np.cumsum(cnt)].astype(np.int64)
        C = int(off[-1])
        o_ray, o_t, o_tt = np.empty(C, np.int64), np.empty(C), np.empty(C)
        o_uv, o_ent, o_flag = np.empty((C, 2)), np.empty(C, bool), np.empty(C, np.uint8)
        ctr = np.zeros((n, _wt.W_COUNTERS), np.int64)
        _wt.raster_fill(H, local, tptr, TRI, VX, VY, VZ, VS, VT, off[:-1],
                        _factor(prep, k, local, orientation), oa, ob, h, na, nb, eps,
                        _REFINE_ITER, o_ray, o_t, o_tt, o_uv, o_ent, o_flag, ctr)
        counters += ctr.sum(0)
        n_tri += T
        n_vert += V
        worst = max(worst, float(bound.max()))
        out.append(dict(ray=o_ray, t=o_t, ttri=o_tt, uv=o_uv, ent=o_ent, flag=o_flag,
                        face=np.repeat(prep["offsets"][k] + local, cnt)))
    stats.update(edges=int(n_cls), corners=int(len(et.corners)), triangles=int(n_tri),
                 vertices=int(n_vert), hits=int(counters[0]),
                 surface_evaluations=int(counters[1]), unconverged=int(counters[2]),
                 chord_bound_voxels=worst / prep["h"],
                 uncertified_faces=int(worst > tol))
    return out


# ------------------------------------------------------------ shared faces, order
def _expand(hits, prep, classes, orientation):
    """Report every hit of a class representative for every face of its class."""
    cat = {key: np.concatenate([h[key] for h in hits]) if hits else None
           for key in ("ray", "t", "ttri", "uv", "ent", "flag", "face")}
    if not hits:
        cat = dict(ray=np.zeros(0, np.int64), t=np.zeros(0), ttri=np.zeros(0),
                   uv=np.zeros((0, 2)), ent=np.zeros(0, bool), flag=np.zeros(0, np.uint8),
                   face=np.zeros(0, np.int64))
    nF = len(classes.rep)
    order = np.argsort(classes.rep, kind="stable")
    start = np.searchsorted(classes.rep[order], np.arange(nF))
    rep = cat["face"]
    size = classes.size[rep]
    src = np.repeat(np.arange(len(rep)), size)
    within = np.arange(len(src)) - np.repeat(np.cumsum(size) - size, size)
    member = order[start[rep][src] + within]
    sign = np.concatenate([fb.sign for fb in prep["blocks"]])
    patch = np.concatenate([fb.patch for fb in prep["blocks"]]).astype(np.int32)
    fac = sign * orientation[patch]
    k = classes.sym[member]
    flip = fac[member] * sym_det(k) * fac[rep[src]] < 0
    uv = sym_uv_inverse(cat["uv"][src], k)
    flag = cat["flag"][src] | np.where(size[src] > 1, FLAG_DUPLICATE, 0).astype(np.uint8)
    return dict(ray=cat["ray"][src], t=cat["t"][src], ttri=cat["ttri"][src], uv=uv,
                ent=cat["ent"][src] ^ flip, flag=flag, face=member.astype(np.int64),
                patch=patch[member])


def _order(rows, n_rays, repair, eps_tie):
    ptr, perm = _bucket(rows["ray"], n_rays)
    nk = np.zeros(n_rays, np.int64)
    info = np.zeros((n_rays, 2), np.int64)
    _order_rays(ptr, perm, rows["t"], rows["ttri"], rows["patch"], rows["ent"], repair,
                eps_tie, nk, info)
    out_ptr = np.r_[0, np.cumsum(nk)].astype(np.int64)
    keep = _slots(ptr[:-1], nk)
    return out_ptr, perm[keep], info[:, 0].sum(), info[:, 1].sum()


@njit(cache=True)
def _bucket(ray, n_rays):
    """Counting sort by ray (stable): ``ptr (n_rays + 1,)``, ``perm (H,)``."""
    ptr = np.zeros(n_rays + 1, np.int64)
    for r in ray:
        ptr[r + 1] += 1
    for r in range(n_rays):
        ptr[r + 1] += ptr[r]
    pos = ptr[:-1].copy()
    perm = np.empty(len(ray), np.int64)
    for i in range(len(ray)):
        perm[pos[ray[i]]] = i
        pos[ray[i]] += 1
    return ptr, perm


@njit(cache=True)
def _isort(idx, n, major, minor, k2):
    """Insertion sort of ``idx[:n]`` by ``(major, minor, k2)`` (all arrays indexed by value)."""
    for i in range(1, n):
        v = idx[i]
        j = i - 1
        while j >= 0:
            u = idx[j]
            if major[u] < major[v] or (major[u] == major[v] and (
                    minor[u] < minor[v] or (minor[u] == minor[v] and k2[u] <= k2[v]))):
                break
            idx[j + 1] = u
            j -= 1
        idx[j + 1] = v


@njit(parallel=True, cache=True)
def _order_rays(ptr, perm, t, ttri, patch, ent, repair, eps_tie, nk, info):
    """Per ray: (watertight) parity repair per patch, then sort by ``(t, exits first)``.

    Kept crossings of ray ``r`` end up first in ``perm[ptr[r]:ptr[r+1]]``,
    ``nk[r]`` of them; ``info[r]`` counts dropped crossings and patch groups
    left unpaired.
    """
    n_rays = ptr.shape[0] - 1
    for r in prange(n_rays):
        a = ptr[r]
        n = ptr[r + 1] - a
        if n == 0:
            continue
        idx = perm[a:a + n]
        keep = np.ones(n, np.bool_)
        if repair:
            _isort(idx, n, patch, ttri, ent)
            g0 = 0
            while g0 < n:
                g1 = g0
                while g1 < n and patch[idx[g1]] == patch[idx[g0]]:
                    g1 += 1
                ok = _alternate(idx, g0, g1, ttri, ent, eps_tie)
                if ok:
                    info[r, 0] += _merge(idx, g0, g1, t, keep)
                else:
                    info[r, 1] += 1
                g0 = g1
        m = 0
        for i in range(n):
            if keep[i]:
                idx[m], idx[i] = idx[i], idx[m]
                m += 1
        _isort_t(idx, m, t, ent)
        nk[r] = m


@njit(cache=True)
def _isort_t(idx, n, t, ent):
    for i in range(1, n):
        v = idx[i]
        j = i - 1
        while j >= 0:
            u = idx[j]
            if t[u] < t[v] or (t[u] == t[v] and (not ent[u] or ent[v])):
                break
            idx[j + 1] = u
            j -= 1
        idx[j + 1] = v


@njit(cache=True)
def _alternate(idx, g0, g1, ttri, ent, eps_tie):
    """Reorder near-ties of one patch's crossings (by triangle depth) so that they alternate."""
    expect = True
    for k in range(g0, g1):
        if ent[idx[k]] != expect:
            found = -1
            for j in range(k + 1, g1):
                if ttri[idx[j]] - ttri[idx[k]] > eps_tie:
                    break
                if ent[idx[j]] == expect:
                    found = j
                    break
            if found < 0:
                return False
            v = idx[found]
            for j in range(found, k, -1):
                idx[j] = idx[j - 1]
            idx[k] = v
        expect = not expect
    return expect


@njit(cache=True)
def _merge(idx, g0, g1, t, keep):
    """Union of one patch's intervals on the refined depths; returns crossings dropped.

    ``keep`` is indexed by position in ``idx`` (relative to the ray start).
    """
    n_int = (g1 - g0) // 2
    order = np.empty(n_int, np.int64)
    m = 0
    dropped = 0
    for q in range(n_int):
        i_in = g0 + 2 * q
        if t[idx[i_in + 1]] <= t[idx[i_in]]:
            keep[i_in] = False
            keep[i_in + 1] = False
            dropped += 2
        else:
            order[m] = i_in
            m += 1
    # insertion sort of the surviving intervals by entry depth
    for i in range(1, m):
        v = order[i]
        j = i - 1
        while j >= 0 and t[idx[order[j]]] > t[idx[v]]:
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = v
    if m == 0:
        return dropped
    cur = order[0]
    cur_out = cur + 1
    for q in range(1, m):
        nx = order[q]
        if t[idx[nx]] < t[idx[cur_out]]:
            keep[nx] = False
            dropped += 1
            if t[idx[nx + 1]] > t[idx[cur_out]]:
                keep[cur_out] = False
                cur_out = nx + 1
            else:
                keep[nx + 1] = False
            dropped += 1
        else:
            cur = nx
            cur_out = nx + 1
    return dropped
