"""Ray/face crossings (``newton`` and ``watertight``) against independent truth.

* analytic shapes: every ray's crossings against closed-form entry/exit depths;
* parity on adversarial grids whose rays run exactly through control points,
  face edges and corners (zero defects for ``watertight``; ``newton``'s count is
  printed, not asserted);
* shared faces: one depth for both patches, exit before entry;
* kernels against slow twins (dense search, exact rational edge tests, sampled
  derivative suprema, sampled chordal errors).
"""

from fractions import Fraction

import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.optimize import brentq

import igavox
from igavox.builder import from_hermite
from igavox import demos
from igavox.demos import shapes
from igavox.io import gismo
from igavox.spline.basis import bernstein
from igavox.spline.extraction import BezierMesh
from igavox.spline.quadrature import face_signed_volumes
from igavox.voxelize.intersect import chord_bounds as bounds, newton, order, watertight
from igavox.voxelize.intersect.crossings import FLAG_DUPLICATE, FLAG_UNCONVERGED
from igavox.grid import AXES, VoxelGrid, make_grid
from igavox.voxelize.intersect.faces import find_crossings, watertight_mesh
from igavox.voxelize.intersect.tessellate import FIX

METHODS = ("watertight", "newton")


# ----------------------------------------------------------------- helpers
def prepared(model, frame=0):
    mesh = BezierMesh(model)
    fr = mesh.extract(model.control_points(frame))
    orient = np.where(face_signed_volumes(mesh, fr.faces, model.n_patches) < 0, -1.0, 1.0)
    return mesh, fr, orient


def face_points(fr):
    return np.concatenate([f[..., :3].reshape(-1, 3) / f[..., 3].reshape(-1, 1)
                           for f in fr.faces])


def aligned_grid(points, h, axis):
    """A grid whose ray centres sit on the multiples of ``h`` (control points, edges)."""
    lo = np.floor(points.min(0) / h) - 2
    hi = np.ceil(points.max(0) / h) + 2
    return VoxelGrid(origin=tuple((lo - 0.5) * h), spacing=h,
                     shape=tuple(int(v) for v in hi - lo + 1), ray_axis=axis)


def parity_defects(c):
    """Rays where some patch's entries and exits do not alternate or an interval stays open."""
    bad = 0
    for r in range(c.n_rays):
        inside = set()
        ok = True
        for i in range(c.ray_ptr[r], c.ray_ptr[r + 1]):
            p = int(c.patch[i])
            if bool(c.entering[i]) == (p in inside):
                ok = False
            inside.symmetric_difference_update({p})
        bad += not ok or bool(inside)
    return bad


def check_sorted(c):
    for r in range(c.n_rays):
        a, b = c.ray_ptr[r], c.ray_ptr[r + 1]
        t, e = c.t[a:b], c.entering[a:b]
        assert np.all(np.diff(t) >= 0)
        tie = np.diff(t) == 0
        assert not np.any(tie & e[:-1] & ~e[1:]), "exits must come before entries on ties"


def rays_xy(grid):
    """Cross coordinates of every ray as world (x, y, z) with the ray axis coordinate 0."""
    a, b = grid.cross_axes
    O = grid.ray_origins()
    X = np.zeros((grid.n_rays, 3))
    X[:, a], X[:, b] = O[:, 0], O[:, 1]
    return X


def eval_faces_at(mesh, fr, face, uv):
    """World points of global faces ``face`` at ``uv`` (slow, direct Bernstein sums)."""
    off = mesh.face_offsets
    out = np.zeros((len(face), 3))
    for k, H in enumerate(fr.faces):
        sel = np.flatnonzero((face >= off[k]) & (face < off[k + 1]))
        if not len(sel):
            continue
        n = H[face[sel] - off[k]]
        Bs = bernstein(H.shape[1] - 1, uv[sel, 0])[0]
        Bt = bernstein(H.shape[2] - 1, uv[sel, 1])[0]
        h = np.einsum("ma,mb,mabc->mc", Bs, Bt, n)
        out[sel] = h[:, :3] / h[:, 3:4]
    return out


def check_uv(mesh, fr, grid, c, tol=None):
    """Unflagged crossings: the face evaluated at ``uv`` is the ray point at ``t``
    (within the Newton tolerance, ``1e-6`` of the model size, by default)."""
    if tol is None:
        tol = 1.01e-6 * c.stats["model_size"]
    ok = (c.flags & FLAG_UNCONVERGED) == 0
    ray = np.repeat(np.arange(c.n_rays), np.diff(c.ray_ptr))
    X = rays_xy(grid)[ray]
    X[:, grid.axis] = c.t
    S = eval_faces_at(mesh, fr, c.face, c.uv)
    err = np.linalg.norm(S - X, axis=1)[ok]
    assert err.size == 0 or err.max() < tol, err.max()


