"""igavox.from_nutils against nutils' own evaluation (topology.locate + Sample.eval)."""

from __future__ import annotations

import numpy as np
import pytest

import igavox
from igavox.errors import ModelError
from igavox.spline.evaluate import evaluate_volume

pytest.importorskip("nutils")
from nutils import mesh  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def evaluate(model, patch, prm, values=None, frame=0):
    p = model.patches[patch]
    vals = model.control_points(frame) if values is None else values
    return evaluate_volume(p.knots, p.degrees, model.patch_points(vals, patch), prm,
                           weights=p.weights)


def nutils_at(topo, where_geom, points, func):
    """nutils' value of ``func`` at ``points`` of ``where_geom`` (located by nutils)."""
    sample = topo.locate(where_geom, points, tol=1e-13, eps=1e-10)
    return sample.eval(func)


def random_inside(lo, hi, n, rng):
    return lo + (hi - lo) * rng.random((n, 3))


def test_structured_nonuniform_knots_anisotropic_degrees():
    rng = np.random.default_rng(1)
    kv = [np.array([0, 0.2, 0.9, 1.5]), np.array([0, 1, 3.0]),
          np.array([0.0, 0.5, 0.7, 1.0, 2.0])]
    mult = [None, None, [4, 2, 1, 2, 4]]   # C^1 and C^2 and C^1 joints in w
    degree = [1, 2, 3]
    # the mesh geometry maps element-local coordinates to the knot values, so nutils
    # can locate parameters; the spline basis is defined on the same knots
    topo, param = mesh.rectilinear(kv)
    basis = topo.basis("spline", degree=degree, knotvalues=kv, knotmultiplicities=mult)
    n = basis.shape[0]
    geo = rng.random((n, 3))
    temps = [rng.random(n) for _ in range(3)]
    m = igavox.from_nutils(topo, geo, degree=degree, knotvalues=kv, knotmultiplicities=mult,
                           basis=basis, fields={"T": temps}, times=[0, 1, 2],
                           time_unit="s")
    assert m.patches[0].degrees == (1, 2, 3) and m.n_frames == 3
    assert m.patches[0].n_control_points == n   # same space, same dimension
    prm = random_inside(np.array([0, 0, 0]), np.array([1.5, 3, 2]), 60, rng)
    x = nutils_at(topo, param, prm, basis @ geo)
    assert np.abs(evaluate(m, 0, prm) - x).max() <= 1e-10
    for t in range(3):
        f = nutils_at(topo, param, prm, basis @ temps[t])
        got = evaluate(m, 0, prm, m.fields["T"].frame(t))[:, 0]
        assert np.abs(got - f).max() <= 1e-10


def test_functions_and_multipatch():
    rng = np.random.default_rng(2)
    verts = [[i, j, k] for i in range(3) for j in range(2) for k in range(2)]
    patches = [[0, 1, 2, 3, 4, 5, 6, 7], [4, 5, 6, 7, 8, 9, 10, 11]]
    topo, param = mesh.multipatch(patches=patches, patchverts=verts, nelems=2)
    basis = topo.basis("spline", degree=2)
    n = basis.shape[0]
    geo = param + basis @ (0.1 * rng.random((n, 3)))      # functions, not coefficients
    vel = basis @ rng.random((n, 3))
    m = igavox.from_nutils(topo, geo, degree=2, fields={"v": [vel]})
    assert m.n_patches == 2
    for i in range(2):
        # a patch's parameters: [0, 2]^3 in index space, param = origin + u / 2
        prm = random_inside(np.zeros(3), np.full(3, 2.0), 40, rng)
        pts = np.array([i, 0, 0]) + prm / 2
        x = nutils_at(topo, param, pts, geo)
        assert np.abs(evaluate(m, i, prm) - x).max() <= 1e-10
        v = nutils_at(topo, param, pts, vel)
        assert np.abs(evaluate(m, i, prm, m.fields["v"].frame(0)) - v).max() <= 1e-10
    # the coefficients give the same model as the functions
    c = igavox.from_nutils(topo, _coeffs(topo, basis, geo, param), degree=2)
    assert np.abs(c.control_points(0) - m.control_points(0)).max() <= 1e-10


def _coeffs(topo, basis, func, param):
    from nutils import function
    J = function.J(param)
    M = topo.integrate(basis[:, None] * basis[None, :] * J, degree=6, legacy=False)
    b = topo.integrate(basis[:, None] * func[None, :] * J, degree=6, legacy=False)
    return np.linalg.solve(M, b)


def test_what_cannot_be_represented_is_an_error():
    rng = np.random.default_rng(3)
    topo, param = mesh.rectilinear([np.arange(3.0)] * 3)
    with pytest.raises(ModelError, match="HierarchicalTopology"):
        igavox.from_nutils(topo.refined_by([0]), param, degree=2)
    t2, p2 = mesh.rectilinear([np.arange(3.0)] * 2)
    with pytest.raises(ModelError, match="2-D nutils topology"):
        igavox.from_nutils(t2, p2, degree=2)
    lagrange = topo.basis("std", degree=2)          # C0: kinks a spline cannot have
    with pytest.raises(ModelError, match="not in the patch's B-spline space"):
        igavox.from_nutils(topo, lagrange @ rng.random((lagrange.shape[0], 3)), degree=2)
    cubic = topo.basis("spline", degree=3)
    with pytest.raises(ModelError, match="not in the patch's B-spline space"):
        igavox.from_nutils(topo, cubic @ rng.random((cubic.shape[0], 3)), degree=2)
    nonuniform, pn = mesh.rectilinear([np.array([0, 0.3, 1.0])] * 3)
    with pytest.raises(ModelError, match="not in the patch's B-spline space"):
        igavox.from_nutils(nonuniform, pn, degree=2)   # kinked map in index space
    basis = topo.basis("spline", degree=2)
    geo = rng.random((basis.shape[0], 3))
    with pytest.raises(ModelError, match="3 frames of values for 2 frames|2 geometry frames"):
        igavox.from_nutils(topo, [geo, geo], degree=2, fields={"T": [geo[:, 0]] * 3})
    with pytest.raises(ModelError, match="the basis has"):
        igavox.from_nutils(topo, geo[:-1], degree=2)
    one = igavox.from_nutils(topo, geo, degree=2, fields={"T": geo[:, 0], "v": geo})
    assert one.n_frames == 1 and one.fields["v"].kind == "vector"
    assert np.array_equal(one.fields["v"].frame(0), one.control_points(0))
    verts = [[i, j, k] for i in range(3) for j in range(2) for k in range(2)]
    mp, mparam = mesh.multipatch(patches=[[0, 1, 2, 3, 4, 5, 6, 7],
                                          [4, 5, 6, 7, 8, 9, 10, 11]],
                                 patchverts=verts, nelems=2)
    with pytest.raises(ModelError, match="structured topologies only"):
        igavox.from_nutils(mp, mparam, degree=2, knotvalues=[[0, 1, 2]] * 3)
