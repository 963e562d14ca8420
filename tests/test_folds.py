"""Certified fold detection (igavox.spline.folds): G+Smo counts, synthetic folds,
the exact Bernstein form of det J, and the numba kernels against NumPy twins."""

import itertools

import numpy as np
import pytest
from scipy.signal import convolve
from scipy.special import comb

import igavox
from igavox.builder import bezier_knots
from igavox.io import gismo
from igavox.spline import detj, folds
from igavox.spline import quadrature as quad
from igavox.spline.basis import bernstein
from igavox.spline.extraction import BezierMesh

from _naive import bezier_eval
from _refdata import gismo_volumes


def _reference(shared):
    """(path, G+Smo number of patches whose det J changes sign) for every listed file."""
    return [(r.path, r.folded) for r in gismo_volumes(shared)]


def _check(model, frame=0, **kw):
    mesh = BezierMesh(model)
    fr = mesh.extract(model.control_points(frame))
    return mesh, fr, folds.jacobian_sign_ranges(mesh, fr, **kw)


def _dense_ranges(mesh, fr, n_patches, n=7):
    """Per patch (min, max) of det J (patch parameters) on an n^3 grid per element."""
    lo, hi = np.full(n_patches, np.inf), np.full(n_patches, -np.inf)
    for blk, nets in zip(mesh.blocks, fr.elements):
        d = quad._gauss_jacobians(nets, [np.linspace(0, 1, n)] * 3)
        d /= np.prod(blk.domain[:, :, 1] - blk.domain[:, :, 0], axis=1)[:, None]
        np.minimum.at(lo, blk.patch, d.min(1))
        np.maximum.at(hi, blk.patch, d.max(1))
    return lo, hi


# The folded patches, where G+Smo only gives their number.  Each is confirmed by
# dense sampling below; terrificPart02 patch 9 folds by only ~4e-3 of its max |det J|
# (reviewer: -1.3e-6 against 3.5e-4), which corner + centre sampling missed.
FOLDED = {"tensorBSpline.xml": [0], "terrificPart02_vol.xml": [8, 9],
          "water_passage_3p.xml": [1], "terrific.xml": [5, 8]}


def test_folded_patch_counts_match_gismo(shared_data):
    rows = _reference(shared_data)
    assert len(rows) >= 45
    for path, n_folded in rows:
        m = gismo.read(str(path))
        mesh, fr, r = _check(m)
        assert len(r.folded) == n_folded, (path.name, r.folded, n_folded)
        assert r.folded == FOLDED.get(path.name, []), path.name
        assert r.uncertain == []
        # the bounds are certified: dense samples lie inside, and so do our samples
        lo, hi = _dense_ranges(mesh, fr, m.n_patches)
        tol = 1e-12 * np.maximum(np.abs(lo), np.abs(hi))
        assert np.all(r.bounds[:, 0] <= lo + tol) and np.all(hi <= r.bounds[:, 1] + tol), path
        assert np.all(r.bounds[:, 0] <= r.samples[:, 0])
        assert np.all(r.samples[:, 1] <= r.bounds[:, 1])
        # every fold we report is a fold of the dense samples too (sign change beyond 1e-9)
        scale = np.maximum(np.abs(lo), np.abs(hi))
        dense = np.flatnonzero((lo < -1e-9 * scale) & (hi > 1e-9 * scale)).tolist()
        assert dense == r.folded, (path.name, dense, r.folded)


def test_thin_fold_of_terrific_part02_patch9(shared_data):
    m = gismo.read(str(shared_data / "gismo/hist2014/terrificPart02_vol.xml"))
    _, _, r = _check(m)
    lo, hi = r.samples[9]
    assert -2e-6 < lo < -1e-6 and 3e-4 < hi < 4e-4      # the reviewer's 21^3 finding


def _unit_grid(degrees):
    return np.stack(np.meshgrid(*[np.linspace(0, 1, d + 1) for d in degrees], indexing="ij"), -1)


def _model(grid, degrees, weights=None):
    knots = [bezier_knots(d) for d in degrees]
    p = {"degrees": degrees, "knots": knots}
    if weights is not None:
        p["weights"] = weights
    return igavox.from_arrays(patches=[p], control_points=[grid[None]])


def _cubic_in_u(A, B, C):
    """(3, 1, 1) element with det J = A (1-u)^2 + 2 B u (1-u) + C u^2 (x' in u)."""
    g = _unit_grid((3, 1, 1))
    g[..., 0] = np.cumsum([0, A / 3, B / 3, C / 3])[:, None, None]
    return g


