"""Demo models against their analytic truth.

Volumes are checked with an independent Gauss quadrature of |det J| written
here (tensor Gauss-Legendre points on every knot span, evaluated with
``evaluate_volume(..., derivatives=True)``).
"""

import hashlib
import math

import numpy as np
import pytest

import igavox.demos as demos
from igavox.builder import from_hermite
from igavox.demos import aorta, heart, shapes
from igavox.spline.basis import gauss_legendre
from igavox.spline.evaluate import evaluate_volume
from igavox.spline.refine import refine_patch

SHAPES = ("cube", "cylinder_shell", "torus_section", "twisted_bar")


# ------------------------------------------------------------------ helpers
def quad_volume(model, frame=0, n=4):
    """Volume of one frame: n^3 Gauss points per knot-span cell, |det J|."""
    pts = model.control_points(frame)
    g, gw = gauss_legendre(n)
    total = 0.0
    for i, p in enumerate(model.patches):
        prm, wts = [], []
        for d in range(3):
            brk = np.unique(p.knots[d])
            h = np.diff(brk)
            prm.append((brk[:-1, None] + h[:, None] * g[None]).reshape(-1))
            wts.append((h[:, None] * gw[None]).reshape(-1))
        P = np.stack(np.meshgrid(*prm, indexing="ij"), -1).reshape(-1, 3)
        W = np.einsum("i,j,k->ijk", *wts).reshape(-1)
        _, J = evaluate_volume(p.knots, p.degrees, model.patch_points(pts, i), P,
                               weights=p.weights, derivatives=True)
        total += float(np.sum(W * np.abs(np.linalg.det(J))))
    return total


def evaluate(model, patch, params, frame=0, field=None):
    p = model.patches[patch]
    vals = model.control_points(frame) if field is None else model.fields[field].frame(frame)
    return evaluate_volume(p.knots, p.degrees, model.patch_points(vals, patch), params,
                           weights=p.weights)


def _digest(a):
    a = np.ascontiguousarray(a)
    return a.shape, a.dtype.str, hashlib.sha256(memoryview(a).cast("B")).hexdigest()


def assert_same_model(a, b):
    """Bitwise equality of topology, frames, times and fields."""
    assert a.n_patches == b.n_patches and a.n_frames == b.n_frames
    for p, q in zip(a.patches, b.patches):
        assert p.same_topology(q)
    assert _digest(a.frames) == _digest(b.frames)
    np.testing.assert_array_equal(a.times, b.times)
    assert list(a.fields) == list(b.fields)
    for name in a.fields:
        assert _digest(a.fields[name].values) == _digest(b.fields[name].values)


# ------------------------------------------------------------------ registry
def test_registry_entries_resolve():
    for name in SHAPES + ("heart", "aorta"):
        mod, func = demos.DEMOS[name][0].split(":")
        assert callable(getattr({"shapes": shapes, "heart": heart, "aorta": aorta}[mod], func))
    m = demos.build("cube", n_frames=2)
    assert m.metadata["demo"] == "cube" and m.n_frames == 2


# -------------------------------------------------------------------- shapes
@pytest.mark.parametrize("name", SHAPES)
def test_shapes_are_deterministic(name):
    assert_same_model(demos.build(name, refine=2), demos.build(name, refine=2))


@pytest.mark.parametrize("name", ["cube", "twisted_bar"])
@pytest.mark.parametrize("refine", [1, 2, (1, 3, 2)])
def test_polynomial_shape_volumes(name, refine):
    m = demos.build(name, refine=refine, n_frames=5)
    exact = shapes.exact_volume(name, n_frames=5)
    assert len(set(np.round(exact, 12))) == 5          # the frames really differ
    for t in range(5):
        # det J is polynomial of degree <= 6 per direction: 4 points are exact
        assert quad_volume(m, t, 4) == pytest.approx(exact[t], rel=1e-10)


