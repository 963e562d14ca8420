"""Knot insertion and refinement leave B-spline and NURBS volumes unchanged."""

import numpy as np
import pytest

from igavox.model import Patch
from igavox.spline.evaluate import evaluate_bezier, evaluate_volume, homogeneous
from igavox.spline.refine import (insert_knot, refine_knots, refine_patch, refine_volume,
                                  refinement_matrix, subdivision_knots)

RNG_SEED = 20221


def _random_volume(rng, degrees, interior, rational):
    knots = []
    for p, ks in zip(degrees, interior):
        knots.append(np.r_[np.zeros(p + 1), np.sort(ks), np.ones(p + 1)])
    shape = tuple(len(k) - p - 1 for k, p in zip(knots, degrees))
    # a perturbed grid, so the map is a genuine (non-folded) volume
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in shape], indexing="ij"), -1)
    P = 3.0 * g + 0.05 * rng.normal(size=shape + (3,))
    W = rng.uniform(0.4, 2.5, size=shape) if rational else None
    return tuple(knots), P, W


CASES = [
    ((2, 2, 2), ([0.5], [], [0.3, 0.3]), True),
    ((3, 1, 2), ([0.25, 0.6], [0.5], [0.7]), True),
    ((1, 3, 4), ([0.2, 0.4], [], [0.5, 0.5, 0.5]), False),
    ((3, 3, 3), ([], [0.5], []), False),
]


@pytest.mark.parametrize("degrees,interior,rational", CASES)
def test_refine_volume_keeps_the_map(degrees, interior, rational):
    rng = np.random.default_rng(RNG_SEED)
    knots, P, W = _random_volume(rng, degrees, interior, rational)
    new = []
    for p, k in zip(degrees, knots):
        x = list(rng.uniform(0.01, 0.99, size=3)) + [0.5] * 1
        # respect the multiplicity limit
        allk = list(k[p + 1: -p - 1])
        keep = [v for v in x if allk.count(v) + x.count(v) <= p]
        new.append(np.array(keep))
    k2, P2, W2 = refine_volume(knots, degrees, P, new, weights=W)
    assert [len(a) for a in k2] == [len(a) + len(b) for a, b in zip(knots, new)]
    assert P2.shape[:3] == tuple(len(a) - p - 1 for a, p in zip(k2, degrees))
    prm = rng.uniform(0, 1, size=(2000, 3))
    prm[:8] = np.array([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 0, 0.3],
                        [0.3, 0.7, 0.5], [0.25, 0.6, 0.7], [0.2, 0.4, 0.5], [1, 1, 0]])
    x0, j0 = evaluate_volume(knots, degrees, P, prm, weights=W, derivatives=True)
    x1, j1 = evaluate_volume(k2, degrees, P2, prm, weights=W2, derivatives=True)
    scale = np.abs(x0).max()
    assert np.abs(x1 - x0).max() <= 1e-12 * scale
    assert np.abs(j1 - j0).max() <= 1e-11 * np.abs(j0).max()
    if rational:
        assert W2 is not None and np.all(W2 > 0)


def test_a51_equals_a54_and_matrix():
    rng = np.random.default_rng(RNG_SEED + 1)
    U = np.r_[np.zeros(4), 0.3, 0.3, 0.7, np.ones(4)]
    Pw = rng.normal(size=(len(U) - 4, 2, 4))           # extra axis: vectorization
    for u, r in [(0.3, 1), (0.5, 3), (0.7, 2), (0.05, 1), (0.95, 3)]:
        ka, qa = insert_knot(U, 3, Pw, u, r, axis=0)
        kb, qb = refine_knots(U, 3, Pw, [u] * r, axis=0)
        np.testing.assert_array_equal(ka, kb)
        np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-14)
        assert np.count_nonzero(ka == u) == np.count_nonzero(U == u) + r
        assert np.all(np.diff(ka) >= 0)
    X = [0.1, 0.3, 0.5, 0.5, 0.9]
    Ub, R = refinement_matrix(U, 3, X)
    kb, qb = refine_knots(U, 3, Pw, X)
    np.testing.assert_array_equal(Ub, kb)
    np.testing.assert_allclose(np.einsum("ab,bxy->axy", R, Pw), qb, atol=1e-14)
    np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-14)   # partition of unity
    assert np.all(R >= -1e-15)                                    # convex combinations