def compare(c, truth, grid, tol, skip=None):
    """Per ray: same count and entering sequence as ``truth`` (list of (t, entering)),
    depths within ``tol`` (unflagged) or one voxel (flagged)."""
    n_checked = 0
    for r in range(c.n_rays):
        if skip is not None and skip[r]:
            continue
        a, b = c.ray_ptr[r], c.ray_ptr[r + 1]
        idx = list(range(a, b))
        # a seam (a face shared inside one patch) gives an exit and an entry at one t;
        # within the chordal error of the surface a ray may see a short extra pair
        # (both flagged: the true face has no root there)
        for i in range(len(idx) - 2, -1, -1):
            if i + 1 >= len(idx):
                continue
            u, v = idx[i], idx[i + 1]
            seam = c.t[u] == c.t[v] and not c.entering[u] and c.entering[v]
            notch = (c.flags[u] & c.flags[v] & FLAG_UNCONVERGED
                     and c.t[v] - c.t[u] < 2 * grid.spacing)
            if c.patch[u] == c.patch[v] and (seam or notch):
                del idx[i:i + 2]
        exp = truth[r]
        assert len(idx) == len(exp), (r, c.t[a:b], exp)
        for i, (t, e) in zip(idx, exp):
            assert c.entering[i] == e
            lim = grid.spacing if c.flags[i] & FLAG_UNCONVERGED else tol
            assert abs(c.t[i] - t) <= lim, (r, c.t[i], t)
        n_checked += 1
    return n_checked


# --------------------------------------------------------- analytic shapes
@pytest.mark.parametrize("method", METHODS)
def test_unit_cube_file(shared_data, method):
    m = gismo.read(shared_data / "gismo/hist2014/cube.xml")
    mesh, fr, orient = prepared(m)
    g = make_grid(np.array([[0, 0, 0], [1, 1, 1.0]]), resolution=13)
    c = find_crossings(mesh, fr, g, method=method, orientation=orient)
    X = rays_xy(g)
    inside = np.all((X[:, :2] > 0) & (X[:, :2] < 1), axis=1)
    truth = [[(0.0, True), (1.0, False)] if i else [] for i in inside]
    assert compare(c, truth, g, 1e-9) == g.n_rays
    check_sorted(c)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("axis", "xz")
def test_moving_cube(method, axis):
    """Frame 5 of the demo cube: a sheared, rotated box; entry/exit from the six slabs."""
    m = demos.build("cube", n_frames=8)
    mesh, fr, orient = prepared(m, 5)
    A, b = shapes.motion(8)
    Ai, b5 = np.linalg.inv(A[5]), b[5]
    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]),
                  resolution=24, ray_axis=axis)
    X = rays_xy(g)
    d = Ai[:, g.axis]
    X0 = (X - b5) @ Ai.T
    truth, skip = [], np.zeros(g.n_rays, bool)
    for r in range(g.n_rays):
        lo, hi = -np.inf, np.inf
        for i in range(3):
            if d[i] == 0:
                lo, hi = (lo, hi) if 0 <= X0[r, i] <= 1 else (0.0, -1.0)
                continue
            z = np.sort([(0 - X0[r, i]) / d[i], (1 - X0[r, i]) / d[i]])
            lo, hi = max(lo, z[0]), min(hi, z[1])
        truth.append([(lo, True), (hi, False)] if hi > lo else [])
        skip[r] = abs(hi - lo) < 1e-6          # rays through an edge of the box
    c = find_crossings(mesh, fr, g, method=method, orientation=orient)
    assert compare(c, truth, g, 1e-8, skip) > 100
    check_uv(mesh, fr, g, c)


@pytest.mark.parametrize("method", METHODS)
def test_cylinder_shell_rational(method):
    """Quadratic NURBS shell r in [0.5, 1], 90 degrees: rays along z and along x."""
    m = demos.build("cylinder_shell", n_frames=1)
    mesh, fr, orient = prepared(m)
    box = np.array([face_points(fr).min(0), face_points(fr).max(0)])
    for axis in "zx":
        g = make_grid(box, resolution=40, ray_axis=axis)
        X = rays_xy(g)
        h = g.spacing
        truth, skip = [], np.zeros(g.n_rays, bool)
        for r, (x, y, z) in enumerate(X):
            if axis == "z":
                rho = np.hypot(x, y)
                inside = 0.5 < rho < 1.0 and x > 0 and y > 0
                truth.append([(0.0, True), (1.0, False)] if inside else [])
                skip[r] = min(abs(rho - 0.5), abs(rho - 1.0), abs(x), abs(y)) < h
            else:
                inside = 0 < y < 1.0 and 0 < z < 1.0
                x0 = np.sqrt(max(0.25 - y * y, 0.0))
                truth.append([(x0, True), (np.sqrt(1 - y * y), False)] if inside else [])
                skip[r] = min(abs(y - 0.5), abs(y - 1.0), abs(z), abs(z - 1)) < h
        c = find_crossings(mesh, fr, g, method=method, orientation=orient)
        assert compare(c, truth, g, 1e-5, skip) > 100
        check_uv(mesh, fr, g, c)


