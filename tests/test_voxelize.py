"""Voxelization against independent truth: naive point inversion, exact volumes, affine fields."""

import numpy as np
import pytest

from igavox.demos import build
from igavox.io import gismo
from igavox.voxelize.pipeline import Voxelizer, VoxelizeOptions, model_bounds, voxelize

from _naive import classify, distance_to_boundary


def _check_against_naive(model, vox, fr, rng, n=150, tol_boundary=None):
    """Misclassified random voxel centres must lie within the tolerance of a boundary."""
    g = vox.grid
    labels = fr.labels.reshape(-1)
    inside = np.flatnonzero(labels)
    outside = np.flatnonzero(labels == 0)
    # sample inside voxels and outside voxels near the model (inside its box)
    pick_in = rng.choice(inside, size=min(n, len(inside)), replace=False)
    box = model_bounds(model, vox.mesh, [0])
    xyz_out = vox._voxel_xyz(outside)
    near = outside[np.all((xyz_out >= box[0]) & (xyz_out <= box[1]), axis=1)]
    pick_out = rng.choice(near, size=min(n, len(near)), replace=False)
    pick = np.r_[pick_in, pick_out]
    xyz = vox._voxel_xyz(pick)
    truth = classify(model, 0, xyz)
    got = labels[pick].astype(np.int64)
    # a voxel may go to either of two patches sharing a face: compare inside/outside
    bad = np.flatnonzero((truth > 0) != (got > 0))
    tol = tol_boundary if tol_boundary is not None else 0.25 * g.spacing
    for b in bad:
        d = distance_to_boundary(model, 0, xyz[b], n=40)
        assert d <= tol + 0.02 * g.spacing, (xyz[b], truth[b], got[b], d)
    return len(bad)


@pytest.mark.parametrize("name", ["cube3d_u8p.xml", "fichera_u7p.xml", "cylinder.xml",
                                  "bent_pipe.xml", "camembert_u3p.xml", "lshape3d_u2p.xml"])
def test_gismo_volumes_against_naive_inversion(shared_data, name):
    m = gismo.read(str(shared_data / "gismo/hist2014" / name))
    vox = Voxelizer(m, VoxelizeOptions(resolution=24))
    fr = vox.frame(0)
    assert fr.stats["parity_defects"] == 0
    assert fr.stats["overlap_voxels"] == 0
    _check_against_naive(m, vox, fr, np.random.default_rng(1), n=60)


def test_heart_demo_against_naive_inversion():
    m = build("heart")
    vox = Voxelizer(m, VoxelizeOptions(resolution=40, fields=("strain:von_mises",)))
    fr = vox.frame(0)
    assert fr.stats["parity_defects"] == 0
    _check_against_naive(m, vox, fr, np.random.default_rng(2), n=40)


def test_volume_converges_at_first_order():
    from igavox.demos import shapes
    m = build("cylinder_shell")
    exact = shapes.exact_volume("cylinder_shell")[0]
    errors, sizes = [], []
    for r in (16, 32, 64):
        vox = Voxelizer(m, VoxelizeOptions(resolution=r, fields=()), frames=[0])
        fr = vox.frame(0)
        h = vox.grid.spacing
        errors.append(abs((fr.labels > 0).sum() * h ** 3 - exact) / exact)
        sizes.append(h)
    # first order: the error shrinks at least about linearly with the voxel size
    assert errors[-1] < errors[0]
    assert errors[2] <= 2.0 * errors[0] * sizes[2] / sizes[0] + 1e-3
    assert errors[-1] < 0.05


def test_exact_reproduces_affine_field_and_reports_other_modes(capsys):
    m = build("twisted_bar")  # field "position" = the control point coordinates
    errs = {}
    for interp in ("exact", "shepard", "nearest"):
        vox = Voxelizer(m, VoxelizeOptions(resolution=24, interp=interp,
                                           fields=("position:x", "position:y", "position:z")))
        fr = vox.frame(0)
        ins = np.flatnonzero(fr.labels.reshape(-1))
        xyz = vox._voxel_xyz(ins)
        scale = np.abs(xyz).max()
        errs[interp] = max(np.abs(fr.fields[f"position_{c}"].reshape(-1)[ins] - xyz[:, i]).max()
                           for i, c in enumerate("xyz")) / scale
    print("affine field, max relative error:", errs)
    assert errs["exact"] <= 1e-6
    assert errs["shepard"] > errs["exact"] and errs["nearest"] > errs["exact"]


def test_voxelize_api_returns_one_frame():
    m = build("twisted_bar")
    fr = voxelize(m, 0, resolution=20)
    assert fr.labels.dtype == np.uint16 and fr.labels.max() == 1
    assert set(fr.fields) == {p.name for p in Voxelizer(m, VoxelizeOptions(resolution=20)).plans}
    for v in fr.fields.values():
        assert np.isnan(v[fr.labels == 0]).all() and np.isfinite(v[fr.labels > 0]).all()
