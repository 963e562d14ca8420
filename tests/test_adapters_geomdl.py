"""igavox.from_geomdl against geomdl's own evaluation (evaluate_single)."""

from __future__ import annotations

import numpy as np
import pytest

import igavox
from igavox.errors import ModelError
from igavox.spline.evaluate import evaluate_volume

geomdl = pytest.importorskip("geomdl")
from geomdl import BSpline, NURBS  # noqa: E402

DEGREES = (2, 1, 3)
SIZES = (5, 3, 6)      # distinct counts: a transposed ordering cannot pass


def knots(p: int, n: int, rng) -> list[float]:
    inner = np.sort(rng.random(n - p - 1))
    return [0.0] * (p + 1) + inner.tolist() + [1.0] * (p + 1)


def volume(rng, *, rational=False, dim=3, kv=None, points=None, weights=None):
    v = NURBS.Volume() if rational else BSpline.Volume()
    v.degree_u, v.degree_v, v.degree_w = DEGREES
    v.ctrlpts_size_u, v.ctrlpts_size_v, v.ctrlpts_size_w = SIZES
    n = int(np.prod(SIZES))
    pts = rng.random((n, dim)) if points is None else points
    if rational:
        w = 0.3 + 1.5 * rng.random(n) if weights is None else weights
        v.ctrlptsw = np.c_[pts * w[:, None], w].tolist()
    else:
        v.ctrlpts = pts.tolist()
    kv = kv or [knots(p, m, rng) for p, m in zip(DEGREES, SIZES)]
    v.knotvector_u, v.knotvector_v, v.knotvector_w = kv
    return v


def model_eval(model, patch, prm, values=None):
    p = model.patches[patch]
    vals = model.control_points(0) if values is None else values
    grid = model.patch_points(vals, patch)
    return evaluate_volume(p.knots, p.degrees, grid, prm, weights=p.weights)


def geomdl_eval(vol, prm):
    return np.array([vol.evaluate_single(q.tolist()) for q in prm])


@pytest.mark.parametrize("rational", [False, True])
def test_geometry_matches_evaluate_single(rational):
    rng = np.random.default_rng(1 + rational)
    vol = volume(rng, rational=rational)
    m = igavox.from_geomdl(vol)
    assert m.patches[0].degrees == DEGREES and m.patches[0].shape == SIZES
    assert m.rational == rational
    prm = rng.random((60, 3))
    assert np.abs(model_eval(m, 0, prm) - geomdl_eval(vol, prm)).max() <= 1e-10


def test_control_point_order_is_v_fastest_then_u_then_w():
    rng = np.random.default_rng(3)
    vol = volume(rng)
    m = igavox.from_geomdl(vol)
    nu, nv, nw = SIZES
    grid = m.patch_points(m.control_points(0), 0)
    flat = np.asarray(vol.ctrlpts)
    for i, j, k in [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (4, 2, 5), (3, 1, 2)]:
        assert np.array_equal(grid[i, j, k], flat[j + nv * (i + nu * k)])
    # the obvious reshape is other geometry: the evaluation test above can fail
    naive = flat.reshape(nu, nv, nw, 3)
    p = m.patches[0]
    prm = rng.random((30, 3))
    wrong = evaluate_volume(p.knots, p.degrees, naive, prm)
    assert np.abs(wrong - geomdl_eval(vol, prm)).max() > 1e-2


def test_rational_weights_follow_the_same_order():
    rng = np.random.default_rng(4)
    vol = volume(rng, rational=True)
    m = igavox.from_geomdl(vol)
    nu, nv, nw = SIZES
    w = np.asarray(vol.weights)
    assert not np.allclose(w, w[0])
    for i, j, k in [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (4, 2, 5)]:
        assert m.patches[0].weights[i, j, k] == pytest.approx(w[j + nv * (i + nu * k)],
                                                              rel=1e-15)
    # Euclidean control points (geomdl's ctrlpts), not the weighted ones
    grid = m.patch_points(m.control_points(0), 0)
    assert np.allclose(grid[2, 1, 3], np.asarray(vol.ctrlpts)[1 + nv * (2 + nu * 3)],
                       rtol=1e-14, atol=0)


