"""Accuracy of the voxelizer against independent references (strict version).

1. Classification against naive point inversion (``_naive.classify``) at voxel
   centres sampled at random *and* where mistakes happen (voxels next to the other
   class, voxels where the two intersection methods disagree).  Every misclassified
   centre must lie within the method's stated tolerance of a patch boundary:

   * ``1e-6`` of the model size (the crossing tolerance, relative to the diagonal of
     the frame's bounding box, as :func:`find_crossings` defines it) where the ray
     crosses the surface transversally;
   * a quarter voxel (the certified chordal bound ``CHORD_FRACTION``) near
     silhouettes.

   The distance is to the true nearest boundary point (``_naive.Boundary``: samples
   then projected Gauss-Newton on the smooth piece, exact to rounding), not to the
   nearest of a few samples.  Which centres count as near a silhouette is decided
   from the surface there (normals, curvature, folds): :func:`_near_silhouette`.
   The reference itself: a converged Newton root inside the domain proves "inside";
   centres the 3^3-seed :func:`classify` calls outside are searched again from a dense
   lattice (:func:`classify_dense`), because 3^3 seeds miss a third of a coil spring.
   ``newton`` may leave parity defects (streaks along a ray): centres on the rays
   with defects are counted and left out, nothing else (see :func:`_defect_rays`).

2. Voxel volume converges at first order to trustworthy reference volumes (G+Smo's,
   Zinc's, or exact quadrature for the demos): ``|V_h - V| <= 0.5 * area * h``.

Figures are printed (``pytest -s`` shows them).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from igavox.voxelize.intersect.faces import CHORD_FRACTION
from igavox.voxelize.voxelizer import Voxelizer
from igavox.voxelize.options import VoxelizeOptions

from _naive import Boundary, classify, classify_dense
from _refdata import gismo_volumes
from conftest import SHARED, shared_params, skip_without_shared

METHODS = ("watertight", "newton")


# ------------------------------------------------------------------------- models
def _gismo_rows():
    """(folder/file, patches, volume, folded patches) of every file G+Smo measured."""
    return [(r.name, r.patches, r.volume, r.folded) for r in gismo_volumes(SHARED)]


GISMO = _gismo_rows()
#: every file G+Smo reports unfolded (folded ones must be reported, not filled:
#: test_voxelize.test_folded_model_is_reported)
GISMO_UNFOLDED = [r[0] for r in GISMO if r[3] == 0]
GISMO_VOLUME = {r[0]: r[2] for r in GISMO}
ZINC_LV242 = 34205.854          # ../shared/data/opencmiss_examples/README.md
ZINC_CAP_PHASE1 = 146948.9      # ../shared/data/cap_sunnybrook_SCD0000101/README.md


@functools.lru_cache(maxsize=None)
def _model(key):
    if key.startswith("demo:"):
        from igavox.demos import build
        return build(key[5:])
    skip_without_shared()
    if key == "LV242":
        pytest.importorskip("cmlibs.zinc")
        from igavox.io import cmiss
        d = SHARED / "opencmiss_examples" / "LV242"
        return cmiss.read([str(d / "LV242.exnode"), str(d / "LV242.exelem")])
    if key == "CAP":
        pytest.importorskip("cmlibs.zinc")
        from igavox.demos import cap
        return cap.build(path=str(SHARED / "cap_sunnybrook_SCD0000101"))
    from igavox.io import gismo
    return gismo.read(str(SHARED / key))


@functools.lru_cache(maxsize=None)
def _boundary(key):
    return Boundary(_model(key), 0)


# resolution of the classification check (voxels along the longest side)
_RES = {"demo:heart": 32, "demo:aorta": 64, "LV242": 24, "CAP": 24}
_GISMO_RES = 16


@functools.lru_cache(maxsize=None)
def _voxelized(key, method):
    m = _model(key)
    vox = Voxelizer(m, VoxelizeOptions(resolution=_RES.get(key, _GISMO_RES), fields=(),
                                       intersect=method), frames=[0])
    return vox, vox.frame(0)


# ------------------------------------------------------------ defect rays (newton)
def _defect_rays(vox, fr):
    """Per-ray parity defect counts of this frame, ``(n_rays,)``.

    ``VoxelFrame.stats`` only counts the defects (``parity_defects``, ``defect_rays``);
    which rays have them comes from the library's own public pieces, run on the same
    input as :meth:`Voxelizer.frame`: :func:`find_crossings` (deterministic: the newton
    re-initialisations are hashed from the seed, not drawn per thread) and
    :func:`rays.infill.infill`, whose per-ray counters the frame sums.  The reproduction is
    checked: same labels bit for bit, same defect total.
    """
    from igavox.voxelize.rays.infill import infill
    from igavox.voxelize.intersect.faces import find_crossings
    o, g, m = vox.options, vox.grid, vox.model
    bez = vox.mesh.extract(m.control_points(0))
    cr = find_crossings(vox.mesh, bez, g, method=o.intersect,
                        orientation=vox.orientation(bez.faces), tolerance=o.tolerance,
                        seed=o.seed)
    Z, Y, X = g.array_shape
    strides = {0: 1, 1: X, 2: X * Y}
    a, b = g.cross_axes
    labels = np.zeros(Z * Y * X, vox.labels_dtype)
    H = cr.n_crossings
    counters = np.zeros((g.n_rays, 3), np.int64)
    infill(cr.ray_ptr, cr.t, cr.patch, cr.entering, g.shape[b], strides[a], strides[b],
           strides[g.axis], g.shape[g.axis], g.origin[g.axis], g.spacing, labels,
           np.empty(H, np.int64), np.empty(H, np.int64), np.empty(g.n_rays, np.int64),
           counters)
    assert np.array_equal(labels, fr.labels.reshape(-1)), "infill reproduction differs"
    assert int(counters[:, 0].sum()) == fr.stats["parity_defects"]
    return counters[:, 0]


def _ray_of(vox, flat):
    g = vox.grid
    Z, Y, X = g.array_shape
    iz, rem = np.divmod(flat, X * Y)
    iy, ix = np.divmod(rem, X)
    idx = np.stack([ix, iy, iz], axis=1)
    a, b = g.cross_axes
    return idx[:, a] * g.shape[b] + idx[:, b]


# ----------------------------------------------------------------------- sampling
def _neighbours_differ(inside):
    """Voxels with a 6-neighbour of the other class: (Z, Y, X) bool."""
    out = np.zeros_like(inside)
    for ax in range(3):
        d = inside != np.roll(inside, 1, axis=ax)
        sl = [slice(None)] * 3
        sl[ax] = 0
        d[tuple(sl)] = False  # no wrap-around
        out |= d
        out |= np.roll(d, -1, axis=ax) & ~_last(ax, inside.shape)
    return out


def _last(ax, shape):
    m = np.zeros(shape, bool)
    sl = [slice(None)] * 3
    sl[ax] = -1
    m[tuple(sl)] = True
    return m


def _sample(key, vox, labels, other, rng, *, n_random, n_boundary, n_disagree):
    """Voxel indices: random inside, random outside in the model's box, inside and
    outside voxels next to the other class, and voxels the two methods disagree on."""
    inside = labels > 0
    flat_in = inside.reshape(-1)
    bnd = _neighbours_differ(inside).reshape(-1)
    dis = np.flatnonzero(flat_in != (other.reshape(-1) > 0))
    B = _boundary(key)
    lo, hi = B.samples.reshape(-1, 3).min(0), B.samples.reshape(-1, 3).max(0)
    allxyz = vox.grid.voxel_centres(np.arange(flat_in.size))
    in_box = np.all((allxyz >= lo) & (allxyz <= hi), axis=1)

    def some(pool, n):
        return rng.choice(pool, size=min(n, len(pool)), replace=False) if len(pool) else pool

    picks = [some(np.flatnonzero(flat_in), n_random),
             some(np.flatnonzero(~flat_in & in_box), n_random),
             some(np.flatnonzero(flat_in & bnd), n_boundary),
             some(np.flatnonzero(~flat_in & bnd), n_boundary),
             some(dis, n_disagree)]
    return np.unique(np.concatenate(picks).astype(np.int64))


_TRUTH: dict = {}


def _truth(key, vox, flat):
    """Naive inside/outside at voxel centres (cached per model: both methods share a grid)."""
    cache = _TRUTH.setdefault(key, {})
    new = np.array([f for f in flat if f not in cache], np.int64)
    if len(new):
        xyz = vox.grid.voxel_centres(new)
        t = classify(_model(key), 0, xyz)
        # A converged root inside the parameter domain proves a centre inside; failing
        # to find one proves nothing: centres called outside are searched again from a
        # dense lattice of seeds (3^3 seeds miss half the inside of a coil spring).
        out = t == 0
        if out.any():
            t[out] = classify_dense(_model(key), 0, xyz[out])
            if (t[out] > 0).any():
                print(f"  [{key}] dense seeding found {int((t[out] > 0).sum())} of "
                      f"{int(out.sum())} centres inside that 3^3 seeds called outside")
        cache.update(zip(new.tolist(), t.tolist()))
    return np.array([cache[f] for f in flat], np.int64)


# ------------------------------------------------------------- silhouette criterion
def _near_silhouette(near, d, h):
    """Does the ray along unit ``d`` run within the chordal bound of a silhouette here?

    ``near``: the boundary pieces within ``distance + h/4`` of the centre, from
    :meth:`Boundary.nearest` (their nearest points, outward normals, curvatures).

    The watertight method sees the tessellation, not the surface, for rays within
    ``eps = CHORD_FRACTION * h`` of a silhouette (documented).  Two ways to be there:

    * smooth silhouette: on a piece with normal curvature at most ``kappa``, a ray at
      depth ``eps`` from the tangent line crosses it at ``|n.d| = sqrt(2 kappa eps -
      (kappa eps)^2) <= sqrt(2 kappa eps)`` (a chord of the osculating circle), and the
      nearest point of any centre on that ray between the crossings has a smaller
      ``|n.d|``, plus ``kappa * eps`` for the centre being up to ``eps`` off the ray's
      crossing.  Allowing ``kappa`` to double between the nearest point and the
      silhouette gives the threshold ``|n.d| < sqrt(4 kappa eps) + kappa eps``
      (``sqrt(kappa h) + kappa h / 4``).  On a flat piece this is 0: only a piece
      parallel to the ray (a silhouette everywhere) counts.
    * crease silhouette: pieces of one patch near the centre whose outward normals face
      the ray with opposite signs (a fold of that patch's closed surface at an edge or
      C0 knot line; pieces of different patches are not compared: at a shared face
      their outward normals are opposite by construction).  Caveat: a plate thinner
      than about half a voxel also looks like this (lenient there).

    A piece whose normal is undefined at the nearest point (collapsed side: apex,
    axis) counts as ``"singular"``, reported separately.
    Returns ``(kind, why)``: kind ``"transversal"``, ``"silhouette"`` or ``"singular"``;
    why: ``|n.d|`` of the piece that made it a smooth silhouette, or ``"fold"``.
    """
    eps = CHORD_FRACTION * h
    if not np.all(np.isfinite(near[0][4])):
        return "singular", None
    signs = {}
    for piece, patch, dist, point, n, kappa in near:
        if not np.all(np.isfinite(n)):
            continue
        c = float(n @ d)
        kap = kappa if np.isfinite(kappa) else np.inf
        if abs(c) < math.sqrt(4 * kap * eps) + kap * eps or abs(c) < 1e-9:
            return "silhouette", abs(c)
        signs.setdefault(patch, set()).add(c > 0)
    if any(len(s) > 1 for s in signs.values()):
        return "silhouette", "fold"
    return "transversal", None


# ------------------------------------------------------------- the reference itself
def test_nearest_boundary_point_is_exact():
    """Boundary.nearest against closed-form distances to a quarter cylinder shell."""
    from igavox.demos import build
    m = build("cylinder_shell")  # r in [0.5, 1], 0..90 degrees, z in [0, 1] at frame 0
    B = Boundary(m, 0)

    def exact(x):
        X, Y, Z = x
        rho, cz = math.hypot(X, Y), min(max(Z, 0.0), 1.0)
        cr = min(max(rho, 0.5), 1.0)
        return min(math.hypot(rho - 0.5, Z - cz), math.hypot(rho - 1.0, Z - cz),
                   math.hypot(Z, rho - cr), math.hypot(Z - 1.0, rho - cr),
                   math.sqrt(Y ** 2 + (X - min(max(X, 0.5), 1.0)) ** 2 + (Z - cz) ** 2),
                   math.sqrt(X ** 2 + (Y - min(max(Y, 0.5), 1.0)) ** 2 + (Z - cz) ** 2))
    rng = np.random.default_rng(0)
    for _ in range(25):
        rho, th, z = rng.uniform(0.3, 1.2), rng.uniform(0.05, 1.52), rng.uniform(-0.2, 1.2)
        x = np.array([rho * math.cos(th), rho * math.sin(th), z])
        assert abs(B.nearest(x)["distance"] - exact(x)) <= 1e-12
    # normals point outward, curvature is 1 / radius
    x = np.array([0.7 * math.cos(0.3), 0.7 * math.sin(0.3), 0.5])
    near = B.nearest(x, neighbourhood=0.05)["near"]
    assert len(near) == 2
    assert np.allclose(near[0][4], [-math.cos(0.3), -math.sin(0.3), 0], atol=1e-8)
    assert abs(near[0][5] - 2.0) < 1e-5 and abs(near[0][2] - 0.2) < 1e-14
    assert np.allclose(near[1][4], [0, -1, 0], atol=1e-8) and near[1][5] < 1e-5


@pytest.mark.parametrize("key", ["gismo/hist2014/cylinder.xml",       # left-handed
                                 "gismo/hist2014/camembert_u3p.xml",  # mixed hands
                                 "demo:heart"])
def test_reference_normals_point_outward(shared_data, key):
    """At centres just outside (inside) the model, x - p goes along (against) n."""
    vox, fr = _voxelized(key, "watertight")
    inside = fr.labels > 0
    bnd = np.flatnonzero(_neighbours_differ(inside).reshape(-1))
    pick = np.random.default_rng(3).choice(bnd, size=min(30, len(bnd)), replace=False)
    truth = _truth(key, vox, pick)
    B = _boundary(key)
    checked = 0
    for f, t in zip(pick, truth):
        x = vox.grid.voxel_centres(np.array([f]))[0]
        r = B.nearest(x)
        p, n = r["point"], r["near"][0][4]
        if r["distance"] < 1e-3 * vox.grid.spacing or not np.all(np.isfinite(n)):
            continue
        if len(r["near"]) > 1 and r["near"][1][2] - r["distance"] < 1e-9 * B.size:
            continue  # nearest point on an edge or a shared face: the normal is not unique
        c = float((x - p) @ n) / r["distance"]
        assert (c > 0.999) if t == 0 else (c < -0.999), (x, t, c)
        checked += 1
    assert checked >= 10


# ------------------------------------------------------------------ the naive check
def _check_classification(key, method, *, n_random=50, n_boundary=120, n_disagree=120,
                          seed=7):
    vox, fr = _voxelized(key, method)
    _, other = _voxelized(key, "newton" if method == "watertight" else "watertight")
    g = vox.grid
    h = g.spacing
    size = fr.stats["intersect"]["model_size"]  # the diagonal the crossing tolerance uses
    tol_t = 1e-6 * size + 1e-9 * size           # + accuracy of the nearest point
    d = np.zeros(3)
    d[g.axis] = 1.0
    rng = np.random.default_rng(seed)
    flat = _sample(key, vox, fr.labels, other.labels, rng, n_random=n_random,
                   n_boundary=n_boundary, n_disagree=n_disagree)
    truth = _truth(key, vox, flat)
    got = fr.labels.reshape(-1)[flat].astype(np.int64)
    bad = np.flatnonzero((truth > 0) != (got > 0))
    defects = None
    excluded = 0
    if method == "newton" and fr.stats["parity_defects"]:
        defects = _defect_rays(vox, fr)
        on_defect = defects[_ray_of(vox, flat[bad])] > 0
        excluded = int(on_defect.sum())
        bad = bad[~on_defect]
    B = _boundary(key)
    kinds = {"transversal": [], "silhouette": [], "singular": []}
    # centres excused as near a silhouette (farther than tol_t): |n.d| of the smooth
    # silhouette piece, or a fold
    cosines, folds = [], []
    failures = []
    for i in bad:
        x = vox.grid.voxel_centres(flat[i:i + 1])[0]
        r = B.nearest(x, neighbourhood=CHORD_FRACTION * h)
        kind, why = _near_silhouette(r["near"], d, h)
        dist = r["distance"]
        kinds[kind].append(dist)
        if kind == "silhouette" and dist > tol_t:
            (folds.append(1) if why == "fold" else cosines.append(why))
        # near silhouettes: the certified chordal bound h/4 (a centre between the
        # tessellation and the surface is at most that far from the surface), plus the
        # same slack as above (crossing tolerance, accuracy of the nearest point)
        tol = tol_t if kind == "transversal" else CHORD_FRACTION * h + tol_t
        if not dist <= tol:
            failures.append(f"{kind} centre {x.tolist()} truth {truth[i]} got {got[i]}: "
                            f"distance {dist:.3e} = {dist / h:.4f} voxel = {dist / size:.2e} "
                            f"size > tolerance {tol:.3e}")
    summary = (f"{key:45s} {method:10s} R={_RES.get(key, _GISMO_RES)} sampled {len(flat):4d} "
               f"misclassified {len(bad) + excluded:3d}"
               + (f" ({excluded} on {int((defects > 0).sum())} defect rays, excluded)"
                  if defects is not None else "")
               + "".join(f" {k} {len(v)}" + (f" (max {max(v) / h:.3f} voxel)" if v else "")
                         for k, v in kinds.items())
               + (f" [smooth {len(cosines)}, |n.d| <= {max(cosines):.3f}]" if cosines else "")
               + (f" [folds {len(folds)}]" if folds else "")
               + f" parity_defects {fr.stats['parity_defects']}")
    print(summary)
    return failures, fr


CLASSIFY_MODELS = ["demo:heart", "demo:aorta", "LV242", "CAP"] + shared_params(GISMO_UNFOLDED)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("key", CLASSIFY_MODELS)
def test_classification_against_naive_inversion(key, method):
    small = key not in _RES
    failures, fr = _check_classification(
        key, method, **(dict(n_random=25, n_boundary=75, n_disagree=75) if small else {}))
    if method == "watertight":
        # documented guarantee for unfolded patches: every interval closes
        assert fr.stats["parity_defects"] == 0, fr.stats["parity_defects"]
    assert not failures, f"{len(failures)} misclassified centres beyond tolerance:\n" + \
        "\n".join(failures[:10])


# --------------------------------------------------------------- volume convergence
def _areas(key):
    """(exterior area, area of all patch sides) by 8x8 Gauss quadrature per piece.

    Pieces that coincide with a piece of another patch (a shared face: the same
    image points on the same lattice, up to the symmetries of the square) are
    interior and left out of the exterior area; only the exterior boundary can put a
    voxel centre on the wrong side.
    """
    from igavox.spline.basis import gauss_legendre
    B = _boundary(key)
    gx, gw = gauss_legendre(8)
    S, T = np.meshgrid(gx, gx, indexing="ij")
    W = np.outer(gw, gw).ravel()
    K = len(B.rect)
    lat = np.stack([S.ravel(), T.ravel()], 1)
    idx = np.repeat(np.arange(K), len(W))
    r = B.rect[idx]
    st = r[:, :, 0] + np.tile(lat, (K, 1)) * (r[:, :, 1] - r[:, :, 0])
    _, J = B._eval(idx, st, derivatives=True)
    Tg = B._tangents(idx, J)
    dA = np.linalg.norm(np.cross(Tg[:, :, 0], Tg[:, :, 1]), axis=1)
    dA *= np.prod(r[:, :, 1] - r[:, :, 0], axis=1)
    piece_area = (dA.reshape(K, -1) * W).sum(1)
    # shared pieces: identical sorted sample sets (rounded to 1e-8 of the size)
    q = np.round(B.samples / (1e-8 * B.size)).astype(np.int64)
    keys = {}
    shared = np.zeros(K, bool)
    for k in range(K):
        kk = tuple(map(tuple, sorted(map(tuple, q[k]))))
        if kk in keys and B.patch[keys[kk]] != B.patch[k]:
            shared[k] = shared[keys[kk]] = True
        else:
            keys.setdefault(kk, k)
    return float(piece_area[~shared].sum()), float(piece_area.sum())


def _reference_volume(key):
    if key.startswith("demo:"):
        from igavox.spline.quadrature import model_volume
        return model_volume(_model(key), 0), "exact quadrature (model_volume)"
    if key == "LV242":
        return ZINC_LV242, "Zinc"
    if key == "CAP":
        return ZINC_CAP_PHASE1, "Zinc, phase 1"
    return GISMO_VOLUME[key], "G+Smo"


VOLUME_MODELS = ["gismo/hist2014/bent_pipe.xml",          # rational, 1 patch
                 "gismo/hist2014/cylinder.xml",           # rational, left-handed
                 "gismo/hist2014/camembert_u3p.xml",      # rational multipatch, mixed hands
                 "gismo/hist2014/yeti3d_u21p.xml",        # 21 patches, mixed hands
                 "gismo/hist2014/GshapedVolume.xml",      # left-handed polynomial
                 "gsElasticity/springMP.xml",             # 5 rational patches
                 "gsIncompressibleFlow/francisTurbine_domain.xml",  # tricubic, thin
                 "LV242", "CAP", "demo:heart", "demo:aorta"]
VOLUME_RES = (12, 24, 48, 96)


@pytest.mark.parametrize("key", VOLUME_MODELS)
def test_volume_converges_at_first_order(shared_data, key):
    m = _model(key)
    exact, source = _reference_volume(key)
    errors, sizes = [], []
    for r in VOLUME_RES:
        vox = Voxelizer(m, VoxelizeOptions(resolution=r, fields=()), frames=[0])
        fr = vox.frame(0)
        h = vox.grid.spacing
        errors.append(abs(int((fr.labels > 0).sum()) * h ** 3 - exact))
        sizes.append(h)
    area, area_all = _areas(key)
    errors, sizes = np.array(errors), np.array(sizes)
    ok = errors > 0
    order = (np.polyfit(np.log(sizes[ok]), np.log(errors[ok]), 1)[0] if ok.sum() >= 2
             else float("nan"))
    print(f"{key:45s} V={exact:.10g} ({source}) |V_h - V|/V at R={VOLUME_RES}: "
          + " ".join(f"{e / exact:.2e}" for e in errors)
          + "  error / (A h / 2): " + " ".join(f"{e / (0.5 * area * h):.3f}"
                                                 for e, h in zip(errors, sizes))
          + f"  observed order {order:.2f}  (exterior area {area:.6g}, all sides {area_all:.6g})")
    # first order: at most half a voxel layer over the (exterior) boundary
    for e, h in zip(errors, sizes):
        assert e <= 0.5 * area * h, (e, h, area)
    assert errors[-1] < 0.5 * area * sizes[0] / 4