def test_synthetic_folds_and_clean_shapes():
    g = _unit_grid((2, 2, 2))
    _, _, r = _check(_model(g, (2, 2, 2)))
    assert r.folded == [] and np.allclose(r.bounds, [[1, 1]]) and np.allclose(r.samples, 1)
    g[1, :, :, 0] = 1.6      # middle layer pushed past the far face: det J < 0 near u = 1
    _, _, r = _check(_model(g, (2, 2, 2)))
    assert r.folded == [0] and r.samples[0, 0] < 0 < r.samples[0, 1]
    m = _model(g, (2, 2, 2))           # nets carrying fields (K > 4) give the same answer
    mesh = BezierMesh(m)
    fr = mesh.extract(m.control_points(0), fields=np.ones((m.n_control_points, 3)))
    r2 = folds.jacobian_sign_ranges(mesh, fr)
    assert r2.folded == [0] and np.array_equal(r2.bounds, r.bounds)
    # a thin interior fold (det J in [-0.0082, 1]) that no coefficient extreme's
    # Greville point sees: found by subdivision
    m = _model(_cubic_in_u(1.0, -0.42, 0.16), (3, 1, 1))
    _, _, r = _check(m)
    assert r.folded == [0] and -0.0083 < r.samples[0, 0] < 0
    r0 = _check(m, max_depth=0)[2]      # without subdivision: not found, flagged uncertain
    assert r0.folded == [] and r0.uncertain == [0]
    # negative Bernstein coefficients but det J > 0.0177 everywhere: certified clean
    _, _, r = _check(_model(_cubic_in_u(3.0, -1.05, 0.4), (3, 1, 1)))
    assert r.folded == [] and r.uncertain == [] and 0 < r.bounds[0, 0] <= 0.0178
    # a rational, left-handed patch (mirrored) is not folded
    g = _unit_grid((2, 2, 2))
    g[..., 0] *= -1
    w = 1 + 0.3 * np.random.default_rng(3).random((3, 3, 3))
    _, _, r = _check(_model(g, (2, 2, 2), weights=w))
    assert r.folded == [] and r.bounds[0, 1] < 0


def test_collapsed_apex_is_not_a_fold():
    from igavox.demos import build
    from igavox.voxelize.options import VoxelizeOptions
    from igavox.voxelize.voxelizer import Voxelizer
    m = build("heart")
    vox = Voxelizer(m, VoxelizeOptions(resolution=16, fields=()), frames=[0])
    for t in (0, 57):
        r = folds.jacobian_sign_ranges(vox.mesh, vox.mesh.extract(m.control_points(t)))
        assert r.folded == [] and r.uncertain == []
        scale = np.abs(r.samples).max(1)
        assert np.all(r.samples[:, 1] > 0)
        assert np.any(np.abs(r.samples[:, 0]) <= 1e-12 * scale)   # det J = 0 at the apex
        assert np.all(r.bounds[:, 0] >= -folds.FOLD_RTOL * scale)


def _random_net(rng, degrees, rational, noise=0.12):
    g = _unit_grid(degrees) + noise * rng.standard_normal(_unit_grid(degrees).shape) + 5.0
    w = 1 + 10 * noise * rng.random(g.shape[:3]) if rational else np.full(g.shape[:3], 1.3)
    return np.concatenate([g * w[..., None], w[..., None]], -1)


def _bernstein_eval(C, xi):
    B = [bernstein(n - 1, xi[:, a])[0] for a, n in enumerate(C.shape)]
    return np.einsum("mi,mj,mk,ijk->m", *B, C)


DEGREES = [(1, 1, 1), (1, 2, 3), (3, 1, 2), (2, 3, 1), (2, 2, 2), (3, 3, 3), (1, 3, 3)]


@pytest.mark.parametrize("rational", [False, True])
def test_bernstein_coefficients_of_det_j(rational):
    rng = np.random.default_rng(7)
    for degrees in DEGREES:
        net = _random_net(rng, degrees, rational)
        C, rat = folds.det_bernstein(net)
        assert rat == rational
        assert C.shape == tuple((4 if rational else 3) * d for d in degrees)
        xi = rng.random((60, 3))
        _, J = bezier_eval(net, xi)
        det = np.linalg.det(J)
        val = _bernstein_eval(C, xi)
        if rational:
            val = val / _bernstein_eval(net[..., 3], xi) ** 4       # C is of w^4 det J
        assert np.abs(val - det).max() <= 1e-10 * np.abs(det).max(), degrees


def _bmul(a, b):
    """Product of two trivariate Bernstein polynomials (coefficient arrays)."""
    def scale(shape):
        return np.einsum("i,j,k->ijk", *[comb(n - 1, np.arange(n)) for n in shape])
    out = convolve(a * scale(a.shape), b * scale(b.shape), method="direct")
    return out / scale(out.shape)