@pytest.mark.parametrize("name", ["cylinder_shell", "torus_section"])
@pytest.mark.parametrize("refine", [1, 2])
def test_rational_shape_volumes(name, refine):
    """det J is rational: Gauss converges geometrically, round-off at 12 points.

    Measured on refine=1: relative error 9e-5 (3 points), 6e-9 (6), 1e-11 (8);
    12 points reach 1e-14, so 1e-12 is a safe bound that still catches any
    geometric error (a wrong weight changes the volume at the 1e-3 level).
    """
    m = demos.build(name, refine=refine, n_frames=3)
    exact = shapes.exact_volume(name, n_frames=3)
    coarse = abs(quad_volume(m, 0, 3) / exact[0] - 1)
    for t in range(3):
        err = abs(quad_volume(m, t, 12) / exact[t] - 1)
        assert err < 1e-12
    assert coarse > 1e3 * err                          # the integrand is not polynomial


@pytest.mark.parametrize("angle", [45.0, 180.0, 270.0, 360.0])
def test_cylinder_shell_angles_and_circles(angle):
    o = dict(inner_radius=0.3, outer_radius=1.2, height=0.7, angle=angle, n_frames=1)
    m = shapes.cylinder_shell(**o)
    assert quad_volume(m, 0, 12) == pytest.approx(shapes.cylinder_shell_volume(**o)[0],
                                                  rel=1e-12)
    rng = np.random.default_rng(3)
    prm = rng.uniform(0, 1, (200, 3))
    for u, r in ((0.0, 0.3), (1.0, 1.2)):
        prm[:, 0] = u
        x = evaluate(m, 0, prm)
        np.testing.assert_allclose(np.hypot(x[:, 0], x[:, 1]), r, rtol=1e-14)
        np.testing.assert_allclose(x[:, 2], 0.7 * prm[:, 2], atol=1e-15)
    end = evaluate(m, 0, [[1, 1.0, 0]])[0]
    a = math.radians(angle)
    np.testing.assert_allclose(end, [1.2 * math.cos(a), 1.2 * math.sin(a), 0], atol=1e-15)
    if angle == 360.0:                                  # closed: first row == last row
        P = m.patch_points(m.control_points(0), 0)
        np.testing.assert_array_equal(P[:, 0], P[:, -1])


def test_torus_tube_is_circular():
    o = dict(major_radius=3.0, minor_radius=0.8, inner_radius=0.2, angle=120.0, n_frames=1)
    m = shapes.torus_section(**o, refine=2)
    assert quad_volume(m, 0, 12) == pytest.approx(shapes.torus_section_volume(**o)[0],
                                                  rel=1e-12)
    rng = np.random.default_rng(4)
    prm = rng.uniform(0, 1, (300, 3))
    for u, a in ((1.0, 0.8), (0.0, 0.2)):
        prm[:, 0] = u
        x = evaluate(m, 0, prm)
        rho = np.hypot(x[:, 0], x[:, 1])
        np.testing.assert_allclose(np.hypot(rho - 3.0, x[:, 2]), a, rtol=1e-13)


def test_twisted_bar_volume_is_not_the_untwisted_one():
    o = dict(width=0.5, length=3.0, twist=120.0, segments=3, n_frames=1)
    v = shapes.twisted_bar_volume(**o)[0]
    assert abs(v / (0.5 ** 2 * 3.0) - 1) > 1e-4          # c^2 + s^2 != 1
    assert quad_volume(shapes.twisted_bar(**o), 0, 4) == pytest.approx(v, rel=1e-12)
    untwisted = shapes.twisted_bar_volume(**{**o, "twist": 0.0})[0]
    assert untwisted == pytest.approx(0.5 ** 2 * 3.0, rel=1e-14)


@pytest.mark.parametrize("name", SHAPES)
def test_shape_refinement_keeps_geometry_and_fields(name):
    a, b = demos.build(name, n_frames=3), demos.build(name, n_frames=3, refine=3)
    assert b.n_elements == 27 * a.n_elements
    prm = np.random.default_rng(5).uniform(0, 1, (400, 3))
    for t in (0, 2):
        xa, xb = evaluate(a, 0, prm, t), evaluate(b, 0, prm, t)
        np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-12 * np.abs(xa).max())
        # affine fields are reproduced exactly: position = geometry,
        # height = reference z of the material point
        np.testing.assert_allclose(evaluate(b, 0, prm, t, "position"), xb, atol=1e-12)
        np.testing.assert_allclose(evaluate(b, 0, prm, t, "height")[:, 0],
                                   evaluate(b, 0, prm, 0)[:, 2], atol=1e-12)


