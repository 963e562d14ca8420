"""export-mesh: VTK Bézier hexahedra read back by vtk and evaluated by vtk equal igavox's
evaluation (geometry and fields, to 1e-9), over time (.pvd and VTKHDF times)."""

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import igavox
from igavox.cli import main
from igavox.spline.evaluate import evaluate_volume

vtk = pytest.importorskip("vtk", reason="the export extra (vtk) is not installed")
from vtkmodules.util.numpy_support import vtk_to_numpy  # noqa: E402


def rational_model():
    """Two rational patches of degrees (1, 2, 3) and (2, 1, 2), interior knots, 2 frames."""
    rng = np.random.default_rng(3)
    patches, cps, vec, sca = [], [], [], []
    for degs, shift in (((1, 2, 3), 0.0), ((2, 1, 2), 1.0)):
        knots, shape = [], []
        for d, inner in zip(degs, ([0.4], [0.3, 0.7], [0.5])):
            k = np.r_[np.zeros(d + 1), inner, np.ones(d + 1)]
            knots.append(k)
            shape.append(len(k) - d - 1)
        g = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in shape], indexing="ij"), -1)
        g = g + 0.03 * rng.normal(size=g.shape)
        g[..., 0] += shift
        frames = np.stack([g, 1.2 * g + 0.1])
        patches.append({"degrees": degs, "knots": tuple(knots),
                        "weights": rng.uniform(0.6, 1.6, size=shape)})
        cps.append(frames)
        vec.append(rng.normal(size=(2, *shape, 3)))
        sca.append(rng.normal(size=(2, *shape)))
    return igavox.from_arrays(
        patches=patches, control_points=cps, times=[0.0, 0.37],
        fields={"velocity": {"values": vec, "kind": "vector", "units": "m/s"},
                "pressure": {"values": sca, "kind": "scalar", "units": "Pa"}})


def read_pvd(pvd):
    root = ET.parse(pvd).getroot()
    out = []
    for d in root.find("Collection").findall("DataSet"):
        r = vtk.vtkXMLUnstructuredGridReader()
        r.SetFileName(os.path.join(os.path.dirname(pvd), d.get("file")))
        r.Update()
        out.append((float(d.get("timestep")), r.GetOutput()))
    return out


def vtk_eval(ug, cell_id, pcoords, names):
    """vtk's own evaluation: EvaluateLocation (geometry), InterpolateFunctions (point data)."""
    c = vtk.vtkGenericCell()
    ug.GetCell(cell_id, c)
    n = c.GetNumberOfPoints()
    x, w = [0.0] * 3, [0.0] * n
    c.EvaluateLocation(vtk.reference(0), list(pcoords), x, w)
    ids = [c.GetPointId(k) for k in range(n)]
    vals = {}
    for name in names:
        a = vtk_to_numpy(ug.GetPointData().GetArray(name))
        a = a.reshape(len(a), -1)[ids]
        vals[name] = np.asarray(w) @ a
    return np.asarray(x), vals


def check_against_igavox(model, ug, t, rng, n_points=40, names=("velocity", "pressure")):
    eid = vtk_to_numpy(ug.GetCellData().GetArray("ElementId"))
    pid = vtk_to_numpy(ug.GetCellData().GetArray("PatchId"))
    from igavox.spline.extraction import BezierMesh
    mesh = BezierMesh(model)
    for _ in range(n_points):
        cid = int(rng.integers(ug.GetNumberOfCells()))
        pc = rng.uniform(0, 1, 3)
        x, vals = vtk_eval(ug, cid, pc, names)
        e = int(eid[cid])
        blk = mesh.blocks[mesh.element_block[e]]
        dom = blk.domain[mesh.element_row[e]]
        p = int(pid[cid])
        assert p == blk.patch[mesh.element_row[e]]
        uvw = dom[:, 0] + pc * (dom[:, 1] - dom[:, 0])
        P = model.patches[p]
        want = evaluate_volume(P.knots, P.degrees, model.patch_points(model.control_points(t), p),
                               uvw[None], weights=P.weights)[0]
        np.testing.assert_allclose(x, want, rtol=0, atol=1e-9)
        for name in names:
            f = model.fields[name]
            cpv = model.patch_points(f.frame(t), p) if f.frame(t).shape[1] == 3 else \
                f.frame(t)[model.cp_offsets[p]:model.cp_offsets[p] + P.n_control_points] \
                .reshape(*P.shape, -1)
            fw = evaluate_volume(P.knots, P.degrees, cpv, uvw[None], weights=P.weights)[0]
            np.testing.assert_allclose(vals[name], fw, rtol=0, atol=1e-9)


