"""igavox.from_splinepy against splinepy's own evaluation (Spline.evaluate)."""

from __future__ import annotations

import numpy as np
import pytest

import igavox
from igavox.errors import ModelError
from igavox.spline.evaluate import evaluate_volume

splinepy = pytest.importorskip("splinepy")

DEGREES = [2, 1, 3]
KNOTS = [[0, 0, 0, 0.3, 0.7, 1, 1, 1], [0, 0, 0.4, 1, 1], [0, 0, 0, 0, 0.5, 0.5, 1, 1, 1, 1]]
N_BSPLINE = 5 * 3 * 6
N_BEZIER = 3 * 2 * 4


def make(kind, rng, dim=3, weights=None):
    if kind == "BSpline":
        return splinepy.BSpline(degrees=DEGREES, knot_vectors=KNOTS,
                                control_points=rng.random((N_BSPLINE, dim)))
    if kind == "NURBS":
        w = 0.3 + rng.random((N_BSPLINE, 1)) if weights is None else weights
        return splinepy.NURBS(degrees=DEGREES, knot_vectors=KNOTS,
                              control_points=rng.random((N_BSPLINE, dim)), weights=w)
    if kind == "Bezier":
        return splinepy.Bezier(degrees=DEGREES, control_points=rng.random((N_BEZIER, dim)))
    w = 0.3 + rng.random((N_BEZIER, 1)) if weights is None else weights
    return splinepy.RationalBezier(degrees=DEGREES, control_points=rng.random((N_BEZIER, dim)),
                                   weights=w)


def evaluate(model, patch, prm, values=None, frame=0):
    p = model.patches[patch]
    vals = model.control_points(frame) if values is None else values
    return evaluate_volume(p.knots, p.degrees, model.patch_points(vals, patch), prm,
                           weights=p.weights)


@pytest.mark.parametrize("kind", ["BSpline", "NURBS", "Bezier", "RationalBezier"])
def test_geometry_and_field_match_splinepy_evaluate(kind):
    rng = np.random.default_rng(len(kind))
    geo = make(kind, rng)
    w = geo.weights if geo.is_rational else None
    fld = make(kind, rng, dim=1, weights=w)
    m = igavox.from_splinepy(geo, fields={"T": {"values": fld, "units": "K"}},
                             time_unit="ms", length_unit="m")
    assert m.rational == geo.is_rational
    assert m.patches[0].degrees == tuple(DEGREES)
    assert m.metadata["time_unit"] == "ms" and m.fields["T"].units == "K"
    prm = rng.random((80, 3))
    assert np.abs(evaluate(m, 0, prm) - geo.evaluate(prm)).max() <= 1e-10
    f = evaluate(m, 0, prm, m.fields["T"].frame(0))
    assert np.abs(f - fld.evaluate(prm)).max() <= 1e-10


def test_order_first_direction_fastest_and_weights():
    rng = np.random.default_rng(7)
    geo = make("NURBS", rng)
    m = igavox.from_splinepy(geo)
    nu, nv, _ = m.patches[0].shape
    grid = m.patch_points(m.control_points(0), 0)
    cps, w = np.asarray(geo.control_points), np.asarray(geo.weights)[:, 0]
    for i, j, k in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (4, 2, 5), (2, 1, 3)]:
        r = i + nu * (j + nv * k)
        assert np.array_equal(grid[i, j, k], cps[r])
        assert m.patches[0].weights[i, j, k] == w[r]


def test_multipatch_series_with_array_fields():
    rng = np.random.default_rng(8)
    frames = [splinepy.Multipatch(splines=[make("BSpline", rng), make("Bezier", rng)])
              for _ in range(3)]
    coef = [[rng.random((N_BSPLINE, 3)), rng.random((N_BEZIER, 3))] for _ in range(3)]
    m = igavox.from_splinepy(frames, times=[0, 1, 3], fields={"u": coef})
    assert (m.n_frames, m.n_patches) == (3, 2) and m.fields["u"].kind == "vector"
    prm = rng.random((30, 3))
    for t in range(3):
        for i, ref in enumerate(frames[t].patches):
            assert np.abs(evaluate(m, i, prm, frame=t) - ref.evaluate(prm)).max() <= 1e-10
            truth = type(ref)(**{**ref.todict(), "control_points": coef[t][i]})
            got = evaluate(m, i, prm, m.fields["u"].frame(t))
            assert np.abs(got - truth.evaluate(prm)).max() <= 1e-10


def test_what_cannot_be_represented_is_an_error():
    rng = np.random.default_rng(9)
    surf = splinepy.BSpline(degrees=[1, 1], knot_vectors=[[0, 0, 1, 1]] * 2,
                            control_points=rng.random((4, 3)))
    with pytest.raises(ModelError, match="2 parametric dimensions"):
        igavox.from_splinepy(surf)
    geo = make("NURBS", rng)
    with pytest.raises(ModelError, match="differs from the geometry \\(weights\\)"):
        igavox.from_splinepy(geo, fields={"T": make("NURBS", rng, dim=1)})
    with pytest.raises(ModelError, match="B-spline vs NURBS"):
        igavox.from_splinepy([[make("BSpline", rng)], [make("NURBS", rng)]])
    with pytest.raises(ModelError, match="in 2-D space"):
        igavox.from_splinepy(make("BSpline", rng, dim=2))
    with pytest.raises(ModelError, match="field 'T': patch 0: differs from the geometry"):
        igavox.from_splinepy(make("BSpline", rng), fields={"T": make("Bezier", rng, dim=1)})


def test_per_frame_control_points_in_splinepy_order():
    rng = np.random.default_rng(11)
    geo = make("BSpline", rng)
    pts = [rng.random((N_BSPLINE, 3)) for _ in range(4)]
    m = igavox.from_splinepy(geo, control_points=pts, times=[0, 1, 2, 4])
    prm = rng.random((30, 3))
    for t in range(4):
        ref = splinepy.BSpline(degrees=DEGREES, knot_vectors=KNOTS, control_points=pts[t])
        assert np.abs(evaluate(m, 0, prm, frame=t) - ref.evaluate(prm)).max() <= 1e-10