def test_shape_motion_and_options():
    A, b = shapes.motion(4)
    np.testing.assert_allclose(A[0], np.eye(3), atol=0)
    s = 1.0
    assert np.linalg.det(A[-1]) == pytest.approx((1 + 0.3 * s) * (1 - 0.2 * s))
    m = shapes.cube(n_frames=4)
    np.testing.assert_allclose(m.control_points(3),
                               m.control_points(0) @ A[3].T + b[3], atol=1e-15)
    static = shapes.cube(n_frames=3, amplitude=0.0)
    np.testing.assert_array_equal(static.control_points(2), static.control_points(0))
    for bad in (dict(n_frames=0), dict(refine=0)):
        with pytest.raises(ValueError):
            shapes.cube(**bad)
    with pytest.raises(ValueError):
        shapes.cylinder_shell(inner_radius=2.0, outer_radius=1.0)
    with pytest.raises(ValueError):
        shapes.torus_section(angle=400.0)


# --------------------------------------------------------------------- heart
@pytest.fixture(scope="module")
def heart_model():
    return heart.build()


def _corner_derivatives(ctrl):
    """Hermite derivatives at the 8 corners of cubic Bézier elements (EX order).

    ``ctrl``: (..., 4, 4, 4, 3).  At corner ``(i, j, k)`` the mixed derivative
    with respect to the directions in ``D`` is ``3^|D|`` times the forward
    (or backward) difference of the control points.
    """
    out = np.empty(ctrl.shape[:-4] + (8, 8, 3))
    for n in range(8):
        c = [(n >> d) & 1 for d in range(3)]
        for D in range(8):
            acc = 0.0
            for off in range(8):
                o = [(off >> d) & 1 for d in range(3)]
                if any(o[d] and not (D >> d) & 1 for d in range(3)):
                    continue
                idx = [3 - o[d] if c[d] else o[d] for d in range(3)]
                sign = (-1) ** sum(1 - o[d] for d in range(3) if (D >> d) & 1)
                sign *= (-1) ** sum(c[d] for d in range(3) if (D >> d) & 1)
                acc = acc + sign * ctrl[..., idx[0], idx[1], idx[2], :]
            out[..., n, D, :] = 3.0 ** bin(D).count("1") * acc
    return out


def test_heart_counts(heart_model):
    m = heart_model
    assert m.n_patches == 162 and m.n_elements == 162 and m.n_frames == 200
    assert all(p.degrees == (3, 3, 3) for p in m.patches)
    assert m.n_faces == 972
    assert np.all(np.diff(m.times) > 0) and m.times[-1] < 1.0
    st = m.fields["strain"]
    assert st.kind == "tensor" and st.units == "1" and st.location == "gauss_points"
    g, _ = gauss_legendre(3)
    for gp in st.gauss_points:
        np.testing.assert_allclose(gp, g, atol=0)
    assert st.frame(5).shape == (162, 27, 6)


def test_heart_apex_is_collapsed(heart_model):
    m = heart_model
    col = set(heart.collapsed_elements().tolist())
    assert len(col) == 27
    ctrl = np.asarray(m.frames[17]).reshape(162, 4, 4, 4, 3)
    face = ctrl[:, :, 0, :, :]                                  # xi2 = 0 face, (E, a, c, 3)
    spread = np.abs(face - face[:, :1]).max(axis=(1, 2, 3))    # variation along xi1
    for e in range(162):
        assert (spread[e] < 1e-12) == (e in col)


def test_heart_is_deterministic(heart_model):
    assert_same_model(heart_model, heart.build())


