"""Voxelization against independent truth: naive point inversion, exact volumes, affine fields."""

import numpy as np
import pytest

from igavox.demos import build
from igavox.io import gismo
from igavox.voxelize.voxelizer import Voxelizer, voxelize
from igavox.voxelize.options import VoxelizeOptions
from igavox.grid import model_bounds

from _naive import Boundary, classify, distance_to_boundary


def _check_against_naive(model, vox, fr, rng, n=150, tol_boundary=None):
    """Misclassified random voxel centres must lie within the tolerance of a boundary."""
    g = vox.grid
    labels = fr.labels.reshape(-1)
    inside = np.flatnonzero(labels)
    outside = np.flatnonzero(labels == 0)
    # sample inside voxels and outside voxels near the model (inside its box)
    pick_in = rng.choice(inside, size=min(n, len(inside)), replace=False)
    box = model_bounds(model, vox.mesh, [0])
    xyz_out = vox.grid.voxel_centres(outside)
    near = outside[np.all((xyz_out >= box[0]) & (xyz_out <= box[1]), axis=1)]
    pick_out = rng.choice(near, size=min(n, len(near)), replace=False)
    pick = np.r_[pick_in, pick_out]
    xyz = vox.grid.voxel_centres(pick)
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


def _surface_area(vox, frame=0):
    """Area of all boundary faces by Gauss quadrature of |x_s x x_t| (independent of voxels)."""
    from igavox.spline.basis import gauss_legendre
    from igavox.spline.evaluate import evaluate_bezier
    g, w = gauss_legendre(8)
    st = np.array([(a, b, 0.0) for a in g for b in g])
    ww = np.outer(w, w).reshape(-1)
    area = 0.0
    for H in vox.mesh.extract_faces(vox.model.control_points(frame)):
        for net in H:
            _, J = evaluate_bezier(net[None, :, :, None, :], st, derivatives=True)
            area += (ww * np.linalg.norm(np.cross(J[:, :, 0], J[:, :, 1]), axis=1)).sum()
    return area


def test_volume_converges_at_first_order():
    from igavox.demos import shapes
    m = build("cylinder_shell")
    exact = shapes.exact_volume("cylinder_shell")[0]
    errors, sizes = [], []
    for r in (16, 32, 64, 128):
        vox = Voxelizer(m, VoxelizeOptions(resolution=r, fields=()), frames=[0])
        fr = vox.frame(0)
        h = vox.grid.spacing
        errors.append(abs((fr.labels > 0).sum() * h ** 3 - exact))
        sizes.append(h)
    area = _surface_area(vox)
    # first order: |V_h - V| <= (area / 2) h (at most half a voxel layer over the boundary)
    for e, h in zip(errors, sizes):
        assert e <= 0.5 * area * h, (e, h, area)
    # and the error at the finest grid is well below the coarsest bound
    assert errors[-1] <= 0.5 * area * sizes[-1] < 0.5 * area * sizes[0] / 4
    print("voxel volume error / exact:", [e / exact for e in errors])


@pytest.mark.parametrize("name, resolution", [("twisted_bar", 24), ("torus_section", 64),
                                              ("cylinder_shell", 64), ("heart", 32)])
def test_exact_reproduces_affine_field_and_reports_other_modes(name, resolution, capsys):
    m = build(name)
    if name == "heart":  # an affine field on the tricubic-Hermite heart: the positions
        from igavox import from_arrays
        cps = np.stack([m.control_points(0)])
        m = from_arrays(patches=m.patches, control_points=cps,
                        fields={"position": {"values": cps, "kind": "vector"}})
    # field "position" = the control point coordinates: x itself
    errs = {}
    for interp in ("exact", "shepard", "nearest"):
        vox = Voxelizer(m, VoxelizeOptions(resolution=resolution, interp=interp,
                                           fields=("position:x", "position:y", "position:z")))
        fr = vox.frame(0)
        ins = np.flatnonzero(fr.labels.reshape(-1))
        xyz = vox.grid.voxel_centres(ins)
        scale = np.abs(xyz).max()
        # every inside voxel, flagged ones included
        errs[interp] = max(np.abs(fr.fields[f"position_{c}"].reshape(-1)[ins] - xyz[:, i]).max()
                           for i, c in enumerate("xyz")) / scale
        if interp == "exact":
            flags = fr.flags.reshape(-1)[ins]
            # a flagged voxel is a centre just outside its patch (owned within the
            # crossing tolerance at a silhouette, status 4), never a failed inversion
            assert set(np.unique(flags).tolist()) <= {0, 4}
            assert fr.stats["inversion_failures"] == 0
            assert fr.stats["extended_voxels"] == int((flags == 4).sum())
            flagged = ins[flags != 0]  # a sample of them: the naive distance is slow
            pick = np.random.default_rng(3).choice(flagged, min(3, len(flagged)), replace=False)
            # the exact nearest boundary point (a 60x60 sampling of a side is coarser than
            # 0.27 voxel at 64R: on the cylinder shell it measured 0.32 voxel for a centre
            # 0.0035 of the wall thickness outside)
            boundary = Boundary(m, 0)
            for x in vox.grid.voxel_centres(pick):
                assert boundary.nearest(x)["distance"] <= 0.27 * vox.grid.spacing
            n_flagged = int((flags != 0).sum())
    with capsys.disabled():
        print(f"\n  {name} {resolution}R affine field, max relative error over all "
              f"{len(ins)} inside voxels ({n_flagged} outside their patch): "
              + ", ".join(f"{k} {v:.1e}" for k, v in errs.items()))
    assert errs["exact"] <= 1e-6
    assert errs["shepard"] > 100 * errs["exact"] and errs["nearest"] > 100 * errs["exact"]


