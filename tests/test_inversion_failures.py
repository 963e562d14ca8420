"""Inversion failures: centres on a seam reached through a collapsed face, and what a
voxel that still fails carries."""

import numpy as np
import pytest

from igavox.demos import build
from igavox.spline.evaluate import evaluate_volume
from igavox.voxelize.voxelizer import Voxelizer
from igavox.voxelize.options import VoxelizeOptions


def _images(model, frame, patch, u):
    """x(u) of one patch by the knot-span evaluator (not the voxel kernels' Bézier path)."""
    p = model.patches[patch]
    grid = model.control_points(frame)[model.cp_offsets[patch]:model.cp_offsets[patch + 1]]
    return evaluate_volume(p.knots, p.degrees, grid.reshape(*p.shape, 3), u,
                           weights=p.weights)


def test_aorta_rays_in_the_seam_plane_through_the_centre_line_invert():
    # a small aorta whose 32R grid has a row of rays exactly in the y = 0 plane: on the
    # arch's outer side that plane is the seam between sectors 0 and 2 (v = 0 of one, v = 1
    # of the other), and the rays cross the collapsed centre line (u = 0) on their way in,
    # so the entry crossing seeds Newton on the centre line at a meaningless v.  The old
    # recovery failed all of them (36 voxels, flag 3, "Newton kept leaving the domain").
    m = build("aorta", elements=(4, 4, 18), n_frames=1)
    vox = Voxelizer(m, VoxelizeOptions(resolution=32, store_xi=True))
    fr = vox.frame(0)
    lab = fr.labels.reshape(-1)
    ins = np.flatnonzero(lab)
    xyz = vox.grid.voxel_centres(ins)
    seam = ins[xyz[:, 1] == 0.0]
    arch = {p for s in range(3, 6) for p in (3 * s, 3 * s + 2)}
    assert len(seam) > 50 and set((lab[seam] - 1).tolist()) & arch  # the case is exercised
    flags = fr.flags.reshape(-1)[ins]
    assert fr.stats["inversion_failures"] == 0, np.bincount(flags)
    assert set(np.unique(flags).tolist()) <= {0, 4}
    # every seam voxel's parameters map back onto its centre (independent evaluator)
    xi = fr.xi.reshape(-1, 3)
    size = np.ptp(xyz, axis=0).max()
    for p in np.unique(lab[seam] - 1):
        sel = seam[lab[seam] - 1 == p]
        u = xi[sel].astype(np.float64)
        dom = np.array([[k[d], k[-d - 1]] for k, d in zip(m.patches[p].knots,
                                                          m.patches[p].degrees)])
        assert np.all((u >= dom[:, 0] - 1e-6) & (u <= dom[:, 1] + 1e-6))
        x = _images(m, 0, int(p), u)
        # xi is stored as float32: 1e-7 relative in u is ~1e-6 of the model size
        assert np.abs(x - vox.grid.voxel_centres(sel)).max() <= 1e-5 * size, p


@pytest.mark.parametrize("name, interp", [("twisted_bar", "exact"), ("twisted_bar", "shepard"),
                                          ("heart", "exact")])
def test_failed_voxels_carry_nan_fields_and_xi(name, interp):
    # one Newton iteration per voxel: many inversions fail (by construction); each must
    # be NaN in every field and in xi, flagged 1-3, and counted
    m = build(name)
    vox = Voxelizer(m, VoxelizeOptions(resolution=24, interp=interp, store_xi=True, max_iter=1))
    fr = vox.frame(0)
    lab = fr.labels.reshape(-1)
    ins = np.flatnonzero(lab)
    flags = fr.flags.reshape(-1)
    failed = np.isin(flags, (1, 2, 3))
    assert failed.sum() > 20 and not failed[lab == 0].any()
    assert fr.stats["inversion_failures"] == int(failed.sum())
    assert fr.stats["extended_voxels"] == int((flags == 4).sum())
    good = np.zeros_like(failed)
    good[ins] = True
    good &= ~failed
    for name_, a in fr.fields.items():
        a = a.reshape(-1)
        assert np.isnan(a[failed]).all(), name_
        assert np.isfinite(a[good]).all(), name_
    xi = fr.xi.reshape(-1, 3)
    assert np.isnan(xi[failed]).all() and np.isfinite(xi[good]).all()
    # the same model with the default iterations: none fails, and the voxels that failed
    # above get finite values
    fr2 = Voxelizer(m, VoxelizeOptions(resolution=24, interp=interp)).frame(0)
    assert fr2.stats["inversion_failures"] == 0
    for a in fr2.fields.values():
        assert np.isfinite(a.reshape(-1)[failed]).all()