@pytest.mark.parametrize("frame", [0, 37, 90, 199])
def test_heart_nodes_and_derivatives_match_the_analytic_map(heart_model, frame):
    """Corner values and all 7 derivatives of every element equal the map's."""
    m = heart_model
    prm = heart.node_parameters()                      # (E, 8, 3)
    X = heart.exact_map(*prm.reshape(-1, 3).T, frame=frame).reshape(162, 8, 8, 3)
    o = heart.DEFAULTS
    n1, n2, n3 = o["elements"]
    h = np.array([2 * np.pi / n1, math.radians(o["mu_base"]) / n2,
                  (o["lambda_epi"] - o["lambda_endo"]) / n3])
    D = np.arange(8)
    scale = np.prod(np.where(np.stack([(D >> d) & 1 for d in range(3)], -1), h, 1.0), -1)
    ctrl = np.asarray(m.frames[frame]).reshape(162, 4, 4, 4, 3)
    got = _corner_derivatives(ctrl)
    size = np.abs(X[:, :, 0]).max()
    np.testing.assert_allclose(got[:, :, 0], X[:, :, 0], rtol=0, atol=1e-12 * size)
    for d in range(1, 8):
        ref = X[:, :, d] * scale[d]
        np.testing.assert_allclose(got[:, :, d], ref, rtol=0,
                                   atol=1e-11 * np.abs(ref).max())


def test_heart_hermite_data_uses_arc_length_scale_factors(heart_model):
    hd = heart.hermite_data(n_frames=3)
    v, sf = hd["element_values"], hd["scale_factors"]
    assert v.shape == (3, 162, 8, 8, 3) and sf.shape == (162, 8, 8)
    prm = heart.node_parameters()
    not_apex = prm[..., 1] > 0
    for d in (1, 2, 4):                  # first derivatives at frame 0 are unit vectors
        n = np.linalg.norm(v[0, :, :, d], axis=-1)
        ok = not_apex if d == 1 else np.ones_like(not_apex)
        np.testing.assert_allclose(n[ok], 1.0, rtol=1e-13)
    np.testing.assert_array_equal(sf[:, :, 0], 1.0)
    # cross-derivative scale factors are products of the single ones (EX convention)
    np.testing.assert_allclose(sf[:, :, 7], sf[:, :, 1] * sf[:, :, 2] * sf[:, :, 4],
                               rtol=1e-14)
    assert len(np.unique(np.round(sf[:, :, 1], 9))) > 10       # they vary over the mesh
    assert np.all(sf > 0)
    m = from_hermite(element_values=v, scale_factors=sf, times=hd["times"])
    np.testing.assert_array_equal(np.asarray(m.frames)[:1], np.asarray(heart_model.frames)[:1])


def test_heart_exact_map_derivatives_by_differences():
    rng = np.random.default_rng(6)
    p = [rng.uniform(0, 6, 20), rng.uniform(0.1, 2.0, 20), rng.uniform(0.66, 0.94, 20)]
    for frame in (0, 50):
        X = heart.exact_map(*p, frame=frame)
        for D in range(1, 8):
            k = D.bit_length() - 1                       # differentiate the last direction
            e = 1e-5
            pp, pm = list(p), list(p)
            pp[k], pm[k] = p[k] + e, p[k] - e
            fd = (heart.exact_map(*pp, frame=frame)[:, D - (1 << k)]
                  - heart.exact_map(*pm, frame=frame)[:, D - (1 << k)]) / (2 * e)
            np.testing.assert_allclose(X[:, D], fd, rtol=0,
                                       atol=1e-7 * max(1.0, np.abs(X[:, D]).max()))