def test_voxelize_api_returns_one_frame():
    import igavox
    m = build("twisted_bar")
    fr = igavox.voxelize(m, 0, resolution=20)     # the public call
    direct = voxelize(m, 0, resolution=20)
    assert np.array_equal(fr.labels, direct.labels)
    assert fr.labels.dtype == np.uint16 and fr.labels.max() == 1
    assert set(fr.fields) == {p.name for p in Voxelizer(m, VoxelizeOptions(resolution=20)).plans}
    for v in fr.fields.values():
        assert np.isnan(v[fr.labels == 0]).all() and np.isfinite(v[fr.labels > 0]).all()


@pytest.mark.parametrize("sizes", [(3, 3, 3), (2, 2, 2), (4, 4, 4), (2, 3, 4)])
def test_gauss_lagrange_kernel_matches_numpy_twin(sizes):
    # 3x3x3 takes the sum-factorized path, the others the tensor-weight path
    from igavox.voxelize.rays.fields import gauss_lagrange
    from igavox.spline.basis import gauss_legendre
    rng = np.random.default_rng(4)
    gs = [gauss_legendre(n)[0] for n in sizes]
    G = int(np.prod(sizes))
    for C in (1, 2, 6):
        vals = rng.normal(size=(3, G, C))
        elem = rng.integers(0, 3, size=50)
        xi = rng.random((50, 3))
        out = np.empty((50, C))
        gauss_lagrange(elem, xi, *gs, vals, out)

        def L(x, g):  # NumPy Lagrange basis, (M, n)
            n = len(g)
            return np.stack([np.prod([(x - g[b]) / (g[a] - g[b]) for b in range(n) if b != a],
                                     0) for a in range(n)], axis=-1)
        Lu, Lv, Lw = (L(xi[:, d], gs[d]) for d in range(3))
        want = np.einsum("ma,mb,mc,mabcx->mx", Lu, Lv, Lw,
                         vals[elem].reshape(50, *sizes, C))
        assert np.allclose(out, want, rtol=1e-12, atol=1e-12)
        # it interpolates: at a Gauss point it returns that point's value
        i, j, k = sizes[0] - 1, 0, sizes[2] // 2
        xi_g = np.array([[gs[0][i], gs[1][j], gs[2][k]]])
        gauss_lagrange(np.array([1]), xi_g, *gs, vals, out[:1])
        assert np.allclose(out[0], vals[1, (i * sizes[1] + j) * sizes[2] + k])


def test_folded_model_is_reported(shared_data, tmp_path, capsys):
    from igavox.cli import main
    f = str(shared_data / "gismo/hist2014/tensorBSpline.xml")
    vox = Voxelizer(gismo.read(f), VoxelizeOptions(resolution=16))
    assert vox.frame(0).stats["folded_patches"] == [0]
    assert main(["voxelize", f, "-r", "12", "-o", str(tmp_path / "f.zarr"), "--quiet"]) == 0
    assert "FOLDED patches 0" in capsys.readouterr().out
    clean = Voxelizer(gismo.read(str(shared_data / "gismo/hist2014/bent_pipe.xml")),
                      VoxelizeOptions(resolution=16))
    assert clean.frame(0).stats["folded_patches"] == []
    # a thin fold between the corner samples (patch 9: det J down to -1.3e-6 of 3.5e-4);
    # G+Smo counts 2 folded patches here (VOLUMES_by_gismo.txt)
    thin = Voxelizer(gismo.read(str(shared_data / "gismo/hist2014/terrificPart02_vol.xml")),
                     VoxelizeOptions(resolution=12, fields=()))
    assert thin.frame(0).stats["folded_patches"] == [8, 9]


