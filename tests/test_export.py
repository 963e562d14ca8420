"""Exports (vti + pvd, VTKHDF, NRRD, raw) read back by vtk, pynrrd and NumPy equal the store.

The truth is the store itself, read with plain zarr; the readers are the
peer libraries (vtkXMLImageDataReader, vtkHDFReader, pynrrd).
"""

import json
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from igavox.cli import main
from igavox.errors import IgavoxError
from igavox.export import export_store
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.grid import VoxelGrid

vtk = pytest.importorskip("vtk", reason="the export extra (vtk) is not installed")
nrrd = pytest.importorskip("nrrd", reason="the export extra (pynrrd) is not installed")
from vtkmodules.util.numpy_support import vtk_to_numpy  # noqa: E402

GRID = VoxelGrid(origin=(0.5, -1.0, 2.0), spacing=0.25, shape=(12, 10, 8))   # X, Y, Z
TIMES = (0.0, 0.0125, 0.1, 0.1 + 1e-9)    # uneven, one pair 1e-9 apart


def make_store(path, n=4):
    spec = StoreSpec(grid=GRID, frame_indices=(0, 3, 7, 9)[:n], times=TIMES[:n],
                     fields=(FieldSpec(name="pressure", units="kPa"),
                             FieldSpec(name="strain", units="1", dtype="float16")),
                     labels_dtype="uint16", length_unit="mm", time_unit="s")
    st = VoxelStore.create_or_resume(str(path), spec)
    Z, Y, X = GRID.array_shape
    rng = np.random.default_rng(1)
    for i in range(n):
        lab = np.zeros((Z, Y, X), np.uint16)
        lab[1:6, 2:8, 3 + i:10] = 1
        lab[4:7, 5:9, 1:5] = 2
        inside = lab > 0
        st.write_frame(i, lab, {
            "pressure": np.where(inside, rng.normal(size=(Z, Y, X)), np.nan).astype(np.float32),
            "strain": np.where(inside, rng.uniform(-1, 1, (Z, Y, X)), np.nan)})
    st.finalize()
    return str(path)


@pytest.fixture()
def store(tmp_path):
    return make_store(tmp_path / "s.zarr")


def truth(path):
    """Every frame of every array, read with zarr only (no igavox)."""
    import zarr
    g = zarr.open_group(path, mode="r")
    out = {n: g[f"fields/{n}"][:].astype(np.float32) for n in ("pressure", "strain")}
    out["labels"] = g["labels/patches/0"][:]
    return out


def same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_array_equal(np.isnan(a) if a.dtype.kind == "f" else a == a,
                                  np.isnan(b) if b.dtype.kind == "f" else b == b)
    np.testing.assert_array_equal(a, b)     # NaN == NaN for assert_array_equal


def cell(img, name, shape):
    return vtk_to_numpy(img.GetCellData().GetArray(name)).reshape(shape)


def check_image(img, want, t, shape):
    Z, Y, X = shape
    assert img.GetDimensions() == (X + 1, Y + 1, Z + 1)
    np.testing.assert_allclose(img.GetOrigin(), GRID.origin, rtol=0, atol=0)
    np.testing.assert_allclose(img.GetSpacing(), (GRID.spacing,) * 3, rtol=0, atol=0)
    for name in ("pressure", "strain", "labels"):
        same(cell(img, name, shape), want[name][t])
    ghost = cell(img, "vtkGhostType", shape)
    np.testing.assert_array_equal(ghost, np.where(want["labels"][t] == 0, 32, 0))
    # the centre of cell (i, j, k) is where the store's OME metadata puts voxel (k, j, i)
    b = [0.0] * 6
    img.GetCellBounds(img.ComputeCellId([3, 2, 1]), b)
    c = np.reshape(b, (3, 2)).mean(axis=1)
    np.testing.assert_allclose(c, np.asarray(GRID.origin) + (np.array([3, 2, 1]) + 0.5)
                               * GRID.spacing, atol=1e-12)