def test_heart_strain_reference_and_analytic(heart_model):
    s = heart_model.fields["strain"]
    assert np.abs(s.frame(0)).max() < 1e-13
    peak = s.frame(60)
    assert np.abs(peak).max() > 0.1                    # the heart really deforms
    # compare with the strain of the analytic map at the same points
    o = heart.DEFAULTS
    n1, n2, n3 = o["elements"]
    h = np.array([2 * np.pi / n1, math.radians(o["mu_base"]) / n2,
                  (o["lambda_epi"] - o["lambda_endo"]) / n3])
    g = s.gauss_points[0]
    G = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    P = (heart.node_parameters()[:, 0][:, None] + G[None] * h).reshape(-1, 3)
    J0 = heart.exact_map(*P.T)[:, [1, 2, 4]].transpose(0, 2, 1)
    Jt = heart.exact_map(*P.T, frame=60)[:, [1, 2, 4]].transpose(0, 2, 1)
    F = Jt @ np.linalg.inv(J0)
    E = heart.affine_strain(F).reshape(162, 27, 6)
    assert np.abs(peak - E).max() < 5e-3


def test_heart_affine_strain_is_exact():
    o = dict(motion="affine", n_frames=5)
    m = heart.build(**o)
    A = heart.affine_matrices(**o)
    s = m.fields["strain"]
    for t in range(5):
        ref = heart.affine_strain(A[t])
        np.testing.assert_allclose(s.frame(t), np.broadcast_to(ref, (162, 27, 6)),
                                   rtol=0, atol=1e-13)
    assert np.abs(heart.affine_strain(A[4])).max() > 0.05
    v0 = quad_volume(m, 0, 5)
    assert quad_volume(m, 4, 5) == pytest.approx(v0 * np.linalg.det(A[4]), rel=1e-12)


def test_heart_volume_converges():
    """Frame-0 volume of the Hermite model -> analytic shell volume as O(h^4)."""
    exact = heart.exact_volume()
    errs = []
    for el in [(9, 6, 3), (18, 12, 3)]:
        m = heart.build(elements=el, n_frames=1)
        errs.append(abs(quad_volume(m, 0, 5) / exact - 1))
    assert errs[0] < 1e-3                   # the stated tolerance of the default mesh
    assert errs[1] < errs[0] / 10
    # the closed form agrees with integrating the analytic Jacobian
    assert heart.exact_volume(frame=0) == pytest.approx(
        heart.exact_volume(frame=1, motion="heartbeat", n_frames=2, contraction=0.0,
                           shortening=0.0), rel=1e-13)


def test_heart_beating_volume_and_scalars(heart_model):
    m = heart_model
    for f in (45, 150):
        assert quad_volume(m, f, 5) == pytest.approx(heart.exact_volume(frame=f), rel=1e-3)
    assert heart.exact_volume(frame=60) < 0.9 * heart.exact_volume()
    # transmural = (c + xi3) / n3 exactly inside element layer c, fiber angle linear
    rng = np.random.default_rng(7)
    prm = rng.uniform(0, 1, (50, 3))
    for e in (0, 100, 161):
        c = e // 54
        tr = evaluate(m, e, prm, 33, "transmural")[:, 0]
        np.testing.assert_allclose(tr, (c + prm[:, 2]) / 3, atol=1e-12)
        fa = evaluate(m, e, prm, 33, "fiber_angle")[:, 0]
        np.testing.assert_allclose(fa, 60.0 - 120.0 * tr, atol=1e-10)


# --------------------------------------------------------------------- aorta
SMALL = dict(elements=(3, 2, 27), n_frames=9)


@pytest.fixture(scope="module")
def aorta_model():
    return aorta.build()


@pytest.fixture(scope="module")
def aorta_small():
    return aorta.build(**SMALL)


def test_aorta_counts(aorta_model):
    m = aorta_model
    assert m.n_patches == 27 and m.n_frames == 161
    assert all(p.degrees == (2, 2, 2) and p.rational for p in m.patches)
    ew = [s["ew"] for s in aorta.segments()]
    assert sum(ew) == 172
    assert m.n_control_points == 3 * 16 * 16 * sum(e + 2 for e in ew) == 145920
    assert m.n_faces == 3 * sum(2 * (14 * e + 14 * e + 14 * 14) for e in ew) == 39480
    assert abs(m.n_control_points / 145962 - 1) < 0.01       # the paper's model
    assert abs(m.n_faces / 38070 - 1) < 0.05
    assert m.fields["velocity"].units == "m/s" and m.fields["pressure"].units == "mmHg"
    assert m.fields["velocity"].frame(160).shape == (145920, 3)


