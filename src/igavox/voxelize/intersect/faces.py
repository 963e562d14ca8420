"""Ray/face crossings of one frame (paper Section 3): ``newton`` or ``watertight``.

:func:`find_crossings` is the one entry point.  Both methods share the same
preparation (face nets in ray coordinates, faces shared by two patches found
once by :func:`igavox.voxelize.intersect.topology.face_classes` and intersected once,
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

import math
import time
import weakref

import numpy as np
from numba import njit, prange

from ... import linalg
from ...errors import IgavoxError
from .crossings import FLAG_DUPLICATE, Crossings
from . import newton as _nw
from . import chord_bounds as _bd
from . import tessellate as _ts
from . import watertight as _wt
from .order import order_crossings, slots
from .edges import edge_table
from .topology import face_classes

__all__ = ["find_crossings", "watertight_mesh", "METHODS", "DEFAULT_METHOD", "CHORD_FRACTION"]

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
                   max_iter: int = 20, raster=None) -> Crossings:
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
    raster : object, optional
        ``watertight``: where the rasterization runs, an object with the
        ``raster_count`` and ``raster_fill`` of :mod:`igavox.voxelize.intersect.watertight`'s
        signatures (the CUDA backend's); default those CPU kernels.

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
    cache = _cache_for(mesh)
    classes = face_classes(prep["P"], prep["H"], prep["offsets"], prep["match_tol"],
                           cached=cache.get("faces"))
    if classes is not cache.get("faces"):
        cache.clear()
        cache["faces"] = classes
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
        hits = _run_watertight(prep, classes, orientation, eps, stats, cache,
                               _wt if raster is None else raster)
    t2 = time.perf_counter()
    rows = _expand(hits, prep, classes, orientation)
    eps_tie = 1e-6 * grid.spacing
    ptr, order, dropped, bad = order_crossings(rows, grid.n_rays, method == "watertight",
                                               eps_tie)
    t3 = time.perf_counter()
    stats.update(crossings=int(len(order)), repaired_pairs=int(dropped) // 2,
                 unpaired_groups=int(bad),
                 seconds={"prepare": t1 - t0, "intersect": t2 - t1, "order": t3 - t2})
    return Crossings(ray_ptr=ptr, t=rows["t"][order], patch=rows["patch"][order],
                     entering=rows["ent"][order], face=rows["face"][order],
                     uv=rows["uv"][order], flags=rows["flag"][order], stats=stats)


# ------------------------------------------------------------------ preparation
#: Per mesh: the face classes and edge structure of the last frame (index
#: tables only, re-verified against every new frame).
_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _cache_for(mesh) -> dict:
    try:
        return _CACHE.setdefault(mesh, {})
    except TypeError:   # not weak-referenceable: no cache
        return {}


def _prepare(mesh, frame, grid):
    """Face nets in ray coordinates ``(w p, w q, w z, w)`` and global face tables."""
    ax = grid.axis
    a, b = grid.cross_axes
    perm = [a, b, ax, 3]
    H, P = [], []
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for fb, Hf in zip(mesh.face_blocks, frame.faces):
        Hf = np.ascontiguousarray(Hf, dtype=np.float64)
        h = np.empty(Hf.shape)
        p = np.empty(Hf.shape[:-1] + (3,))
        _ray_nets(Hf, np.asarray(perm, np.int64), h, p, lo, hi)
        H.append(h)
        P.append(p)
    offsets = mesh.face_offsets
    if offsets[-1] == 0:
        return None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise IgavoxError("face control points are not finite")
    size = float(linalg.norm(hi - lo)) or 1.0
    h = float(grid.spacing)
    oa, ob = float(grid.origin[a]), float(grid.origin[b])
    lim = 2.0 ** 30 / _wt.FIX
    if max(abs(lo[0] - oa), abs(hi[0] - oa), abs(lo[1] - ob), abs(hi[1] - ob)) / h > lim:
        raise IgavoxError("the model extends more than 4 million voxels beyond the grid")
    # the sign of the permutation (a, b, ax) of the world axes: ray coordinates of
    # odd permutations are left-handed, which flips which side a face enters
    parity = 1.0 if (a, b, ax) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    return dict(H=H, P=P, offsets=offsets, size=size, match_tol=_MATCH_RTOL * size,
                oa=oa, ob=ob, h=h, na=int(grid.shape[a]), nb=int(grid.shape[b]),
                parity=parity, blocks=mesh.face_blocks)


@njit(cache=True)
def _ray_nets(Hf, perm, H, P, lo, hi):
    """Permute nets to ray coordinates, Euclidean points, running box ``lo, hi``."""
    F, A, B = Hf.shape[0], Hf.shape[1], Hf.shape[2]
    for f in range(F):
        for i in range(A):
            for j in range(B):
                w = Hf[f, i, j, 3]
                H[f, i, j, 3] = w
                for c in range(3):
                    v = Hf[f, i, j, perm[c]]
                    H[f, i, j, c] = v
                    x = v / w
                    P[f, i, j, c] = x
                    lo[c] = min(lo[c], x)
                    hi[c] = max(hi[c], x)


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
        keep = slots(off[:-1], n_found)
        out.append(dict(ray=o_ray[keep], t=o_t[keep], ttri=o_t[keep], uv=o_uv[keep],
                        ent=o_ent[keep], flag=np.zeros(len(keep), np.uint8),
                        face=np.repeat(g0 + local, n_found)))
    names = ("box_pairs", "seeded_pairs", "seeds", "newton_iterations", "reinits",
             "converged", "failed", "duplicate_roots")
    stats.update({n: int(v) for n, v in zip(names, counters)})
    return out


# ------------------------------------------------------------------- watertight
def _tessellate(prep, classes, cache, all_faces=False):
    """Certified tessellation of every unique, non-collapsed face that may be hit
    (every one with ``all_faces``).

    Returns
    -------
    blocks : list of dict
        Per face block with faces: ``k`` (block), ``local`` (faces), ``tptr,
        TRI, VX, VY, VZ, VS, VT`` (see :func:`tessellate.face_build`),
        ``bound`` (certified chordal bound per face).
    info : dict
        Counters.
    """
    tol = CHORD_FRACTION * prep["h"]
    oa, ob, h, na, nb = prep["oa"], prep["ob"], prep["h"], prep["na"], prep["nb"]
    sel = []
    for k, H in enumerate(prep["H"]):
        gid = prep["offsets"][k] + np.arange(len(H))
        sel.append(np.flatnonzero((classes.rep[gid] == gid)
                                  & ~classes.collapsed[gid]).astype(np.int64))
    # only faces whose box holds a ray centre are tessellated ...
    active, rows = [], []
    base = 0
    for P, local in zip(prep["P"], sel):
        hit = np.empty(len(local), bool)
        _face_has_rays(P, local, oa, ob, h, na, nb, h / 64.0, hit)
        hit |= all_faces
        active.append(hit)
        rows.append(base + np.flatnonzero(hit))
        base += len(local)
    # ... but the edge table's (cached) structure covers every face to tessellate
    et, cache["edges"] = edge_table(prep["H"], sel, active, prep["match_tol"],
                                    cache.get("edges"))
    active = [local[a] for local, a in zip(sel, active)]
    nseg, eptr, EX, EY, EZ = _edge_vertices(et, tol, oa, ob, h)
    blocks = []
    for k, (H, local, r) in enumerate(zip(prep["H"], active, rows)):
        n = len(local)
        if not n:
            continue
        fe = np.ascontiguousarray(et.face_edge[r])
        fr = np.ascontiguousarray(et.face_rev[r])
        Ns, Nt, nv, nt = (np.empty(n, np.int64) for _ in range(4))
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
        blocks.append(dict(k=k, local=local, tptr=tptr, TRI=TRI, VX=VX, VY=VY, VZ=VZ, VS=VS,
                           VT=VT, bound=bound))
    info = dict(edges=int(len(et.start)), corners=int(len(et.corners)),
                tessellated_faces=int(sum(len(a) for a in active)),
                triangles=int(sum(len(b["TRI"]) for b in blocks)),
                vertices=int(sum(len(b["VX"]) for b in blocks)),
                chord_bound_voxels=max((float(b["bound"].max()) for b in blocks),
                                       default=0.0) / h,
                uncertified_faces=int(sum(int(np.sum(b["bound"] > tol)) for b in blocks)))
    return blocks, info


def _run_watertight(prep, classes, orientation, eps, stats, cache, raster):
    oa, ob, h, na, nb = prep["oa"], prep["ob"], prep["h"], prep["na"], prep["nb"]
    blocks, info = _tessellate(prep, classes, cache)
    out = []
    counters = np.zeros(_wt.W_COUNTERS, np.int64)
    for b in blocks:
        k, local, tptr = b["k"], b["local"], b["tptr"]
        n = len(local)
        cnt = np.empty(n, np.int64)
        raster.raster_count(tptr, b["TRI"], b["VX"], b["VY"], na, nb, cnt)
        off = np.r_[0, np.cumsum(cnt)].astype(np.int64)
        C = int(off[-1])
        o_ray, o_t, o_tt = np.empty(C, np.int64), np.empty(C), np.empty(C)
        o_uv, o_ent, o_flag = np.empty((C, 2)), np.empty(C, bool), np.empty(C, np.uint8)
        ctr = np.zeros((n, _wt.W_COUNTERS), np.int64)
        raster.raster_fill(prep["H"][k], local, tptr, b["TRI"], b["VX"], b["VY"], b["VZ"],
                        b["VS"], b["VT"], off[:-1], _factor(prep, k, local, orientation),
                        oa, ob, h, na, nb, eps, _REFINE_ITER, o_ray, o_t, o_tt, o_uv, o_ent,
                        o_flag, ctr)
        counters += ctr.sum(0)
        out.append(dict(ray=o_ray, t=o_t, ttri=o_tt, uv=o_uv, ent=o_ent, flag=o_flag,
                        face=np.repeat(prep["offsets"][k] + local, cnt)))
    stats.update(info, hits=int(counters[0]), surface_evaluations=int(counters[1]),
                 unconverged=int(counters[2]))
    return out


def watertight_mesh(mesh, frame, grid, *, all_faces: bool = True):
    """The watertight method's tessellation of one frame (for inspection and tests).

    ``find_crossings`` skips faces whose box holds no ray centre; with
    ``all_faces`` (the default here) every unique, non-collapsed face is
    tessellated.

    Parameters
    ----------
    mesh : BezierMesh
    frame : BezierFrame
    grid : VoxelGrid

    Returns
    -------
    blocks : list of dict
        Per face block: ``faces`` (global face ids of the tessellated faces),
        ``tptr (n + 1,)``, ``TRI (T, 3)``, ``VX, VY (V,) int64`` (fixed-point
        cross coordinates, ``FIX`` units per voxel from the grid origin),
        ``VZ (V,)`` (depth), ``VS, VT (V,)`` (face parameters), ``bound (n,)``.
    classes : FaceClasses
    """
    prep = _prepare(mesh, frame, grid)
    if prep is None:
        return [], None
    classes = face_classes(prep["P"], prep["H"], prep["offsets"], prep["match_tol"])
    blocks, _ = _tessellate(prep, classes, {}, all_faces)
    for b in blocks:
        b["faces"] = prep["offsets"][b.pop("k")] + b.pop("local")
    return blocks, classes


def _edge_vertices(et, tol, oa, ob, h):
    """Vertices of the used edge classes: counts from each edge alone, positions
    from its canonical polygon, end points from the corner table."""
    used = np.flatnonzero(et.used)
    nseg = np.ones(len(et.start), np.int64)
    _bd.curve_counts(et.canon, et.length, used, tol, _NMAX_EDGE, nseg)
    nvtx = np.where(et.used, nseg + 1, 0)
    eptr = np.r_[0, np.cumsum(nvtx)].astype(np.int64)
    EX = np.empty(eptr[-1], np.int64)
    EY = np.empty(eptr[-1], np.int64)
    EZ = np.empty(eptr[-1])
    _ts.edge_points(et.canon, et.length, used, eptr, oa, ob, h, EX, EY, EZ)
    c = et.corners
    for pos, cls in ((eptr[:-1][used], et.start[used]), (eptr[1:][used] - 1, et.end[used])):
        EX[pos] = np.floor((c[cls, 0] - oa) / h * _wt.FIX + 0.5).astype(np.int64)
        EY[pos] = np.floor((c[cls, 1] - ob) / h * _wt.FIX + 0.5).astype(np.int64)
        EZ[pos] = c[cls, 2]
    return nseg, eptr, EX, EY, EZ


@njit(parallel=True, cache=True)
def _face_has_rays(P, faces, oa, ob, h, na, nb, margin, out):
    """Whether the box of each face's control net (dilated by ``margin``) holds a ray centre."""
    for x in prange(faces.shape[0]):
        f = faces[x]
        p0 = p1 = P[f, 0, 0, 0]
        q0 = q1 = P[f, 0, 0, 1]
        for i in range(P.shape[1]):
            for j in range(P.shape[2]):
                p0 = min(p0, P[f, i, j, 0])
                p1 = max(p1, P[f, i, j, 0])
                q0 = min(q0, P[f, i, j, 1])
                q1 = max(q1, P[f, i, j, 1])
        ia0 = max(math.ceil((p0 - margin - oa) / h - 0.5), 0)
        ia1 = min(math.floor((p1 + margin - oa) / h - 0.5), na - 1)
        ib0 = max(math.ceil((q0 - margin - ob) / h - 0.5), 0)
        ib1 = min(math.floor((q1 + margin - ob) / h - 0.5), nb - 1)
        out[x] = ia0 <= ia1 and ib0 <= ib1