def test_vti_and_pvd_round_trip(store, tmp_path):
    out = str(tmp_path / "heart")
    rep = export_store(store, out, format="vti")
    assert rep.frames_written == 4 and rep.path == out + ".pvd"
    want, shape = truth(store), GRID.array_shape
    root = ET.parse(out + ".pvd").getroot()
    sets = root.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in sets] == list(TIMES)   # exact, 1e-9 apart
    for t, d in enumerate(sets):
        r = vtk.vtkXMLImageDataReader()
        r.SetFileName(os.path.join(str(tmp_path), d.get("file")))
        r.Update()
        img = r.GetOutput()
        check_image(img, want, t, shape)
        fd = img.GetFieldData()
        assert fd.GetArray("TimeValue").GetValue(0) == TIMES[t]
        units = fd.GetAbstractArray("Units")
        assert {units.GetValue(k) for k in range(units.GetNumberOfValues())} == \
            {"pressure=kPa", "strain=1", "labels="}
        assert fd.GetAbstractArray("LengthUnit").GetValue(0) == "mm"
        assert img.GetCellGhostArray() is not None


def test_vtkhdf_round_trip_with_steps(store, tmp_path):
    out = str(tmp_path / "heart.vtkhdf")
    export_store(store, out, format="vtkhdf")
    assert not os.path.exists(out + ".partial")
    want, shape = truth(store), GRID.array_shape
    r = vtk.vtkHDFReader()
    r.SetFileName(out)
    r.UpdateInformation()
    assert r.GetNumberOfSteps() == 4
    info = r.GetOutputInformation(0)
    assert tuple(info.Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())) == TIMES
    for t in range(4):
        r.SetStep(t)
        r.Update()
        img = r.GetOutput()
        check_image(img, want, t, shape)
        fd = img.GetFieldData()
        assert fd.GetArray("TimeValue").GetValue(0) == TIMES[t]
        assert fd.GetArray("FrameIndex").GetValue(0) == (0, 3, 7, 9)[t]
        units = fd.GetAbstractArray("Units")       # every array's unit, at every step
        assert [units.GetValue(k) for k in range(units.GetNumberOfValues())] == [
            f"{n}={u}" for n, u in (("pressure", "kPa"), ("strain", "1"), ("labels", ""))]
        assert units.GetNumberOfTuples() == 3
        assert fd.GetAbstractArray("LengthUnit").GetValue(0) == "mm"
        assert fd.GetAbstractArray("TimeUnit").GetValue(0) == "s"


@pytest.mark.parametrize("layout", ["frames", "4d"])
def test_nrrd_round_trip(store, tmp_path, layout):
    out = str(tmp_path / "nrrd")
    export_store(store, out, format="nrrd", layout=layout, fields=["pressure"], labels=True)
    want = truth(store)
    h = GRID.spacing
    for name in ("pressure", "labels"):
        if layout == "4d":
            data, hdr = nrrd.read(os.path.join(out, f"{name}.nrrd"), index_order="C")
            frames = [data[t] for t in range(4)]
            assert hdr["kinds"] == ["domain", "domain", "domain", "list"]
            assert json.loads(hdr["igavox_times"]) == list(TIMES)
            assert [float(v) for v in hdr["axis 3 index values"].split()] == list(TIMES)
            assert hdr["labels"][3] == "time" and hdr["units"][3] == "s"
            assert np.isnan(hdr["space directions"][3]).all()
        else:
            frames = []
            for t in range(4):
                data, hdr = nrrd.read(os.path.join(out, f"{name}_{t:05d}.nrrd"), index_order="C")
                assert float(hdr["igavox_time"]) == TIMES[t]
                frames.append(data)
        for t in range(4):
            same(frames[t], want[name][t])
        np.testing.assert_allclose(hdr["space directions"][:3], np.diag([h, h, h]), atol=0)
        np.testing.assert_allclose(hdr["space origin"], np.asarray(GRID.origin) + h / 2, atol=0)
        assert list(hdr["space units"]) == ["mm"] * 3
        assert hdr["igavox_units"] == ("kPa" if name == "pressure" else "")
    assert not os.path.exists(os.path.join(out, "strain_00000.nrrd"))