@pytest.mark.parametrize("which", ["LV242", "CAP"])
def test_cardiac_meshes_against_naive_inversion(shared_data, which):
    pytest.importorskip("cmlibs.zinc")
    from igavox.io import cmiss
    if which == "LV242":
        m = cmiss.read([str(shared_data / "opencmiss_examples/LV242/LV242.exnode"),
                        str(shared_data / "opencmiss_examples/LV242/LV242.exelem")])
    else:
        from igavox.demos import cap
        m = cap.build(path=str(shared_data / "cap_sunnybrook_SCD0000101"))
    vox = Voxelizer(m, VoxelizeOptions(resolution=32, fields=()), frames=[0])
    fr = vox.frame(0)
    assert fr.stats["parity_defects"] == 0 and fr.stats["overlap_voxels"] == 0
    _check_against_naive(m, vox, fr, np.random.default_rng(5), n=40)
    # voxel volume within a half voxel layer over the boundary of the exact volume
    from igavox.spline.quadrature import model_volume
    exact = model_volume(m, 0)
    h = vox.grid.spacing
    assert abs((fr.labels > 0).sum() * h ** 3 - exact) <= 0.5 * _surface_area(vox) * h


def _boxes_model(boxes):
    """One trilinear patch per axis-aligned box ``(lo, hi)``: overlaps known exactly."""
    from igavox import from_arrays
    k = np.array([0.0, 0.0, 1.0, 1.0])
    grids = []
    for lo, hi in boxes:
        axes = [np.array([lo[i], hi[i]]) for i in range(3)]
        grids.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1))
    return from_arrays(patches=[{"degrees": (1, 1, 1), "knots": (k, k, k)}] * len(boxes),
                       control_points=grids)


def test_overlapping_patches_are_reported(tmp_path, capsys):
    from igavox.cli import main
    boxes = [((0, 0, 0), (1, 1, 1)), ((0.53, 0.21, 0.12), (1.5, 0.8, 0.9)),
             ((-0.5, 0.02, 0.31), (0.26, 0.47, 0.7))]
    m = _boxes_model(boxes)
    vox = Voxelizer(m, VoxelizeOptions(resolution=37, fields=()))
    fr = vox.frame(0)
    xyz = vox.grid.voxel_centres(np.arange(fr.labels.size))
    inside = np.array([np.all((xyz > lo) & (xyz < hi), axis=1) for lo, hi in boxes])
    # no voxel centre on a box face, so the truth is unambiguous
    for lo, hi in boxes:
        assert np.abs(xyz[:, None, :] - np.array([lo, hi])[None]).min() > 1e-6
    want = {(p, q): int((inside[p] & inside[q]).sum()) for p in range(3) for q in range(p + 1, 3)}
    want = sorted(([p, q, n] for (p, q), n in want.items() if n), key=lambda r: -r[2])
    assert len(want) == 2  # A with B, A with C; B and C are apart
    for axis in "xyz":  # the same pairs and counts whichever way the rays run
        st = Voxelizer(m, VoxelizeOptions(resolution=37, fields=(), ray_axis=axis)).frame(0).stats
        assert st["overlapping_patches"] == want, axis
        assert st["overlap_voxels"] == sum(n for _, _, n in want)
        assert st["parity_defects"] == 0
    # every voxel inside some box is owned by one of the boxes that contain it
    lab = fr.labels.reshape(-1).astype(np.int64)
    assert np.array_equal(lab > 0, inside.any(axis=0))
    owned = lab[lab > 0] - 1
    assert inside[owned, np.flatnonzero(lab)].all()
    # the command line names the pairs
    f = str(tmp_path / "boxes.igv")
    from igavox.io import native
    native.write(m, f)
    assert main(["voxelize", f, "-r", "37", "-o", str(tmp_path / "b.zarr"), "--quiet"]) == 0
    out = capsys.readouterr().out
    p, q, n = want[0]
    assert f"OVERLAPPING patches {p} and {q}: {n} voxels in 1 frames (0)" in out
    assert f"OVERLAPPING patches {want[1][0]} and {want[1][1]}: {want[1][2]} voxels" in out
    # a clean model reports none
    clean = Voxelizer(_boxes_model(boxes[:1]), VoxelizeOptions(resolution=16, fields=()))
    assert clean.frame(0).stats["overlapping_patches"] == []