# ------------------------------------------------------------ shared faces, order
def _expand(hits, prep, classes, orientation):
    """Report every hit of a class representative for every face of its class."""
    empty = dict(ray=np.zeros(0, np.int64), t=np.zeros(0), ttri=np.zeros(0),
                 uv=np.zeros((0, 2)), ent=np.zeros(0, bool), flag=np.zeros(0, np.uint8),
                 face=np.zeros(0, np.int64))
    cat = {key: np.concatenate([h[key] for h in hits] + [v]) for key, v in empty.items()}
    nF = len(classes.rep)
    order = np.argsort(classes.rep, kind="stable")
    start = np.searchsorted(classes.rep[order], np.arange(nF)).astype(np.int64)
    rep = cat["face"].astype(np.int64)
    size = np.asarray(classes.size, np.int64)
    offs = np.r_[0, np.cumsum(size[rep])].astype(np.int64)
    sign = np.concatenate([fb.sign for fb in prep["blocks"]])
    patch = np.concatenate([fb.patch for fb in prep["blocks"]]).astype(np.int32)
    fac = (sign * orientation[patch]).astype(np.float64)
    n = int(offs[-1])
    out = dict(ray=np.empty(n, np.int64), t=np.empty(n), ttri=np.empty(n),
               uv=np.empty((n, 2)), ent=np.empty(n, bool), flag=np.empty(n, np.uint8),
               face=np.empty(n, np.int64), patch=np.empty(n, np.int32))
    _expand_rows(rep, offs, start, order.astype(np.int64),
                 np.asarray(classes.sym, np.int64), fac, patch, size, cat["ray"], cat["t"],
                 cat["ttri"], np.ascontiguousarray(cat["uv"]), cat["ent"], cat["flag"],
                 out["ray"], out["t"], out["ttri"], out["uv"], out["ent"], out["flag"],
                 out["face"], out["patch"])
    return out