def test_point_image_recipe_for_the_fixed_point_ray_caster(store, tmp_path):
    """docs/ecosystem.md's recipe: voxel centres as points, NaN replaced below the range."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    out = str(tmp_path / "r.vtkhdf")
    export_store(store, out, format="vtkhdf")
    r = vtk.vtkHDFReader()
    r.SetFileName(out)
    r.Update()
    cells = r.GetOutput()
    pts = vtk.vtkImageData()
    pts.SetDimensions(*(n - 1 for n in cells.GetDimensions()))
    pts.SetSpacing(cells.GetSpacing())
    pts.SetOrigin([o + h / 2 for o, h in zip(cells.GetOrigin(), cells.GetSpacing())])
    a = vtk_to_numpy(cells.GetCellData().GetArray("pressure"))
    lo, hi = np.nanmin(a), np.nanmax(a)
    fill = lo - (hi - lo)
    v = numpy_to_vtk(np.where(np.isnan(a), fill, a).astype(np.float32), deep=True)
    v.SetName("pressure")
    pts.GetPointData().SetScalars(v)
    want, h = truth(store)["pressure"][0], GRID.spacing
    assert pts.GetDimensions() == GRID.shape
    k, j, i = 3, 4, 5                   # point (i, j, k) sits at voxel (k, j, i)'s centre
    np.testing.assert_allclose(pts.GetPoint(pts.ComputePointId((i, j, k))),
                               np.asarray(GRID.origin) + (np.array([i, j, k]) + 0.5) * h)
    got = vtk_to_numpy(pts.GetPointData().GetScalars()).reshape(want.shape)
    inside = ~np.isnan(want)
    assert not np.isnan(got).any() and (got[~inside] < np.nanmin(want)).all()
    np.testing.assert_array_equal(got[inside], want[inside])


def test_4d_nrrd_reads_in_simpleitk(store, tmp_path):
    """ITK's NRRD reader (SimpleITK): the frames are the components of each voxel."""
    sitk = pytest.importorskip("SimpleITK")
    out = str(tmp_path / "nrrd")
    export_store(store, out, format="nrrd", layout="4d", fields=["pressure"], labels=True)
    want, h = truth(store), GRID.spacing
    for name in ("pressure", "labels"):
        img = sitk.ReadImage(os.path.join(out, f"{name}.nrrd"))
        assert img.GetSize() == GRID.shape and img.GetNumberOfComponentsPerPixel() == 4
        np.testing.assert_allclose(img.GetSpacing(), (h, h, h), rtol=1e-15)
        np.testing.assert_allclose(img.GetOrigin(), np.asarray(GRID.origin) + h / 2,
                                   rtol=1e-15)
        np.testing.assert_array_equal(np.reshape(img.GetDirection(), (3, 3)), np.eye(3))
        # SimpleITK's array is (z, y, x, component): component t is frame t
        arr = sitk.GetArrayFromImage(img)
        for t in range(4):
            same(arr[..., t], want[name][t])
        # ITK places voxel (i, j, k) where igavox's grid has its centre
        i, j, k = 5, 3, 2
        np.testing.assert_allclose(img.TransformIndexToPhysicalPoint((i, j, k)),
                                   np.asarray(GRID.origin) + (np.array([i, j, k]) + 0.5) * h,
                                   rtol=1e-14)
        assert [float(v) for v in img.GetMetaData("axis 3 index values").split()] == \
            list(TIMES)


def test_raw_flat_frames_and_header(store, tmp_path):
    out = str(tmp_path / "flat.raw")
    export_store(store, out, format="raw", frames="1:4:2")
    hdr = json.load(open(str(tmp_path / "flat.json")))
    want = truth(store)
    T, Z, Y, X = hdr["shape"]
    assert (T, Z, Y, X) == (2, *GRID.array_shape) and hdr["times"] == [TIMES[1], TIMES[3]]
    assert hdr["origin"] == list(GRID.origin) and hdr["spacing"] == [GRID.spacing] * 3
    for a in hdr["arrays"]:
        flat = np.fromfile(str(tmp_path / a["file"]), dtype=a["dtype"])   # the paper's Fig. 7
        assert flat.size == T * Z * Y * X
        for k, t in enumerate((1, 3)):
            frame = flat[k * Z * Y * X:(k + 1) * Z * Y * X]
            # element ((t Z + k) Y + j) X + i is voxel (k, j, i) of frame t
            same(frame.reshape(Z, Y, X), want[a["name"]][t].astype(a["dtype"]))


class Stop(Exception):
    pass