def test_multipatch_time_series_and_fields():
    rng = np.random.default_rng(5)
    kv = [[knots(p, m, rng) for p, m in zip(DEGREES, SIZES)] for _ in range(2)]
    frames, temps = [], []
    for t in range(3):
        frames.append([volume(rng, rational=True, kv=kv[0],
                              weights=np.linspace(0.5, 2, int(np.prod(SIZES)))),
                       volume(rng, kv=kv[1])])
        # geomdl volumes have at least 3 coordinates: a vector field as volumes
        temps.append([volume(rng, rational=True, kv=kv[0],
                             weights=np.linspace(0.5, 2, int(np.prod(SIZES)))),
                      volume(rng, kv=kv[1])])
    # and a scalar field as arrays in geomdl's ctrlpts order
    vel = [[rng.random(int(np.prod(SIZES))) for _ in range(2)] for _ in range(3)]
    m = igavox.from_geomdl(frames, times=[0.0, 0.5, 1.0], time_unit="s", length_unit="mm",
                           fields={"T": {"values": temps, "units": "K"}, "v": vel})
    assert (m.n_frames, m.n_patches) == (3, 2)
    assert m.fields["T"].kind == "vector" and m.fields["T"].units == "K"
    assert m.fields["v"].kind == "scalar"
    assert m.metadata["time_unit"] == "s" and m.metadata["length_unit"] == "mm"
    prm = rng.random((25, 3))
    for t in range(3):
        for i in range(2):
            p = m.patches[i]
            x = evaluate_volume(p.knots, p.degrees, m.patch_points(m.control_points(t), i),
                                prm, weights=p.weights)
            assert np.abs(x - geomdl_eval(frames[t][i], prm)).max() <= 1e-10
            f = model_eval(m, i, prm, m.fields["T"].frame(t))
            assert np.abs(f - geomdl_eval(temps[t][i], prm)).max() <= 1e-10
            # arrays in geomdl order: a volume with them as ctrlpts is the truth
            ref = volume(rng, kv=kv[i], points=np.c_[vel[t][i], 0 * vel[t][i],
                                                     0 * vel[t][i]], rational=i == 0,
                         weights=np.linspace(0.5, 2, int(np.prod(SIZES))))
            g = model_eval(m, i, prm, m.fields["v"].frame(t))
            assert np.abs(g[:, 0] - geomdl_eval(ref, prm)[:, 0]).max() <= 1e-10


def test_what_cannot_be_represented_is_an_error():
    rng = np.random.default_rng(6)
    s = BSpline.Surface()
    s.degree_u = s.degree_v = 1
    s.ctrlpts_size_u = s.ctrlpts_size_v = 2
    s.ctrlpts = rng.random((4, 3)).tolist()
    s.knotvector_u = s.knotvector_v = [0, 0, 1, 1]
    with pytest.raises(ModelError, match="surface is not a volume"):
        igavox.from_geomdl(s)
    a, b = volume(rng), volume(rng)
    with pytest.raises(ModelError, match="frame 1: patch 0: topology differs"):
        igavox.from_geomdl([[a], [b]])
    unclamped = volume(rng, kv=[np.linspace(0, 1, m + p + 1).tolist()
                                for p, m in zip(DEGREES, SIZES)])
    with pytest.raises(ModelError, match="not open"):
        igavox.from_geomdl(unclamped)
    nurbs = volume(rng, rational=True)
    other_w = volume(rng, rational=True,
                     kv=[nurbs.knotvector_u, nurbs.knotvector_v, nurbs.knotvector_w])
    with pytest.raises(ModelError, match="differs from the geometry \\(weights\\)"):
        igavox.from_geomdl(nurbs, fields={"T": other_w})
    with pytest.raises(ModelError, match="2 components"):
        igavox.from_geomdl(a, fields={"q": [rng.random((int(np.prod(SIZES)), 2))]})
    in4d = volume(rng, dim=4, kv=[a.knotvector_u, a.knotvector_v, a.knotvector_w])
    with pytest.raises(ModelError, match="3-D space"):
        igavox.from_geomdl(in4d)
    with pytest.raises(ModelError, match="3 frames of values for 1"):
        igavox.from_geomdl(a, fields={"v": [[a], [a], [a]]})


def test_per_frame_control_points_in_geomdl_order():
    rng = np.random.default_rng(10)
    first = volume(rng, rational=True)
    kv = [first.knotvector_u, first.knotvector_v, first.knotvector_w]
    w = np.asarray(first.weights)
    pts = [np.asarray(first.ctrlpts)] + [rng.random((int(np.prod(SIZES)), 3)) for _ in range(2)]
    m = igavox.from_geomdl(first, control_points=pts)
    assert m.n_frames == 3
    prm = rng.random((30, 3))
    for t in range(3):
        ref = volume(rng, rational=True, kv=kv, points=pts[t], weights=w)
        p = m.patches[0]
        x = evaluate_volume(p.knots, p.degrees, m.patch_points(m.control_points(t), 0), prm,
                            weights=p.weights)
        assert np.abs(x - geomdl_eval(ref, prm)).max() <= 1e-10
    with pytest.raises(ModelError, match="control points have 4 coordinates"):
        igavox.from_geomdl(first, control_points=[rng.random((int(np.prod(SIZES)), 4))])
    with pytest.raises(ModelError, match="give one frame of objects"):
        igavox.from_geomdl([[first], [first]], control_points=pts)