@njit(parallel=True, cache=True)
def _expand_rows(rep, offs, start, order, sym, fac, patch, size, ray, t, ttri, uv, ent, flag,
                 o_ray, o_t, o_ttri, o_uv, o_ent, o_flag, o_face, o_patch):
    """One pass of :func:`_expand` (the twin of ``topology.sym_uv_inverse``/``sym_det``)."""
    for i in prange(rep.shape[0]):
        f = rep[i]
        n = size[f]
        for j in range(n):
            o = offs[i] + j
            g = order[start[f] + j]
            k = sym[g]
            det = 1.0 - 2.0 * (((k & 1) + ((k >> 1) & 1) + ((k >> 2) & 1)) % 2)
            flip = fac[g] * det * fac[f] < 0.0
            a0, a1 = uv[i, 0], uv[i, 1]
            if k & 4:
                a0, a1 = a1, a0
            o_uv[o, 0] = 1.0 - a0 if k & 1 else a0
            o_uv[o, 1] = 1.0 - a1 if k & 2 else a1
            o_ent[o] = ent[i] != flip
            o_flag[o] = flag[i] | (FLAG_DUPLICATE if n > 1 else 0)
            o_ray[o] = ray[i]
            o_t[o] = t[i]
            o_ttri[o] = ttri[i]
            o_face[o] = g
            o_patch[o] = patch[g]