@pytest.mark.parametrize("method", METHODS)
def test_torus_section_doubly_rational(method):
    """Quarter of a solid torus (rational in v and w, collapsed u = 0 face)."""
    R, a = 2.0, 0.5
    m = demos.build("torus_section", n_frames=1)
    mesh, fr, orient = prepared(m)
    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]), resolution=48)
    X = rays_xy(g)
    h = g.spacing
    truth, skip = [], np.zeros(g.n_rays, bool)
    for r, (x, y, _) in enumerate(X):
        dd = a * a - (np.hypot(x, y) - R) ** 2
        ok = dd > 0 and x > 0 and y > 0
        truth.append([(-np.sqrt(dd), True), (np.sqrt(dd), False)] if ok else [])
        skip[r] = abs(dd) < 4 * a * h or min(abs(x), abs(y)) < h
    c = find_crossings(mesh, fr, g, method=method, orientation=orient)
    assert compare(c, truth, g, 1e-5, skip) > 100
    check_uv(mesh, fr, g, c)


@pytest.mark.parametrize("method", METHODS)
def test_twisted_bar(method):
    """Cubic bar twisted by 90 degrees; truth from its closed-form inverse map."""
    b, L = 1.0, 4.0
    m = demos.build("twisted_bar", n_frames=1)
    mesh, fr, orient = prepared(m)
    kw, _, cs = shapes.twist_functions(twist=90.0, segments=4)
    cf, sf = BSpline(kw, cs[:, 0], 3), BSpline(kw, cs[:, 1], 3)

    def f(z, x, y):
        w = np.clip(z / L, 0, 1)
        c, s = cf(w), sf(w)
        n = c * c + s * s
        return b / 2 - np.maximum(np.abs((x * c + y * s) / n), np.abs((-x * s + y * c) / n))

    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]),
                  voxel_size=0.045)
    X = rays_xy(g)
    zs = np.linspace(0, L, 2001)
    truth, skip = [], np.zeros(g.n_rays, bool)
    for r, (x, y, _) in enumerate(X):
        v = f(zs, x, y)
        ev = []
        if v[0] > 0:
            ev.append((0.0, True))
        for i in np.flatnonzero(np.sign(v[:-1]) != np.sign(v[1:])):
            z = brentq(f, zs[i], zs[i + 1], args=(x, y), xtol=1e-13)
            ev.append((z, bool(v[i + 1] > 0)))
            slope = abs(f(z + 1e-6, x, y) - f(z - 1e-6, x, y)) / 2e-6
            skip[r] |= slope < 0.05
        if v[-1] > 0:
            ev.append((L, False))
        skip[r] |= abs(v[0]) < 2 * g.spacing or abs(v[-1]) < 2 * g.spacing
        skip[r] |= np.any(np.abs(v) < 1e-9)
        skip[r] |= np.any(np.diff([z for z, _ in ev]) < 2 * g.spacing)   # grazing an edge
        truth.append(ev)
    c = find_crossings(mesh, fr, g, method=method, orientation=orient)
    # Newton stops at a lateral distance of 1e-6 x size; slopes >= 0.05 turn it into
    # a depth error of at most ~1e-4
    assert compare(c, truth, g, 1e-4, skip) > 300
    check_uv(mesh, fr, g, c)


# ------------------------------------------------------------------ parity
def pyramid():
    """A trilinear solid whose top face collapses to the apex (0.5, 0.5, 1)."""
    k = np.array([0, 0, 1, 1.0])
    g = np.stack(np.meshgrid([0, 1.0], [0, 1.0], [0, 1.0], indexing="ij"), -1)
    g[:, :, 1] = [0.5, 0.5, 1.0]
    return igavox.from_arrays(patches=[dict(degrees=(1, 1, 1), knots=(k, k, k))],
                              control_points=[g[None]])