def test_heart_values_beyond_range_are_extension_values_and_counted():
    # the heart's transmural depth is linear through the wall in [0, 1] and the fibre
    # angle -60..60 (cubic Hermite exactly reproducing the linear profile): no overshoot
    # inside an element.  Values beyond come from centres outside their patch solved on
    # the extension; every such voxel is flagged 4 and counted, also when the continuation
    # (not the recovery) carried it there (66 of 268 at 64R were flagged 0 before)
    m = build("heart")
    vox = Voxelizer(m, VoxelizeOptions(resolution=64, store_xi=True,
                                       fields=("transmural", "fiber_angle")))
    fr = vox.frame(0)
    lab = fr.labels.reshape(-1)
    ins = np.flatnonzero(lab)
    flags = fr.flags.reshape(-1)[ins]
    u = fr.xi.reshape(-1, 3)[ins].astype(np.float64)
    dom = np.array([[[k[d], k[-d - 1]] for k, d in zip(p.knots, p.degrees)]
                    for p in m.patches])[lab[ins] - 1]
    # xi is float32: a parameter within 1e-6 of the boundary may round across it
    outside = np.any((u < dom[:, :, 0] - 1e-6) | (u > dom[:, :, 1] + 1e-6), axis=1)
    assert outside.sum() > 20
    assert np.all(flags[outside] == 4)
    assert fr.stats["extended_voxels"] == int((flags == 4).sum())
    tm = fr.fields["transmural"].reshape(-1)[ins]
    fa = fr.fields["fiber_angle"].reshape(-1)[ins]
    beyond = (tm < -1e-5) | (tm > 1 + 1e-5) | (np.abs(fa) > 60 + 1e-3)
    assert beyond.sum() > 10 and np.all(flags[beyond] == 4)
    # and inside the domain the values stay in range (no Hermite overshoot)
    solved = flags == 0
    assert tm[solved].min() >= -1e-5 and tm[solved].max() <= 1 + 1e-5
    assert np.abs(fa[solved]).max() <= 60 + 1e-3


def test_store_keeps_flags_without_store_xi(tmp_path):
    # the store records every voxel's inversion status even without --store-xi, so a
    # failed voxel (NaN fields) can be told from one outside the model (NaN too)
    from igavox.voxelize.jobs.run import run_voxelize
    m = build("twisted_bar")
    opts = VoxelizeOptions(resolution=20, max_iter=1)
    path = tmp_path / "s.zarr"
    rep = run_voxelize(m, str(path), options=opts, frames=[0], check_memory=False)
    from igavox.store import VoxelStore
    store = VoxelStore.open(str(path))
    assert "flags" in store._paths() and "xi" not in store._paths()
    fr = store.read_frame(0)
    store.close()
    flags, lab = fr["flags"].reshape(-1), fr["labels"].reshape(-1)
    failed = np.isin(flags, (1, 2, 3))
    assert failed.sum() > 20 and not failed[lab == 0].any()
    assert rep.stats["inversion_failures"] == int(failed.sum())
    ref = Voxelizer(m, opts).frame(0)
    assert np.array_equal(flags, ref.flags.reshape(-1))
    for name, a in fr["fields"].items():
        a = a.reshape(-1)
        assert np.isnan(a[failed]).all() and np.isfinite(a[(lab > 0) & ~failed]).all(), name
