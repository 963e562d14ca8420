"""Bézier extraction reproduces every patch exactly (G+Smo files and random NURBS)."""

import glob

import numpy as np
import pytest
import scipy.sparse as sp

from igavox.io import gismo
from igavox.model import Model, Patch
from igavox.spline._kernels import csr_matmul
from igavox.spline.evaluate import evaluate_bezier, evaluate_volume
from igavox.spline.extraction import SIDES, BezierMesh

from _naive import bezier_eval


def _gismo_files(shared):
    files = []
    for pat in ("gismo/*/*.xml", "gsElasticity/*.xml", "gsIncompressibleFlow/*.xml",
                "splinepy_tests/*.xml"):
        files += sorted(glob.glob(str(shared / pat)))
    return files


def _check_model(m, rng, n_points=8):
    """Max relative errors (values, Jacobians) of extracted elements vs the patch."""
    mesh = BezierMesh(m)
    X = m.control_points(0)
    fr = mesh.extract(X, fields=2.0 * X + 1.0)  # an affine control-point field too
    worst = worst_jac = 0.0
    for b, blk in enumerate(mesh.blocks):
        E = blk.n_elements
        e = np.repeat(np.arange(E), n_points)
        xi = rng.random((E * n_points, 3))
        dom = blk.domain[e]
        uvw = dom[:, :, 0] + xi * (dom[:, :, 1] - dom[:, :, 0])
        vals, jacs = evaluate_bezier(fr.elements[b], xi, element=e, derivatives=True,
                                     weight_index=3)
        for pid in np.unique(blk.patch):
            sel = blk.patch[e] == pid
            P = m.patches[pid]
            ref, J = evaluate_volume(P.knots, P.degrees, m.patch_points(X, pid), uvw[sel],
                                     weights=P.weights, derivatives=True)
            size = np.ptp(m.patch_points(X, pid).reshape(-1, 3), axis=0).max()
            worst = max(worst, np.abs(vals[sel, :3] - ref).max() / size,
                        np.abs(vals[sel, 3:] - (2 * ref + 1)).max() / size)
            Jp = jacs[sel, :3] / (dom[sel, :, 1] - dom[sel, :, 0])[:, None, :]
            worst_jac = max(worst_jac, np.abs(Jp - J).max() / np.abs(J).max())
    return worst, worst_jac, mesh, fr


def test_gismo_files_extract_exactly(shared_data):
    rng = np.random.default_rng(7)
    files = _gismo_files(shared_data)
    assert len(files) >= 45
    for f in files:
        m = gismo.read(f)
        worst, worst_jac, mesh, _ = _check_model(m, rng)
        assert worst < 1e-12, (f, worst)
        assert worst_jac < 1e-10, (f, worst_jac)
        assert mesh.n_elements == m.n_elements and mesh.n_faces == m.n_faces


def _random_patch(rng, degrees, rational):
    knots = []
    for p in degrees:
        interior = np.sort(rng.random(2))
        if p > 1:
            interior = np.sort(np.r_[interior, interior[0]])  # a repeated interior knot
        knots.append(np.r_[np.zeros(p + 1), interior, np.ones(p + 1)])
    shape = tuple(len(k) - p - 1 for k, p in zip(knots, degrees))
    w = rng.uniform(0.3, 3.0, shape) if rational else None
    return Patch(degrees=degrees, knots=tuple(knots), weights=w), rng.random(shape + (3,))


@pytest.mark.parametrize("rational", [False, True])
def test_random_multipatch_mixed_degrees(rational):
    rng = np.random.default_rng(3 + rational)
    pats, pts = [], []
    for degrees in [(1, 2, 3), (5, 1, 2), (3, 3, 3), (1, 2, 3), (4, 4, 1)]:
        p, x = _random_patch(rng, degrees, rational)
        pats.append(p)
        pts.append(x.reshape(-1, 3))
    m = Model(patches=pats, control_points=np.concatenate(pts)[None])
    worst, worst_jac, mesh, fr = _check_model(m, rng)
    assert worst < 1e-12 and worst_jac < 1e-10
    # naive triple-sum evaluation agrees with the vectorized one on the extracted nets
    for b, nets in enumerate(fr.elements):
        xi = rng.random((5, 3))
        x_naive, _ = bezier_eval(nets[0], xi)
        x_fast = evaluate_bezier(nets[:1], xi, weight_index=3)
        assert np.allclose(x_naive, x_fast, rtol=0, atol=1e-13)