def hermite_apex():
    """One tricubic Hermite element whose four top nodes are one point (a pyramid).

    Node values and derivatives of the map ``(1 - w) (u, v, 0) + w (1/2, 1/2, 1)``;
    at the apex nodes ``d1 = d2 = 0``, so the top face collapses to a point.
    """
    x = np.zeros((1, 1, 8, 8, 3))
    for n in range(8):
        i, j, k = n & 1, (n >> 1) & 1, n >> 2
        x[0, 0, n, 0] = [i, j, 0] if k == 0 else [0.5, 0.5, 1.0]
        x[0, 0, n, 1] = [1 - k, 0, 0]
        x[0, 0, n, 2] = [0, 1 - k, 0]
        x[0, 0, n, 4] = [0.5 - i, 0.5 - j, 1.0]
        x[0, 0, n, 5] = [-1, 0, 0]
        x[0, 0, n, 6] = [0, -1, 0]
    return from_hermite(element_values=x)


ADVERSARIAL = {
    "cube3d_u8p": lambda d: gismo.read(d / "gismo/hist2014/cube3d_u8p.xml"),
    "fichera_u7p": lambda d: gismo.read(d / "gismo/hist2014/fichera_u7p.xml"),
    "fichera_u56p": lambda d: gismo.read(d / "gismo/hist2014/fichera_u56p.xml"),
    "camembert_u3p": lambda d: gismo.read(d / "gismo/hist2014/camembert_u3p.xml"),
    "cube_refined": lambda d: demos.build("cube", n_frames=1, refine=(2, 3, 2)),
    "pyramid": lambda d: pyramid(),
    "hermite_apex": lambda d: hermite_apex(),
}


@pytest.mark.parametrize("name", sorted(ADVERSARIAL))
def test_parity_adversarial(shared_data, name, capsys):
    """Rays exactly through control points, face edges and corners: watertight never breaks."""
    m = ADVERSARIAL[name](shared_data)
    mesh, fr, orient = prepared(m)
    P = face_points(fr)
    found = []
    for h in (0.25, 1.0 / 6.0):
        for axis in "xyz":
            g = aligned_grid(P, h, axis)
            cw = find_crossings(mesh, fr, g, method="watertight", orientation=orient)
            cn = find_crossings(mesh, fr, g, method="newton", orientation=orient)
            assert cw.n_crossings > 0
            assert parity_defects(cw) == 0, (h, axis)
            check_sorted(cw)
            found.append(parity_defects(cn))
    with capsys.disabled():
        print(f"\n  parity defects of newton on {name}: {found} (watertight: 0)")


@pytest.mark.parametrize("name", ["heart", "aorta"])
def test_parity_demo_models(name, capsys):
    opts = dict(n_frames=2) if name == "heart" else dict(n_frames=2, elements=(4, 4, 40))
    m = demos.build(name, **opts)
    mesh, fr, orient = prepared(m, 1)
    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]), resolution=64)
    cw = find_crossings(mesh, fr, g, orientation=orient)
    cn = find_crossings(mesh, fr, g, method="newton", orientation=orient)
    assert cw.stats["method"] == "watertight" and cw.stats["uncertified_faces"] == 0
    assert parity_defects(cw) == 0
    check_sorted(cw)
    assert abs(cw.n_crossings - cn.n_crossings) < 0.02 * cn.n_crossings
    with capsys.disabled():
        print(f"\n  {name} 64R: parity defects watertight 0, newton {parity_defects(cn)}")


def test_tessellation_is_closed():
    """Per model, the tessellated boundary (shared faces aside) is a closed oriented mesh
    on the bit level: every directed edge meets its reverse."""
    for m in (demos.build("heart", n_frames=1, elements=(6, 4, 2)),
              demos.build("torus_section", n_frames=1),
              demos.build("aorta", n_frames=1, elements=(3, 3, 16))):
        mesh, fr, orient = prepared(m)
        g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]),
                      resolution=48)
        blocks, classes = watertight_mesh(mesh, fr, g)
        sign = np.concatenate([fb.sign for fb in mesh.face_blocks])
        patch = np.concatenate([fb.patch for fb in mesh.face_blocks])
        assert sum(len(b["faces"]) for b in blocks) == int(np.sum(
            (classes.rep == np.arange(len(classes.rep))) & ~classes.collapsed))
        edges = []
        for b in blocks:
            key = np.stack([b["VX"], b["VY"], b["VZ"].view(np.int64)], 1)
            for x, f in enumerate(b["faces"]):
                if classes.size[f] > 1:
                    continue
                T = b["TRI"][b["tptr"][x]:b["tptr"][x + 1]]
                if sign[f] * orient[patch[f]] < 0:
                    T = T[:, ::-1]
                for i, j in ((0, 1), (1, 2), (2, 0)):
                    edges.append(np.concatenate([key[T[:, i]], key[T[:, j]]], 1))
        E = np.concatenate(edges)
        E = E[np.any(E[:, :3] != E[:, 3:], axis=1)]          # zero-length edges
        fwd = {tuple(e) for e in E.tolist()}
        rev = [tuple(e[3:] + e[:3]) for e in E.tolist()]
        assert all(r in fwd for r in rev)
        assert len(set(rev)) == len(fwd)


