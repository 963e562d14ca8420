"""Tricubic Hermite to Bézier is exact (the Hermite basis is the independent truth)."""

import numpy as np

from igavox.builder import from_hermite
from igavox.spline.evaluate import evaluate_bezier
from igavox.spline.hermite import evaluate_hermite, hermite_basis, hermite_to_bezier


def test_1d_basis_interpolates_values_and_derivatives():
    h = hermite_basis(np.array([0.0, 1.0]))
    assert np.allclose(h, [[1, 0, 0, 0], [0, 0, 1, 0]])
    eps = 1e-6
    d = (hermite_basis(np.array([eps, 1.0])) - hermite_basis(np.array([0.0, 1 - eps]))) / eps
    assert np.allclose(d[0], [0, 1, 0, 0], atol=1e-5)
    assert np.allclose(d[1], [0, 0, 0, 1], atol=1e-5)


def _random_element(rng, C=3):
    return rng.normal(size=(8, 8, C)), rng.uniform(0.2, 3.0, size=(8, 8))


def test_bezier_equals_hermite_at_random_points():
    rng = np.random.default_rng(42)
    for _ in range(20):
        x, s = _random_element(rng, C=4)
        xi = rng.random((200, 3))
        bez = hermite_to_bezier(x, s)  # (4, 4, 4, C)
        net = np.concatenate([bez, np.ones(bez.shape[:3] + (1,))], axis=-1)[None]
        got = evaluate_bezier(net, xi)
        want = evaluate_hermite(x, xi, s)
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()


def test_collapsed_apex_element_has_no_nan():
    rng = np.random.default_rng(1)
    x, s = _random_element(rng)
    x[1] = x[0]  # nodes 0 and 1 coincide: xi1 edge collapsed
    x[3] = x[2]
    x[1, 1] = x[0, 1] = 0.0  # no derivative along the collapsed edge
    s[1] = s[0]
    bez = hermite_to_bezier(x, s)
    assert np.isfinite(bez).all()
    assert np.allclose(bez[:, 0, 0], bez[0, 0, 0])  # the collapsed edge is a point


def test_from_hermite_model_and_fields():
    rng = np.random.default_rng(3)
    T, E = 2, 3
    vals = rng.normal(size=(T, E, 8, 8, 3))
    sf = rng.uniform(0.5, 2.0, size=(E, 8, 8))
    fvals = rng.normal(size=(T, E, 8, 8, 1))
    m = from_hermite(element_values=vals, scale_factors=sf,
                                    fields={"p": {"values": fvals, "kind": "scalar"}})
    assert (m.n_patches, m.n_frames, m.n_elements) == (E, T, E)
    xi = rng.random((50, 3))
    for t in range(T):
        pts = m.control_points(t)
        f = m.fields["p"].frame(t)
        for e in range(E):
            net = np.concatenate([pts[e * 64:(e + 1) * 64], f[e * 64:(e + 1) * 64],
                                  np.ones((64, 1))], 1).reshape(1, 4, 4, 4, 5)
            got = evaluate_bezier(net, xi)
            want = evaluate_hermite(np.concatenate([vals[t, e], fvals[t, e]], -1), xi, sf[e])
            assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