def test_vtu_rational_anisotropic_cells_equal_igavox(tmp_path):
    model = rational_model()
    from igavox.export.mesh_write import write_mesh
    rep = write_mesh(model, str(tmp_path / "m.vtu"))
    frames = read_pvd(rep.path)
    assert [t for t, _ in frames] == [0.0, 0.37]
    rng = np.random.default_rng(0)
    for t, (_, ug) in enumerate(frames):
        assert ug.GetNumberOfCells() == model.n_elements
        assert set(vtk_to_numpy(ug.GetCellTypesArray())) == {vtk.VTK_BEZIER_HEXAHEDRON}
        assert ug.GetPointData().GetRationalWeights() is not None
        degs = vtk_to_numpy(ug.GetCellData().GetHigherOrderDegrees())
        assert {tuple(d) for d in degs} == {(1, 2, 3), (2, 1, 2)}
        check_against_igavox(model, ug, t, rng)


def test_vtkhdf_transient_mesh(tmp_path):
    from igavox.export.mesh_write import write_mesh
    model = rational_model()
    out = str(tmp_path / "m.vtkhdf")
    write_mesh(model, out)
    r = vtk.vtkHDFReader()
    r.SetFileName(out)
    r.UpdateInformation()
    assert r.GetNumberOfSteps() == 2
    assert tuple(r.GetOutputInformation(0).Get(
        vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())) == (0.0, 0.37)
    rng = np.random.default_rng(1)
    for t in range(2):
        r.SetStep(t)
        r.Update()
        ug = vtk.vtkUnstructuredGrid()
        ug.ShallowCopy(r.GetOutput())
        # vtkHDFReader keeps the arrays but not their roles (VTK 9.7): assign them
        ug.GetPointData().SetRationalWeights(ug.GetPointData().GetArray("RationalWeights"))
        ug.GetCellData().SetHigherOrderDegrees(ug.GetCellData().GetArray("HigherOrderDegrees"))
        check_against_igavox(model, ug, t, rng, n_points=20)
        units = ug.GetFieldData().GetAbstractArray("Units")   # every one, every step
        want = {f"{n}={f.units}" for n, f in model.fields.items()}
        want.add(f"length={model.metadata.get('length_unit', '')}")
        assert {units.GetValue(k) for k in range(units.GetNumberOfValues())} == want


def lagrange(nodes, x):
    """Naive Lagrange basis values at x."""
    return np.array([np.prod([(x - b) / (a - b) for b in nodes if b != a]) for a in nodes])


def test_heart_gauss_field_is_the_lagrange_polynomial(tmp_path, capsys):
    """The heart's strain at 3x3x3 Gauss points becomes cubic Bézier coefficients whose vtk
    interpolation is the Lagrange polynomial through the Gauss points (igavox's exact mode)."""
    from igavox.demos import build
    heart = build("heart")
    out = str(tmp_path / "heart.vtkhdf")
    assert main(["export-mesh", "demo:heart", "-o", out, "--frames", "10:12", "--quiet"]) == 0
    assert "162 Bézier hexahedra" in capsys.readouterr().out
    r = vtk.vtkHDFReader()
    r.SetFileName(out)
    r.SetStep(1)
    r.Update()
    ug = vtk.vtkUnstructuredGrid()
    ug.ShallowCopy(r.GetOutput())        # non-rational cubic cells: no role to assign
    rng = np.random.default_rng(2)
    check_against_igavox(heart, ug, 11, rng, n_points=15, names=("transmural",))
    f = heart.fields["strain"]
    gu, gv, gw = f.gauss_points
    vals = f.frame(11)                                    # (E, 27, 6)
    eid = vtk_to_numpy(ug.GetCellData().GetArray("ElementId"))
    for _ in range(15):
        cid = int(rng.integers(ug.GetNumberOfCells()))
        pc = rng.uniform(0, 1, 3)
        _, got = vtk_eval(ug, cid, pc, ("strain",))
        L = np.einsum("i,j,k->ijk", lagrange(gu, pc[0]), lagrange(gv, pc[1]),
                      lagrange(gw, pc[2])).reshape(-1)
        want = L @ vals[eid[cid]]
        np.testing.assert_allclose(got["strain"], want[[0, 1, 2, 5, 3, 4]], rtol=0, atol=1e-9)


def test_export_mesh_errors(tmp_path, capsys):
    assert main(["export-mesh", "demo:cube", "-o", str(tmp_path / "x.obj")]) == 2
    assert "writes .vtu" in capsys.readouterr().err
    assert main(["export-mesh", "demo:cube", "-o", str(tmp_path / "x.vtu"),
                 "--frames", "5:9"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