def test_aorta_is_deterministic(aorta_model):
    assert_same_model(aorta_model, aorta.build())


@pytest.mark.parametrize("frame", [0, 40, 160])
def test_aorta_cross_sections_are_exact_circles(aorta_model, frame):
    m = aorta_model
    rng = np.random.default_rng(8 + frame)
    for n in range(27):
        seg = n // 3
        w = rng.uniform(0, 1, 40)
        prm = np.stack([np.ones(40), rng.uniform(0, 1, 40), w], -1)
        x = evaluate(m, n, prm, frame)
        c, t = aorta.centreline(seg, w)
        r = aorta.exact_radius(seg, w, frame)
        np.testing.assert_allclose(np.linalg.norm(x - c, axis=1), r, rtol=1e-12)
        # the section is the plane through the centre normal to the tangent
        assert np.abs(np.einsum("ij,ij->i", x - c, t)).max() < 1e-12 * r.max()
        prm[:, 0] = 0.0                                     # u = 0 is the centre line
        np.testing.assert_allclose(evaluate(m, n, prm, frame), c, rtol=0, atol=1e-12 * 100)


def test_aorta_patches_are_conforming(aorta_small):
    m = aorta_small
    x = m.control_points(4)
    for seg in range(9):
        for sec in range(3):
            a = m.patch_points(x, 3 * seg + sec)
            b = m.patch_points(x, 3 * seg + (sec + 1) % 3)
            np.testing.assert_array_equal(a[:, -1], b[:, 0])
            if seg < 8:
                c = m.patch_points(x, 3 * seg + 3 + sec)
                np.testing.assert_array_equal(a[:, :, -1], c[:, :, 0])
                np.testing.assert_array_equal(m.patches[3 * seg + sec].weights[:, :, -1],
                                              m.patches[3 * seg + 3 + sec].weights[:, :, 0])


def test_aorta_volume(aorta_small):
    for frame in (0, 5):
        exact = aorta.exact_volume(frame, **SMALL)
        assert quad_volume(aorta_small, frame, 8) == pytest.approx(exact, rel=1e-12)
    v = [aorta.exact_volume(f, **SMALL) for f in range(9)]
    assert max(v) / min(v) - 1 > 0.05                      # the wall pulsates


def test_aorta_fields(aorta_small):
    m = aorta_small
    rng = np.random.default_rng(9)
    for frame in (1, 6):
        for n in range(0, 27, 2):
            seg = n // 3
            prm = rng.uniform(0, 1, (30, 3))
            x = evaluate(m, n, prm, frame)
            c, _ = aorta.centreline(seg, prm[:, 2], **SMALL)
            rel = np.linalg.norm(x - c, axis=1) / aorta.exact_radius(seg, prm[:, 2], frame,
                                                                     **SMALL)
            np.testing.assert_allclose(rel, prm[:, 0], atol=1e-13)   # u = rho / r
            v = evaluate(m, n, prm, frame, "velocity")
            np.testing.assert_allclose(v, aorta.exact_velocity(seg, rel, prm[:, 2], frame,
                                                               **SMALL), atol=1e-13)
            p = evaluate(m, n, prm, frame, "pressure")[:, 0]
            np.testing.assert_allclose(p, aorta.exact_pressure(seg, prm[:, 2], frame,
                                                               **SMALL), rtol=1e-13)
        prm[:, 0] = 1.0                                      # no slip at the wall
        assert np.abs(evaluate(m, 4, prm, frame, "velocity")).max() < 1e-13
    # centre-line speed over the cycle: the waveform's peak (1.2 m/s) is reached
    prm = np.stack([np.zeros(50), np.full(50, 0.3), np.linspace(0, 1, 50)], -1)
    speed = [np.linalg.norm(evaluate(m, 3, prm, f, "velocity"), axis=1).max()
             for f in range(9)]
    assert 0.8 < max(speed) <= 1.2 + 1e-12 and min(speed) < 0.2