def test_grid_covers_every_frame_with_padding_and_voxel_size(tmp_path):
    from igavox import from_arrays
    from igavox.cli import main
    from igavox.store import VoxelStore
    k = np.array([0.0, 0.0, 1.0, 1.0])
    frames = []
    for t in range(5):  # a 1 x 2 x 0.5 box sliding along x by 0.1 per frame
        axes = [np.array([0.1 * t, 1 + 0.1 * t]), np.array([0.0, 2.0]), np.array([0.0, 0.5])]
        frames.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1))
    m = from_arrays(patches=[{"degrees": (1, 1, 1), "knots": (k, k, k)}],
                    control_points=[np.stack(frames)])
    # box over all frames: [0, 1.4] x [0, 2] x [0, 0.5]; 20 voxels along y (the longest)
    vox = Voxelizer(m, VoxelizeOptions(resolution=20, fields=()))
    g = vox.grid
    assert g.spacing == pytest.approx(0.1) and g.shape == (14 + 2, 20 + 2, 5 + 2)
    assert np.allclose(g.origin, (-0.1, -0.1, -0.1))
    for t in range(5):
        lab = vox.frame(t).labels                      # (Z, Y, X)
        assert (lab > 0).sum() == 10 * 20 * 5          # box faces lie between voxel centres
        for ax in range(3):                            # the padding layer stays empty
            assert not np.take(lab, [0, -1], axis=ax).any()
    g3 = Voxelizer(m, VoxelizeOptions(resolution=20, padding=3, fields=())).grid
    assert g3.shape == (14 + 6, 20 + 6, 5 + 6) and np.allclose(g3.origin, (-0.3, -0.3, -0.3))
    gh = Voxelizer(m, VoxelizeOptions(resolution=None, voxel_size=0.25, fields=())).grid
    assert gh.spacing == 0.25 and gh.shape == (6 + 2, 8 + 2, 2 + 2)
    # stores of different frame ranges get the grid of the whole animation
    f = str(tmp_path / "slide.igv")
    from igavox.io import native
    native.write(m, f)
    for rng in ("0:2", "3:5"):
        assert main(["voxelize", f, "--voxel-size", "0.25", "--frames", rng, "--quiet",
                     "-o", str(tmp_path / f"s{rng[0]}.zarr")]) == 0
    a, b = (VoxelStore.open(str(tmp_path / f"s{i}.zarr")).spec.grid for i in "03")
    assert a == b and a.shape == gh.shape and np.allclose(a.origin, gh.origin)


def test_input_checksum_sees_every_frame_and_field(tmp_path):
    import hashlib
    from igavox import from_arrays
    from igavox.io import native
    from igavox.model import model_checksum
    k = np.array([0.0, 0.0, 1.0, 1.0])
    g = np.stack(np.meshgrid(*3 * [np.array([0.0, 1.0])], indexing="ij"), -1)
    cps = np.stack([g, 1.1 * g, 1.2 * g, 1.3 * g, 1.4 * g])

    def model(cp, temp):
        return from_arrays(patches=[{"degrees": (1, 1, 1), "knots": (k, k, k)}],
                           control_points=[cp], fields={"T": {"values": [temp], "kind": "scalar"}})
    temp = cps[..., 0].copy()
    base = model_checksum(model(cps, temp))
    assert base == model_checksum(model(cps.copy(), temp.copy()))   # same input, same sum
    moved = cps.copy()
    moved[3, 1, 1, 1, 2] += 1e-9         # one coordinate of frame 3 of 5
    assert model_checksum(model(moved, temp)) != base
    hot = temp.copy()
    hot[1, 0, 0, 0] += 1e-9              # one field value of frame 1
    assert model_checksum(model(cps, hot)) != base
    # a demo by its recipe: the same build, the same sum; other options, another
    assert model_checksum(build("cube")) == model_checksum(build("cube"))
    assert model_checksum(build("cube", n_frames=3)) != model_checksum(build("cube"))
    # a model read from a file is summed by its bytes
    f = str(tmp_path / "m.igv")
    native.write(model(cps, temp), f)
    with open(f, "rb") as fh:
        assert model_checksum(native.read(f)) == "sha256:" + hashlib.sha256(fh.read()).hexdigest()