def test_faces_are_patch_boundaries():
    rng = np.random.default_rng(11)
    p, x = _random_patch(rng, (2, 3, 1), True)
    m = Model(patches=[p], control_points=x.reshape(1, -1, 3))
    mesh = BezierMesh(m)
    fr = mesh.extract(m.control_points(0))
    faces_only = mesh.extract_faces(m.control_points(0))
    assert sum(f.n_faces for f in mesh.face_blocks) == p.n_faces
    for fb, H, H2 in zip(mesh.face_blocks, fr.faces, faces_only):
        assert np.allclose(H, H2, rtol=0, atol=1e-14)
        blk = mesh.blocks[fb.block]
        for k in range(fb.n_faces):
            axis, end = SIDES[fb.side[k]]
            e = fb.element[k]
            st = rng.random((4, 2))
            # face point from the face net (bilinear tensor Bernstein)
            net = H[k][None, :, :, None, :]
            val = evaluate_bezier(net, np.c_[st, np.zeros(4)])
            # same point on the patch: the side's parameter fixed at its end
            dom = blk.domain[e]
            uvw = np.empty((4, 3))
            others = [a for a in range(3) if a != axis]
            for j, a in enumerate(others):
                uvw[:, a] = dom[a, 0] + st[:, j] * (dom[a, 1] - dom[a, 0])
            uvw[:, axis] = p.knots[axis][-1] if end else p.knots[axis][0]
            ref = evaluate_volume(p.knots, p.degrees, x, uvw, weights=p.weights)
            assert np.abs(val - ref).max() < 1e-12


def test_csr_kernel_matches_scipy():
    rng = np.random.default_rng(5)
    A = sp.random(300, 200, density=0.05, random_state=5, format="csr")
    for k in (1, 4, 7):
        X = rng.random((200, k))
        assert np.allclose(csr_matmul(A.indptr, A.indices, A.data, X), A @ X,
                           rtol=1e-14, atol=1e-14)


def test_extract_reuses_buffers_without_aliasing_results():
    rng = np.random.default_rng(2)
    p, x = _random_patch(rng, (2, 2, 2), False)
    frames = np.stack([x.reshape(-1, 3), 2 * x.reshape(-1, 3)])
    m = Model(patches=[p], control_points=frames)
    mesh = BezierMesh(m)
    first = mesh.extract(m.control_points(0))
    kept = first.elements[0].copy()
    second = mesh.extract(m.control_points(1), out=first)
    assert second.elements[0] is not None
    assert np.allclose(second.elements[0][..., :3], 2 * kept[..., :3])


@pytest.mark.parametrize("demo", ["heart", "torus_section", "twisted_bar"])
def test_model_bounds_is_the_box_of_every_frames_face_nets(demo):
    """The fused kernel (no nets) against extract_faces + faces_bounds, to the last bit."""
    from igavox.demos import build
    from igavox.spline.extraction import BezierMesh, faces_bounds
    from igavox.grid import model_bounds
    m = build(demo, n_frames=5) if demo == "heart" else build(demo)
    mesh = BezierMesh(m)
    frames = list(range(m.n_frames))
    boxes = np.stack([faces_bounds(mesh.extract_faces(m.control_points(t))) for t in frames])
    naive = np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])
    got = model_bounds(m, mesh, frames)
    assert np.array_equal(got, naive)
    # and a subset of frames is a subset's box
    sub = model_bounds(m, mesh, frames[1:2])
    assert np.array_equal(sub, faces_bounds(mesh.extract_faces(m.control_points(1))))