def test_aorta_wave_travels_and_arch_is_in_phase():
    o = dict(elements=(1, 1, 18), n_frames=40)
    w = np.array([0.5])
    r_root = [aorta.exact_radius(1, w, f, **o)[0] for f in range(40)]
    r_desc = [aorta.exact_radius(8, w, f, **o)[0] for f in range(40)]
    assert np.argmax(r_desc) > np.argmax(r_root)           # the pulse arrives later
    ws = np.linspace(0, 1, 7)
    for f in (3, 17):
        for seg in (3, 4, 5):
            r = aorta.exact_radius(seg, ws, f, **o)
            assert np.ptp(r) < 1e-12
        # the radius is continuous across segment joints
        for seg in range(8):
            assert aorta.exact_radius(seg, [1.0], f, **o)[0] == pytest.approx(
                aorta.exact_radius(seg + 1, [0.0], f, **o)[0], rel=1e-13)


def test_aorta_matches_refined_base_patches():
    """The assembled refined patches equal knot insertion of the coarse ones."""
    base = aorta.build(elements=(1, 1, 9), n_frames=1, pulsation=0.0)
    o = dict(elements=(3, 2, 27), n_frames=1, pulsation=0.0)
    fine = aorta.build(**o)
    segs = aorta.segments(**o)
    for i, p in enumerate(base.patches):
        q, cp = refine_patch(p, base.patch_points(base.control_points(0), i),
                             subdivide=(3, 2, segs[i // 3]["ew"]))
        for a, b in zip(q.knots, fine.patches[i].knots):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(q.weights, fine.patches[i].weights, rtol=1e-14)
        np.testing.assert_allclose(cp, fine.patch_points(fine.control_points(0), i),
                                   rtol=0, atol=1e-12)


def test_demo_options_are_validated():
    with pytest.raises(ValueError, match="unknown option"):
        aorta.build(bogus=1)
    with pytest.raises(ValueError, match="unknown option"):
        heart.build(bogus=1)
    with pytest.raises(ValueError):
        heart.build(elements=(2, 1, 1))


def test_command_line_demos_are_built_once_then_loaded(tmp_path, monkeypatch):
    """``demo:NAME`` on the command line: built once, kept in the user's cache, loaded
    afterwards with the same arrays; other options, a damaged file or a model over the
    size limit build it anew."""
    import igavox.demos as demos
    from igavox.demos import cache

    monkeypatch.setenv("IGAVOX_CACHE_DIR", str(tmp_path))
    real = demos.build
    calls = []

    def counting(name, **options):
        calls.append((name, options))
        return real(name, **options)

    monkeypatch.setattr(demos, "build", counting)
    a = cache.build_cached("heart", n_frames=3)
    b = cache.build_cached("heart", n_frames=3)
    assert len(calls) == 1
    files = list((tmp_path).rglob("heart-*.pickle"))
    assert len(files) == 1 and files[0].parent.name.startswith("demos-")
    fresh = real("heart", n_frames=3)
    for m in (a, b):
        np.testing.assert_array_equal(np.asarray(m.frames), np.asarray(fresh.frames))
        assert list(m.fields) == list(fresh.fields) and len(fresh.fields) == 3
        for k in fresh.fields:
            np.testing.assert_array_equal(np.asarray(m.fields[k].values),
                                          np.asarray(fresh.fields[k].values))
        assert m.n_patches == fresh.n_patches and m.metadata == fresh.metadata
    cache.build_cached("heart", n_frames=4)          # other options: another build
    assert len(calls) == 2
    files[0].write_bytes(b"not a pickle")            # damaged: built again, rewritten
    cache.build_cached("heart", n_frames=3)
    assert len(calls) == 3
    cache.build_cached("heart", n_frames=3)
    assert len(calls) == 3
    monkeypatch.setattr(cache, "MAX_BYTES", 0)       # too large to keep: never written
    cache.build_cached("cube")
    cache.build_cached("cube")
    assert [c[0] for c in calls[3:]] == ["cube", "cube"]
    assert not list(tmp_path.rglob("cube-*.pickle"))