# ------------------------------------------------------------ shared faces
@pytest.mark.parametrize("method", METHODS)
def test_shared_face_identical_t(shared_data, method):
    m = gismo.read(shared_data / "gismo/hist2014/cube3d_u8p.xml")
    # a generic affine frame so that the interfaces are not grid planes
    A = np.array([[1.0, 0.2, 0.1], [-0.1, 0.9, 0.15], [0.05, -0.2, 1.1]])
    pts = m.control_points(0) @ A.T + [0.1, -0.2, 0.3]
    m = igavox.Model(patches=m.patches, control_points=pts[None])
    mesh, fr, orient = prepared(m)
    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]), resolution=20)
    c = find_crossings(mesh, fr, g, method=method, orientation=orient)
    dup = (c.flags & FLAG_DUPLICATE) > 0
    assert dup.sum() > 100 and c.stats["shared_faces"] == 24
    n_pairs = 0
    for r in range(c.n_rays):
        a, b = c.ray_ptr[r], c.ray_ptr[r + 1]
        idx = [i for i in range(a, b) if dup[i]]
        for i, j in zip(idx[::2], idx[1::2]):
            assert c.t[i] == c.t[j] and c.patch[i] != c.patch[j]
            assert not c.entering[i] and c.entering[j]          # exit, then entry
            n_pairs += 1
    assert n_pairs == dup.sum() // 2
    check_uv(mesh, fr, g, c)
    assert parity_defects(c) == 0


# ----------------------------------------------------------- kernel twins
def random_face(rng, A, B, rational):
    s, t = np.meshgrid(np.linspace(0, 1, A), np.linspace(0, 1, B), indexing="ij")
    P = np.stack([s + 0.1 * rng.standard_normal(s.shape), t + 0.1 * rng.standard_normal(s.shape),
                  0.3 * rng.standard_normal(s.shape)], -1)
    w = rng.uniform(0.5, 1.5, s.shape) if rational else np.ones(s.shape)
    return np.concatenate([P * w[..., None], w[..., None]], -1)


def eval_face(H, s, t, ds=0, dt=0):
    Bs = bernstein(H.shape[0] - 1, np.atleast_1d(s), derivatives=2)[ds]
    Bt = bernstein(H.shape[1] - 1, np.atleast_1d(t), derivatives=2)[dt]
    return np.einsum("ma,mb,abc->mc", Bs, Bt, H)


