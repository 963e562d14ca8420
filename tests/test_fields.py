"""Fused field kernels (evaluate, derive, store) against NumPy twins."""

import numpy as np
import pytest

from igavox.demos import build
from igavox.derived import derive
from igavox.voxelize.rays.fields import (
    derive_codes,
    gauss_fields,
    gauss_lagrange,
    lagrange_denominators,
    support_points,
)
from igavox.voxelize.voxelizer import Voxelizer
from igavox.voxelize.options import VoxelizeOptions


def test_gauss_fields_is_lagrange_then_derive():
    rng = np.random.default_rng(7)
    E, V, N = 4, 300, 1000
    g = np.array([0.1127, 0.5, 0.8873])
    vals = rng.normal(size=(E, 27, 6))
    patch = rng.integers(0, E, V)
    u = rng.random((V, 3))
    voxels = rng.choice(N, V, replace=False)
    # one element per patch: element-local coordinates are the patch parameters
    shape = np.ones((E, 3), np.int64)
    off = np.arange(E, dtype=np.int64)
    breaks = np.tile([0.0, 1.0], 3 * E)
    ptr = (2 * np.arange(3 * E)).reshape(E, 3).astype(np.int64)
    quantities = ["von_mises", "magnitude", "i1", "yz", "i2", "i3"]
    dense = np.full((len(quantities), N), np.nan, np.float32)
    d = lagrange_denominators(g)
    gauss_fields(voxels, patch, u, shape, off, breaks, ptr, g, g, g, d, d, d, vals,
                 derive_codes(list(enumerate(quantities)), "tensor"), dense)
    twin = np.empty((V, 6))
    gauss_lagrange(patch.astype(np.int64), u, g, g, g, vals, twin)
    for row, q in enumerate(quantities):
        want = derive(twin, "tensor", q).astype(np.float32)
        np.testing.assert_allclose(dense[row, voxels], want, rtol=2e-6, atol=1e-6)
        rest = np.setdiff1d(np.arange(N), voxels)
        assert np.isnan(dense[row, rest]).all()


def test_nearest_gauss_points_match_brute_force():
    """Ray-coherent nearest search = argmin over the owner element's Gauss points."""
    from igavox.spline.evaluate import evaluate_bezier
    m = build("heart")
    vox = Voxelizer(m, VoxelizeOptions(resolution=48, interp="nearest",
                                       fields=("strain:von_mises", "strain:xy")))
    fr = vox.frame(3)
    labels = fr.labels.reshape(-1)
    inside = np.flatnonzero(labels)
    elem = labels[inside].astype(np.int64) - 1  # the heart's patches are single elements
    f = m.fields["strain"]
    gp = np.stack(np.meshgrid(*f.gauss_points, indexing="ij"), -1).reshape(-1, 3)
    bez = vox.mesh.extract(m.control_points(3))
    pos = np.empty((m.n_elements, len(gp), 3))
    for blk, nets in zip(vox.mesh.blocks, bez.elements):
        for k, e in enumerate(blk.elements):
            pos[e] = evaluate_bezier(nets[k:k + 1, ..., :4], gp,
                                     element=np.zeros(len(gp), np.int64))
    xyz = vox.grid.voxel_centres(inside)
    d2 = ((xyz[:, None, :] - pos[elem]) ** 2).sum(-1)
    best = d2.argmin(axis=1)
    vals = f.frame(3)[elem, best]
    for name, q in (("strain_von_mises", "von_mises"), ("strain_xy", "xy")):
        want = derive(vals, "tensor", q).astype(np.float32)
        got = fr.fields[name].reshape(-1)[inside]
        # exact ties aside (none expected on this grid) the same point wins
        assert np.mean(got == want) > 0.9999, np.mean(got == want)


@pytest.mark.parametrize("interp, power", [("nearest", 2.0), ("shepard", 2.0),
                                           ("shepard", 1.0), ("shepard", 3.5)])
def test_point_modes_on_multielement_patches_match_brute_force(interp, power):
    """Control-point field on a multi-element patch: owner element from the parameters."""
    m = build("twisted_bar")
    vox = Voxelizer(m, VoxelizeOptions(resolution=20, interp=interp, store_xi=True,
                                       shepard_power=power,
                                       fields=("position:x", "position:magnitude")))
    assert not vox.single_element
    fr = vox.frame(0)
    inside = np.flatnonzero(fr.labels.reshape(-1))
    u = fr.xi.reshape(-1, 3)[inside].astype(np.float64)
    et = vox.elements
    p = fr.labels.reshape(-1)[inside].astype(np.int64) - 1
    elem = np.empty(len(inside), np.int64)
    for i in range(len(inside)):  # the owner element by direct search of the breaks
        e = 0
        for d in range(3):
            b0 = et.break_ptr[p[i], d]
            b = et.breaks[b0:b0 + et.element_shape[p[i], d] + 1]
            k = min(max(np.searchsorted(b, u[i, d], "right") - 1, 0), len(b) - 2)
            e = e * et.element_shape[p[i], d] + k
        elem[i] = et.element_offset[p[i]] + e
    ptr, idx = support_points(m)
    pts = m.control_points(0)
    vals = m.fields["position"].frame(0)
    xyz = vox.grid.voxel_centres(inside)
    got_x = fr.fields["position_x"].reshape(-1)[inside]
    got_m = fr.fields["position_magnitude"].reshape(-1)[inside]
    want = np.empty((len(inside), 3))
    for i in range(len(inside)):
        j = idx[ptr[elem[i]]:ptr[elem[i] + 1]]
        d2 = ((pts[j] - xyz[i]) ** 2).sum(-1)
        if interp == "nearest":
            want[i] = vals[j[np.argmin(d2)]]
        else:
            w = np.sqrt(d2) ** -power          # Eq. 5: w_i = 1 / d_i^p
            want[i] = (w[:, None] * vals[j]).sum(0) / w.sum()
    # float32 xi can move a voxel across an element boundary: allow a few
    close = np.isclose(got_x, want[:, 0].astype(np.float32), rtol=1e-5, atol=1e-6)
    assert close.mean() > 0.99
    close_m = np.isclose(got_m, np.linalg.norm(want, axis=1).astype(np.float32), rtol=1e-5)
    assert close_m.mean() > 0.99