def _numpy_det_bernstein(net):
    """NumPy twin: Leibniz formula over permutations with Bernstein products."""
    w = net[..., 3]
    rational = np.ptp(w) > 1e-13 * w.max()
    H = np.moveaxis(net[..., :4], -1, 0)
    d = [H] if rational else []
    d += [(s - 1) * np.diff(H, axis=1 + a) for a, s in enumerate(net.shape[:3])]
    cols = range(4) if rational else range(3)
    total = 0
    for perm in itertools.permutations(cols):
        sign = np.linalg.det(np.eye(len(perm))[list(perm)])
        term = d[0][perm[0]]
        for row, c in enumerate(perm[1:], 1):
            term = _bmul(term, d[row][c])
        total = total + sign * term
    return -total if rational else total / w.flat[0] ** 3


def test_det_kernel_matches_numpy_twin():
    rng = np.random.default_rng(11)
    for rational in (False, True):
        for degrees in DEGREES:
            net = _random_net(rng, degrees, rational)
            C = folds.det_bernstein(net)[0]
            assert np.allclose(C, _numpy_det_bernstein(net), rtol=0, atol=1e-11 * np.abs(C).max())


def test_split_kernel_matches_evaluation():
    rng = np.random.default_rng(5)
    C = rng.standard_normal((4, 6, 3))
    xi = rng.random((40, 3))
    for axis in range(3):
        L, R = np.empty_like(C), np.empty_like(C)
        folds._split(C, axis, L, R)
        for half, H in ((0, L), (1, R)):
            g = xi.copy()
            g[:, axis] = 0.5 * (half + xi[:, axis])
            assert np.allclose(_bernstein_eval(H, xi), _bernstein_eval(C, g),
                               rtol=1e-13, atol=1e-13)


def test_screen_and_exact_kernels_against_dense_samples():
    rng = np.random.default_rng(2)
    grid = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 6)], indexing="ij"), -1).reshape(-1, 3)
    passed = 0
    for rational in (False, True):
        for degrees in DEGREES:
            nets = np.stack([_random_net(rng, degrees, rational, noise)
                             for noise in (0.005, 0.01, 0.03, 0.12)])
            E = len(nets)
            tabs = [bernstein(d, np.array([0.5]), derivatives=1)[:, 0] for d in degrees]
            ok, lo, hi, centre = np.empty(E, bool), np.empty(E), np.empty(E), np.empty(E)
            folds._screen_block(nets, *tabs, ok, lo, hi, centre)
            elo, ehi, smin, smax = np.empty(E), np.empty(E), np.empty(E), np.empty(E)
            folds._exact_block(nets, np.arange(E), elo, ehi, smin, smax)
            corners = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], float)
            for e in range(E):
                det = np.linalg.det(bezier_eval(nets[e], grid)[1])
                tol = 1e-12 * np.abs(det).max()
                cdet = np.linalg.det(bezier_eval(nets[e], np.full((1, 3), 0.5))[1])[0]
                assert centre[e] == pytest.approx(cdet, rel=1e-12)
                if ok[e]:
                    passed += 1
                    assert lo[e] - tol <= det.min() and det.max() <= hi[e] + tol
                    assert np.all(np.sign(det) == np.sign(cdet))
                assert elo[e] - tol <= det.min() and det.max() <= ehi[e] + tol
                corner = np.linalg.det(bezier_eval(nets[e], corners)[1])
                assert elo[e] <= smin[e] <= corner.min() + tol
                assert corner.max() - tol <= smax[e] <= ehi[e]
    assert passed >= 10


def test_perron_bound_and_refinement_kernel():
    rng = np.random.default_rng(4)
    for _ in range(50):
        B = rng.random((3, 3)) * (rng.random((3, 3)) < 0.7)
        rho = detj._perron_bound(B, np.empty(3))
        assert np.abs(np.linalg.eigvals(B)).max() <= rho * (1 + 1e-12) + 1e-300
        assert rho <= np.abs(B).sum(1).max() * (1 + 1e-12)
    net = np.concatenate([_cubic_in_u(1.0, -0.42, 0.16), np.ones((4, 2, 2, 1))], -1)
    fold, undecided, lo, hi, smin, smax = folds._refine_one(net, 1.0, 1e-9, 12)
    assert fold and not undecided and lo <= smin < 0
    net = np.concatenate([_cubic_in_u(3.0, -1.05, 0.4), np.ones((4, 2, 2, 1))], -1)
    fold, undecided, lo, hi, smin, smax = folds._refine_one(net, 1.0, 1e-9, 12)
    assert not fold and not undecided and 0 < lo <= 0.01773 and hi == pytest.approx(3.0)