@pytest.mark.parametrize("fmt", ["vti", "vtkhdf", "nrrd", "raw"])
def test_interrupted_export_resumes_without_rewriting(store, tmp_path, fmt):
    out = str(tmp_path / f"o_{fmt}")

    def stop_after_two(done, total, per_frame):
        if done == 2:
            raise Stop

    with pytest.raises(Stop):
        export_store(store, out, format=fmt, progress=stop_after_two)
    before = {}
    for d, _, files in os.walk(str(tmp_path)):
        for f in files:
            if f.startswith(f"o_{fmt}") or d.endswith(f"o_{fmt}"):
                p = os.path.join(d, f)
                before[p] = os.stat(p).st_mtime_ns
    calls = []
    rep = export_store(store, out, format=fmt, progress=lambda *a: calls.append(a))
    assert rep.frames_skipped == 2 and rep.frames_written == 2
    assert [c[0] for c in calls] == [3, 4]
    if fmt in ("vti", "nrrd"):       # files of the first two frames were not rewritten
        kept = [p for p in before if ("00000" in p or "00001" in p)]
        assert kept and all(os.stat(p).st_mtime_ns == before[p] for p in kept)
    # the finished export equals a fresh one
    fresh = export_store(store, str(tmp_path / f"fresh_{fmt}"), format=fmt)
    assert len(rep.files) == len(fresh.files)
    for a, b in zip(sorted(rep.files), sorted(fresh.files)):
        if a.endswith((".raw", ".nrrd")):
            assert open(a, "rb").read() == open(b, "rb").read()
    if fmt == "vtkhdf":
        import h5py
        with h5py.File(rep.path) as fa, h5py.File(fresh.path) as fb:
            for n in ("pressure", "strain", "labels", "vtkGhostType"):
                np.testing.assert_array_equal(fa["VTKHDF/CellData"][n][:],
                                              fb["VTKHDF/CellData"][n][:])
    # run again when finished: nothing to do
    assert export_store(store, out, format=fmt).frames_written == 0


def test_leftover_partial_of_another_export_is_replaced(store, tmp_path):
    out = str(tmp_path / "x.vtkhdf")
    with open(out + ".partial", "wb") as fh:
        fh.write(b"not hdf5")
    export_store(store, out, format="vtkhdf", frames="0:2")
    r = vtk.vtkHDFReader()
    r.SetFileName(out)
    r.UpdateInformation()
    assert r.GetNumberOfSteps() == 2


def test_errors_are_one_line(store, tmp_path, capsys):
    assert main(["export", store, "--format", "vti", "-o", str(tmp_path / "a"),
                 "--field", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no field 'nope'" in err[0]
    assert main(["export", store, "--format", "raw", "-o", str(tmp_path / "a"),
                 "--frames", "7:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--frames '7:9'" in err[0]
    assert main(["export", str(tmp_path / "missing.zarr"), "--format", "raw", "-o",
                 str(tmp_path / "a")]) == 2
    assert "no such voxel store" in capsys.readouterr().err
    # a folder that no export made is not replaced
    os.makedirs(str(tmp_path / "mine"))
    open(str(tmp_path / "mine" / "notes.txt"), "w").close()
    assert main(["export", store, "--format", "nrrd", "-o", str(tmp_path / "mine")]) == 2
    assert "not an igavox export" in capsys.readouterr().err
    # a store with a frame still to write
    spec = VoxelStore.open(store).spec
    half = VoxelStore.create_or_resume(str(tmp_path / "half.zarr"), spec)
    lab = np.zeros(GRID.array_shape, np.uint16)
    half.write_frame(0, lab, {"pressure": np.full(lab.shape, np.nan),
                              "strain": np.full(lab.shape, np.nan)})
    with pytest.raises(IgavoxError, match="frames 1-3 are not written yet"):
        export_store(str(tmp_path / "half.zarr"), str(tmp_path / "h"), format="raw")


def test_cli_selects_fields_labels_frames(store, tmp_path, capsys):
    out = str(tmp_path / "c")
    assert main(["export", store, "--format", "vti", "-o", out, "--field", "strain",
                 "--frames", "::3", "--quiet"]) == 0
    assert "2 frames" in capsys.readouterr().out
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(os.path.join(out, "c_00003.vti"))
    r.Update()
    cd = r.GetOutput().GetCellData()
    assert {cd.GetArrayName(k) for k in range(cd.GetNumberOfArrays())} == \
        {"strain", "vtkGhostType"}
    same(cell(r.GetOutput(), "strain", GRID.array_shape), truth(store)["strain"][3])
