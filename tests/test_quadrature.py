"""Volumes and fold checks against G+Smo's own numbers; kernels against NumPy twins."""


import numpy as np
import pytest

from igavox.info import summarize
from igavox.io import gismo
from igavox.model import Model, Patch
from igavox.spline import quadrature as quad
from igavox.spline._kernels import corner_jacobians, element_checks, face_flux, net_boxes
from igavox.spline.basis import bernstein, gauss_legendre
from igavox.spline.extraction import BezierMesh

from _naive import bezier_eval
from _refdata import gismo_volumes


def _reference(shared):
    """(path, G+Smo volume, number of folded patches) for every listed file."""
    return [(r.path, r.volume, r.folded) for r in gismo_volumes(shared)]


def test_volumes_match_gismo(shared_data):
    checked = 0
    for path, vol, folded in _reference(shared_data):
        name = path.name
        s = summarize(gismo.read(str(path)))
        if folded:
            assert s.folded, f"{path} is folded (G+Smo) but not reported"
            continue
        assert not s.folded, f"{path}: reported folded, G+Smo says it is not"
        assert abs(s.volumes[0] - vol) <= 1e-8 * vol, (name, s.volumes[0], vol)
        checked += 1
    assert checked == sum(1 for _, _, f in _reference(shared_data) if not f) >= 40


def test_left_handed_patches_are_legal(shared_data):
    s = summarize(gismo.read(str(shared_data / "gismo/hist2014/cylinder.xml")))
    assert s.left_handed_patches == [0] and not s.folded
    assert s.volumes[0] > 0


def _numpy_face_flux(H, q):
    g, w = gauss_legendre(q)
    out = np.zeros(len(H))
    for f in range(len(H)):
        st = np.array([(a, b) for a in g for b in g])
        ww = np.outer(w, w).reshape(-1)
        # a face is a volume net with one layer: evaluate with the naive reference
        x, J = bezier_eval(H[f][:, :, None, :], np.c_[st, np.zeros(len(st))])
        n = np.cross(J[:, :, 0], J[:, :, 1])
        out[f] = (ww * (x * n).sum(1)).sum()
    return out


def test_kernels_match_numpy_twins():
    rng = np.random.default_rng(0)
    H = rng.random((6, 3, 4, 4)) + np.array([0, 0, 0, 0.5])
    H[..., :3] *= H[..., 3:]
    q = 5
    g, w = gauss_legendre(q)
    Bs, Bt = bernstein(2, g, derivatives=1), bernstein(3, g, derivatives=1)
    out = np.empty(6)
    face_flux(H, Bs[0], Bs[1], Bt[0], Bt[1], np.outer(w, w), out)
    assert np.allclose(out, _numpy_face_flux(H, q), rtol=1e-12)

    nets = rng.random((5, 3, 2, 4, 4)) + np.array([0, 0, 0, 0.5])
    corners = np.empty((5, 8))
    corner_jacobians(nets, corners)
    xi = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], float)
    gauss = quad._gauss_jacobians(nets, [g[:2], g[:3], g[:1]])
    grid = np.array([(a, b, c) for a in g[:2] for b in g[:3] for c in g[:1]])
    boxes = np.empty((5, 2, 3))
    net_boxes(nets.reshape(5, -1, 4), boxes)
    for e in range(5):
        _, J = bezier_eval(nets[e], xi)
        assert np.allclose(corners[e], np.linalg.det(J), rtol=1e-12)
        _, J = bezier_eval(nets[e], grid)
        assert np.allclose(gauss[e], np.linalg.det(J), rtol=1e-12)
        x = nets[e].reshape(-1, 4)
        x = x[:, :3] / x[:, 3:]
        assert np.allclose(boxes[e], [x.min(0), x.max(0)])
    dets, boxes2 = np.empty((5, 8)), np.empty((5, 2, 3))
    element_checks(nets, dets, boxes2)
    c = nets[:, [0, -1]][:, :, [0, -1]][:, :, :, [0, -1]].reshape(5, 8, 4)
    c = c[..., :3] / c[..., 3:]
    diag = np.linalg.norm(c.max(1) - c.min(1), axis=1)
    assert np.allclose(boxes2, boxes) and np.allclose(dets, corners / diag[:, None] ** 3)


def test_volume_by_jacobian_agrees_with_boundary_flux(shared_data):
    m = gismo.read(str(shared_data / "gismo/hist2014/bent_pipe.xml"))
    mesh = BezierMesh(m)
    fr = mesh.extract(m.control_points(0))
    absolute, signed = quad.volume_by_jacobian(m, mesh, fr)
    flux = quad.face_signed_volumes(mesh, fr.faces, m.n_patches)
    assert np.allclose(signed, flux, rtol=1e-10)
    assert np.allclose(absolute, np.abs(flux), rtol=1e-10)


def test_fold_detected_in_a_synthetic_fold_and_not_in_a_clean_cube():
    k = np.array([0, 0, 0, 1, 1, 1.0])
    g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 3)], indexing="ij"), -1)
    clean = Model(patches=[Patch(degrees=(2, 2, 2), knots=(k, k, k))],
                  control_points=g.reshape(1, -1, 3))
    s = summarize(clean)
    assert not s.folded and s.volumes == pytest.approx([1.0], rel=1e-14)
    folded = g.copy()
    folded[1, :, :, 0] = 1.6  # middle layer pushed past the far face: det J < 0 near u=1
    s = summarize(Model(patches=clean.patches, control_points=folded.reshape(1, -1, 3)))
    assert s.folded and s.folded_patches == [0]


def test_fold_in_one_frame_only_is_reported_with_its_frame():
    k = np.array([0, 0, 0, 1, 1, 1.0])
    g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 3)], indexing="ij"), -1)
    frames = np.stack([g, g, g]).reshape(3, -1, 3).copy()
    frames[1].reshape(3, 3, 3, 3)[1, :, :, 0] = 1.6
    s = summarize(Model(patches=[Patch(degrees=(2, 2, 2), knots=(k, k, k))],
                        control_points=frames))
    assert s.folded_frames == {1: [0]}


def test_fused_element_summary_matches_samples(shared_data):
    m = gismo.read(str(shared_data / "gismo/hist2014/terrificPart02_vol.xml"))
    mesh = BezierMesh(m)
    fr = mesh.extract(m.control_points(0))
    for order in (1, 3):
        samples = quad.jacobian_samples(mesh, fr, gauss_order=order)
        ranges, degen = quad.element_jacobian_summary(mesh, fr, gauss_order=order)
        for s, r, d in zip(samples, ranges, degen):
            assert np.allclose(r[:, 0], s.min(1), rtol=1e-13, atol=0)
            assert np.allclose(r[:, 1], s.max(1), rtol=1e-13, atol=0)
            assert np.array_equal(d, (np.abs(s[:, :8]) <= quad.FOLD_TOLERANCE).any(1))