def test_insert_along_other_axes():
    rng = np.random.default_rng(RNG_SEED + 2)
    U = np.r_[np.zeros(3), 0.5, np.ones(3)]
    a = rng.normal(size=(3, 4, 5))
    k0, r0 = refine_knots(U, 2, a, [0.2, 0.8], axis=1)
    k1, r1 = refine_knots(U, 2, np.moveaxis(a, 1, 0), [0.2, 0.8], axis=0)
    np.testing.assert_array_equal(r0, np.moveaxis(r1, 0, 1))
    assert r0.shape == (3, 6, 5)


def test_invalid_insertions_are_rejected():
    U = np.r_[np.zeros(3), 0.5, np.ones(3)]
    P = np.zeros((4, 3))
    with pytest.raises(ValueError, match="inside the domain"):
        refine_knots(U, 2, P, [1.0])
    with pytest.raises(ValueError, match="inside the domain"):
        insert_knot(U, 2, P, -0.1)
    with pytest.raises(ValueError, match="repeat"):
        refine_knots(U, 2, P, [0.5, 0.5])
    with pytest.raises(ValueError, match="control values"):
        refine_knots(U, 2, np.zeros((5, 3)), [0.2])


def test_no_insertion_is_a_copy():
    U = np.r_[np.zeros(3), np.ones(3)]
    P = np.arange(9.0).reshape(3, 3)
    k, Q = refine_knots(U, 2, P, [])
    np.testing.assert_array_equal(Q, P)
    Q[0, 0] = 99
    assert P[0, 0] == 0


def test_subdivision_and_bezier_decomposition():
    """Full-multiplicity insertion gives Bézier elements that evaluate to the same map."""
    rng = np.random.default_rng(RNG_SEED + 3)
    degrees = (2, 3, 2)
    knots, P, W = _random_volume(rng, degrees, ([0.4], [0.5], [0.25, 0.6]), True)
    sub = [subdivision_knots(k, p, 2) for k, p in zip(knots, degrees)]
    patch = Patch(degrees=degrees, knots=knots, weights=W)
    fine, _ = refine_patch(patch, P, new_knots=tuple(sub))
    assert fine.element_shape == tuple(2 * e for e in patch.element_shape)
    # Bézier decomposition: every interior breakpoint to multiplicity p
    full = []
    for k, p in zip(knots, degrees):
        brk = np.unique(k[p + 1: -p - 1])
        full.append(np.concatenate([np.full(p - np.count_nonzero(k == b), b) for b in brk])
                    if brk.size else np.zeros(0))
    kb, Pb, Wb = refine_volume(knots, degrees, P, full, weights=W)
    h = homogeneous(Pb, Wb)
    prm = rng.uniform(0, 1, size=(500, 3))
    ref = evaluate_volume(knots, degrees, P, prm, weights=W)
    out = np.empty_like(ref)
    loc = np.empty_like(prm)
    el = []
    for d in range(3):
        p = degrees[d]
        brk = np.unique(kb[d])
        s = np.clip(np.searchsorted(brk, prm[:, d], side="right") - 1, 0, len(brk) - 2)
        loc[:, d] = (prm[:, d] - brk[s]) / (brk[s + 1] - brk[s])
        el.append(s * p)               # first control index of Bézier element s
    for m in range(len(prm)):
        i, j, k = (e[m] for e in el)
        blk = h[i:i + degrees[0] + 1, j:j + degrees[1] + 1, k:k + degrees[2] + 1]
        out[m] = evaluate_bezier(blk[None], loc[m:m + 1])[0]
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_refine_patch_frames_and_polynomial():
    rng = np.random.default_rng(RNG_SEED + 4)
    knots, P, _ = _random_volume(rng, (2, 2, 1), ([0.5], [], []), False)
    frames = np.stack([P, 2 * P + 1, P ** 2])           # (T, nu, nv, nw, 3)
    patch = Patch(degrees=(2, 2, 1), knots=knots, name="p")
    fine, F = refine_patch(patch, frames, subdivide=(3, 2, 4))
    assert fine.weights is None and fine.name == "p"
    assert fine.element_shape == (6, 2, 4)
    prm = rng.uniform(0, 1, size=(300, 3))
    for t in range(3):
        a = evaluate_volume(knots, (2, 2, 1), frames[t], prm)
        b = evaluate_volume(fine.knots, (2, 2, 1), F[t], prm)
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()
    with pytest.raises(ValueError):
        subdivision_knots(knots[0], 2, 0)