def test_newton_root_vs_dense_search():
    rng = np.random.default_rng(1)
    for rational in (False, True):
        H = random_face(rng, 4, 4, rational)[None]
        P = np.ascontiguousarray(H[..., :3] / H[..., 3:4])
        h, n = 0.05, 20
        cnt = np.zeros(1, np.int64)
        faces = np.zeros(1, np.int64)
        newton.newton_count(P, faces, -0.0, -0.0, h, n, n, 1e-9, cnt)
        C = int(cnt[0])
        o_ray, o_t, o_uv = np.empty(C, np.int64), np.empty(C), np.empty((C, 2))
        o_ent, found = np.empty(C, bool), np.zeros(1, np.int64)
        ctr = np.zeros((1, newton.N_COUNTERS), np.int64)
        newton.newton_fill(H, P, faces, faces, np.zeros(1, np.int64), np.ones(1), 0.0, 0.0, h,
                           n, n, 1e-9, 1e-12, 0, 8, 20, o_ray, o_t, o_uv, o_ent, found, ctr)
        k = int(found[0])
        assert k > 100
        # dense brute force: the grid point nearest to the ray, then the depth there
        s = np.linspace(0, 1, 401)
        S, T = np.meshgrid(s, s, indexing="ij")
        Hs = eval_face(H[0], S.ravel(), T.ravel())
        X = (Hs[:, :3] / Hs[:, 3:4]).reshape(401, 401, 3)
        for i in range(0, k, 7):
            pc, qc = (o_ray[i] // n + 0.5) * h, (o_ray[i] % n + 0.5) * h
            d = np.hypot(X[..., 0] - pc, X[..., 1] - qc)
            a, b = np.unravel_index(np.argmin(np.where(
                np.hypot(S - o_uv[i, 0], T - o_uv[i, 1]) < 0.05, d, np.inf)), d.shape)
            assert d[a, b] < 0.02
            assert abs(X[a, b, 2] - o_t[i]) < 0.05
            assert np.hypot(S[a, b] - o_uv[i, 0], T[a, b] - o_uv[i, 1]) < 0.01
            # and the root itself is on the ray
            x = eval_face(H[0], o_uv[i, 0], o_uv[i, 1])[0]
            assert np.linalg.norm(x[:3] / x[3] - [pc, qc, o_t[i]]) < 1e-9


def covers_exact(v, p):
    """Top-left rule as a symbolic perturbation ``p + (e, -e^2)``, in exact rationals."""
    (x0, y0), (x1, y1), (x2, y2) = v
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    if area == 0:
        return False
    if area < 0:
        v = [v[0], v[2], v[1]]
    for (ax, ay), (bx, by) in ((v[1], v[2]), (v[2], v[0]), (v[0], v[1])):
        w = (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)
        # w(p + (e, -e^2)) = w - e dy - e^2 dx
        lead = w if w != 0 else (-(by - ay) if by != ay else -(bx - ax))
        if lead <= 0:
            return False
    return True


def test_rasterizer_vs_exact_rationals():
    rng = np.random.default_rng(2)
    na = nb = 6
    # vertices on a coarse fixed-point lattice (half voxels): many exact hits
    V = rng.integers(-1, 2 * na + 2, size=(400, 3, 2)) * (FIX // 2)
    V[::5, 2] = V[::5, 1]                                # degenerate triangles
    VX = np.ascontiguousarray(V[..., 0].reshape(-1))
    VY = np.ascontiguousarray(V[..., 1].reshape(-1))
    TRI = np.arange(VX.size, dtype=np.int64).reshape(-1, 3)
    tptr = np.arange(0, len(TRI) + 1, dtype=np.int64)
    cnt = np.empty(len(TRI), np.int64)
    watertight.raster_count(tptr, TRI, VX, VY, na, nb, cnt)
    for c in range(len(TRI)):
        tri = [(Fraction(int(VX[i])), Fraction(int(VY[i]))) for i in TRI[c]]
        centres = [(Fraction(FIX * ia + FIX // 2), Fraction(FIX * ib + FIX // 2))
                   for ia in range(na) for ib in range(nb)]
        exact = sum(covers_exact(tri, p) for p in centres)
        assert cnt[c] == exact, c
    # a fan around a vertex on a ray centre covers it exactly once, from any angle
    for n in (3, 5, 8):
        centre = np.array([FIX * 2 + FIX // 2] * 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        ring = centre + np.round(200 * np.stack([np.cos(ang), np.sin(ang)], 1)).astype(int)
        tris = np.array([[centre, ring[i], ring[(i + 1) % n]] for i in range(n)])
        VX = np.ascontiguousarray(tris[..., 0].reshape(-1))
        VY = np.ascontiguousarray(tris[..., 1].reshape(-1))
        TRI = np.arange(VX.size, dtype=np.int64).reshape(-1, 3)
        cnt = np.empty(1, np.int64)
        watertight.raster_count(np.array([0, n]), TRI, VX, VY, 5, 5, cnt)
        pts = [(FIX * i + FIX // 2, FIX * j + FIX // 2) for i in range(5) for j in range(5)]
        inside = [p for p in pts if max(abs(p[0] - centre[0]), abs(p[1] - centre[1])) < 150]
        if np.all(np.diff(np.r_[ang, ang[0] + 2 * np.pi]) < np.pi):   # the fan surrounds it
            assert cnt[0] == len(inside) == 1


def test_bounds_dominate_sampled_derivatives():
    rng = np.random.default_rng(3)
    s = np.linspace(0, 1, 61)
    S, T = [a.ravel() for a in np.meshgrid(s, s, indexing="ij")]
    for A, B, rational in ((4, 4, False), (3, 3, True), (3, 4, True), (2, 3, True)):
        for _ in range(4):
            H = random_face(rng, A, B, rational)
            h = [[eval_face(H, S, T, i, j) for j in range(3)] for i in range(3)]
            w = h[0][0][:, 3:4]
            x = h[0][0][:, :3] / w
            xs = (h[1][0][:, :3] - x * h[1][0][:, 3:4]) / w
            xt = (h[0][1][:, :3] - x * h[0][1][:, 3:4]) / w
            xss = (h[2][0][:, :3] - 2 * xs * h[1][0][:, 3:4] - x * h[2][0][:, 3:4]) / w
            xtt = (h[0][2][:, :3] - 2 * xt * h[0][1][:, 3:4] - x * h[0][2][:, 3:4]) / w
            xst = (h[1][1][:, :3] - xs * h[0][1][:, 3:4] - xt * h[1][0][:, 3:4]
                   - x * h[1][1][:, 3:4]) / w
            true = [np.linalg.norm(d, axis=1).max() for d in (xss, xst, xtt)]
            tight = bounds.net_bounds(np.ascontiguousarray(H))
            quick = bounds.quick_bounds(np.ascontiguousarray(H))
            for t_, b_, q_ in zip(true, tight, quick):
                assert t_ <= b_ * (1 + 1e-9) + 1e-12 and t_ <= q_ * (1 + 1e-9) + 1e-12
                assert rational or b_ <= q_ * (1 + 1e-9) + 1e-12


def test_chordal_error_is_certified():
    """Sample every triangle of certified faces: |S(uv) - L(uv)| <= a quarter voxel."""
    m = demos.build("torus_section", n_frames=1, refine=1)
    mesh, fr, orient = prepared(m)
    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]), resolution=40)
    blocks, _ = watertight_mesh(mesh, fr, g)
    a, b = g.cross_axes
    perm = [a, b, g.axis]
    rng = np.random.default_rng(4)
    worst = 0.0
    for blk in blocks:
        H = fr.faces[0][blk["faces"] - mesh.face_offsets[0]][..., perm + [3]]
        # vertex positions in world units (the fixed-point snap moves them < 1/512 voxel)
        VP = np.stack([g.origin[a] + blk["VX"] / FIX * g.spacing,
                       g.origin[b] + blk["VY"] / FIX * g.spacing, blk["VZ"]], 1)
        for x in range(len(blk["faces"])):
            T = blk["TRI"][blk["tptr"][x]:blk["tptr"][x + 1]]
            lam = rng.dirichlet(np.ones(3), size=(len(T), 4))
            uv = np.einsum("tki,tic->tkc", lam, np.stack([blk["VS"][T], blk["VT"][T]], -1))
            L = np.einsum("tki,tic->tkc", lam, VP[T])
            Hs = eval_face(H[x], uv[..., 0].ravel(), uv[..., 1].ravel())
            Sx = Hs[:, :3] / Hs[:, 3:4]
            worst = max(worst, np.linalg.norm(Sx - L.reshape(-1, 3), axis=1).max())
    assert worst <= 0.25 * g.spacing + 2 * g.spacing / FIX


def test_order_and_repair_vs_python():
    rng = np.random.default_rng(5)
    n = 300
    rows = dict(ray=rng.integers(0, 20, n), t=np.round(rng.uniform(0, 3, n), 1),
                ttri=rng.uniform(0, 3, n), patch=rng.integers(0, 3, n).astype(np.int32),
                ent=rng.random(n) < 0.5)
    ptr, idx, dropped, bad = order.order_crossings(rows, 20, False, 1e-9)
    assert dropped == 0 and len(idx) == n
    for r in range(20):
        got = idx[ptr[r]:ptr[r + 1]]
        exp = sorted(np.flatnonzero(rows["ray"] == r),
                     key=lambda i: (rows["t"][i], rows["ent"][i]))
        assert [(rows["t"][i], rows["ent"][i]) for i in got] == \
            [(rows["t"][i], rows["ent"][i]) for i in exp]
    # repair: one patch, triangle depths alternate, refined depths of the middle pair invert
    rows = dict(ray=np.zeros(6, np.int64), t=np.array([0.0, 1.0, 1.6, 1.5, 3.0, 4.0]),
                ttri=np.array([0.0, 1.0, 1.5, 1.6, 3.0, 4.0]), patch=np.zeros(6, np.int32),
                ent=np.array([True, False, True, False, True, False]))
    ptr, idx, dropped, bad = order.order_crossings(rows, 1, True, 1e-9)
    assert dropped == 2 and bad == 0 and idx.tolist() == [0, 1, 4, 5]


def test_newton_deterministic_across_threads():
    import numba
    m = demos.build("heart", n_frames=1, elements=(6, 4, 2))
    mesh, fr, orient = prepared(m)
    g = make_grid(np.array([face_points(fr).min(0), face_points(fr).max(0)]), resolution=40)
    n0 = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        c1 = find_crossings(mesh, fr, g, method="newton", orientation=orient, seed=7)
        numba.set_num_threads(n0)
        c2 = find_crossings(mesh, fr, g, method="newton", orientation=orient, seed=7)
    finally:
        numba.set_num_threads(n0)
    assert np.array_equal(c1.t, c2.t) and np.array_equal(c1.face, c2.face)
    assert c1.stats["reinits"] == c2.stats["reinits"] > 0
    # the seed takes effect: other re-initialisation points, the same roots
    c3 = find_crossings(mesh, fr, g, method="newton", orientation=orient, seed=8)
    assert c3.stats["reinits"] != c1.stats["reinits"]
    assert c3.n_crossings == c1.n_crossings and np.allclose(c3.t, c1.t, atol=1e-6 * g.spacing)
    u = newton.uniform2(7, 3, 4, 5)
    assert u == newton.uniform2(7, 3, 4, 5) != newton.uniform2(8, 3, 4, 5)


def test_errors_and_stats():
    m = demos.build("cube", n_frames=1)
    mesh, fr, orient = prepared(m)
    g = make_grid(np.array([[0, 0, 0], [1, 1, 1.0]]), resolution=4)
    with pytest.raises(igavox.IgavoxError):
        find_crossings(mesh, fr, g, method="bezier-clipping", orientation=orient)
    with pytest.raises(igavox.IgavoxError):
        find_crossings(mesh, fr, g, orientation=[2.0])
    c = find_crossings(mesh, fr, g, orientation=orient)
    assert set(c.stats) >= {"method", "faces", "triangles", "hits", "unconverged", "seconds"}
    assert c.ray_ptr[-1] == c.n_crossings == 32 and AXES[g.ray_axis] == 2


def test_expand_kernel_matches_numpy_twin():
    """The numba expansion of class hits to every member face = the NumPy formulas."""
    from types import SimpleNamespace
    from igavox.voxelize.intersect.crossings import FLAG_DUPLICATE
    from igavox.voxelize.intersect.faces import _expand
    from igavox.voxelize.intersect.topology import sym_det, sym_uv_inverse
    rng = np.random.default_rng(3)
    nF, H, P = 40, 500, 5
    rep = np.arange(nF)
    rep[rng.random(nF) < 0.4] = 0  # faces sharing class 0 ...
    rep[5:9] = 5                   # ... and class 5
    size = np.bincount(rep, minlength=nF)
    classes = SimpleNamespace(rep=rep, size=size, sym=rng.integers(0, 8, nF))
    reps = np.unique(rep)
    hits = [dict(ray=rng.integers(0, 99, H), t=rng.random(H), ttri=rng.random(H),
                 uv=rng.random((H, 2)), ent=rng.random(H) < 0.5,
                 flag=rng.integers(0, 2, H).astype(np.uint8), face=rng.choice(reps, H))]
    block = SimpleNamespace(sign=rng.choice([-1.0, 1.0], nF), patch=rng.integers(0, P, nF))
    orientation = rng.choice([-1.0, 1.0], P)
    got = _expand(hits, {"blocks": [block]}, classes, orientation)
    # NumPy twin: one row per (hit, member of the hit face's class), members in face order
    h = hits[0]
    want = {k: [] for k in ("ray", "face", "uv", "ent", "flag", "patch")}
    fac = block.sign * orientation[block.patch]
    for i in range(H):
        f = h["face"][i]
        members = np.flatnonzero(rep == f)
        for g in members:
            k = classes.sym[g]
            want["ray"].append(h["ray"][i])
            want["face"].append(g)
            want["uv"].append(sym_uv_inverse(h["uv"][i:i + 1], np.array([k]))[0])
            want["ent"].append(h["ent"][i] ^ (fac[g] * sym_det(np.array([k]))[0] * fac[f] < 0))
            want["flag"].append(h["flag"][i] | (FLAG_DUPLICATE if len(members) > 1 else 0))
            want["patch"].append(block.patch[g])
    for key, v in want.items():
        np.testing.assert_array_equal(got[key], np.array(v), err_msg=key)


@pytest.mark.parametrize("method", METHODS)
def test_tolerance_option_sets_the_crossing_accuracy(method):
    """x-rays through the NURBS cylinder shell: depths sqrt(r^2 - y^2), exactly known."""
    m = demos.build("cylinder_shell", n_frames=1)
    mesh, fr, orient = prepared(m)
    box = np.array([face_points(fr).min(0), face_points(fr).max(0)])
    g = make_grid(box, resolution=24, ray_axis="x")
    size = np.linalg.norm(box[1] - box[0])
    errors = {}
    for tol in (1e-2, 1e-11):
        c = find_crossings(mesh, fr, g, method=method, orientation=orient, tolerance=tol)
        ray = np.repeat(np.arange(c.n_rays), np.diff(c.ray_ptr))
        y = rays_xy(g)[ray, 1]
        # on the curved faces (not the flat side x = 0) the depth is sqrt(r^2 - y^2)
        with np.errstate(invalid="ignore"):
            depths = np.sqrt(np.array([0.25, 1.0])[:, None] - y[None] ** 2)
        curved = c.t > 0.05
        err = np.nanmin(np.abs(depths[:, curved] - c.t[curved]), axis=0)
        assert curved.sum() > 200 and np.isfinite(err).all()
        # |S(u, v) - R(t)| <= tol * size and the surface is transversal here
        assert err.max() <= 5 * tol * size, (tol, err.max())
        errors[tol] = err.max()
    print(method, "max depth error at tolerance 1e-2 / 1e-11:", errors)
    assert errors[1e-11] < 1e-9 and errors[1e-11] < errors[1e-2] / 100
