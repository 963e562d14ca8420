"""CMISS EX files through cmlibs.zinc: exact Hermite / Lagrange / simplex conversion,
prolate spheroidal approximation, time series, degenerate elements and errors.

Reference values are the ones of ../shared/data/README.md (computed by Zinc);
everything else is cross-checked against Zinc itself in the test.
"""

from __future__ import annotations

import itertools
import json
import re
import sys

import numpy as np
import pytest

import igavox
from igavox.errors import FormatError, IgavoxError
from igavox.io import cmiss, cmiss_convert as cc
from igavox.spline.basis import gauss_legendre
from igavox.spline.evaluate import evaluate_volume
from igavox.spline.hermite import hermite_to_bezier

try:  # the optional extra igavox[cmiss]; only the missing-extra tests run without it
    import cmlibs.zinc.context as zinc_context
    from cmlibs.zinc.field import Field as ZField
except ImportError:  # pragma: no cover - CI installs the test extra
    zinc_context = ZField = None

CAP_VOLUMES = {1: 146948.9, 3: 145780.7, 5: 146570.3, 7: 146296.4, 9: 145309.6,
               11: 146786.6, 13: 145485.0, 15: 148399.3, 17: 149036.6, 19: 147376.3}
#: Stated accuracy of CAP phase volumes at the default tolerance (docs/formats.md).
CAP_VOLUME_RTOL = 1e-4


# ------------------------------------------------------------------ helpers
def volume(model, frame=0, n=8):
    """sum over patches of |integral of det J|, n-point Gauss per span and direction."""
    pts = model.control_points(frame)
    g, w = gauss_legendre(n)
    total = 0.0
    for i, p in enumerate(model.patches):
        pars, wts = [], []
        for d in range(3):
            br = np.unique(p.knots[d])
            pars.append(np.concatenate([a + (b - a) * g for a, b in zip(br[:-1], br[1:])]))
            wts.append(np.concatenate([(b - a) * w for a, b in zip(br[:-1], br[1:])]))
        U = np.stack(np.meshgrid(*pars, indexing="ij"), -1).reshape(-1, 3)
        W = np.einsum("a,b,c->abc", *wts).ravel()
        _, J = evaluate_volume(p.knots, p.degrees, model.patch_points(pts, i), U,
                               derivatives=True)
        total += abs(float(np.sum(np.linalg.det(J) * W)))
    return total


class ZincRegion:
    """A Zinc region read independently of igavox (the truth for the tests)."""

    def __init__(self, files, times=None):
        self.ctx = zinc_context.Context("test")
        root = self.ctx.getDefaultRegion()
        sir = root.createStreaminformationRegion()
        for i, f in enumerate(files):
            res = sir.createStreamresourceFile(str(f))
            if times is not None and i < len(times):
                sir.setResourceAttributeReal(res, sir.ATTRIBUTE_TIME, float(times[i]))
        assert root.read(sir) == 1
        reg = root
        if reg.getFieldmodule().findMeshByDimension(3).getSize() == 0:
            reg = root.getFirstChild()
        self.region = reg
        self.fm = reg.getFieldmodule()
        self.mesh = self.fm.findMeshByDimension(3)
        self.fc = self.fm.createFieldcache()

    def field(self, name, cartesian=False):
        f = self.fm.findFieldByName(name)
        assert f.isValid(), name
        rc = ZField.COORDINATE_SYSTEM_TYPE_RECTANGULAR_CARTESIAN
        if cartesian and f.getCoordinateSystemType() != rc:
            f = self.fm.createFieldCoordinateTransformation(f)
            f.setCoordinateSystemType(rc)
        return f

    def volume(self, name, order=4):
        f = self.field(name, cartesian=True)
        if f.getNumberOfComponents() > 3:
            f = self.fm.createFieldComponent(f, [1, 2, 3])
        vi = self.fm.createFieldMeshIntegral(self.fm.createFieldConstant([1.0]), f, self.mesh)
        vi.setNumbersOfPoints([order])
        rc, v = vi.evaluateReal(self.fc, 1)
        assert rc == 1
        return v

    def evaluate(self, field, element_id, xi, n=3, time=None):
        if time is not None:
            self.fc.setTime(float(time))
        e = self.mesh.findElementByIdentifier(int(element_id))
        out = []
        for x in np.atleast_2d(xi):
            self.fc.setMeshLocation(e, [float(v) for v in x])
            rc, v = field.evaluateReal(self.fc, n)
            assert rc == 1
            out.append(v)
        return np.asarray(out, dtype=np.float64).reshape(len(out), n)

    def element_nodes(self, field, element_id):
        e = self.mesh.findElementByIdentifier(int(element_id))
        eft = e.getElementfieldtemplate(field, 1)
        return [e.getNode(eft, j).getIdentifier()
                for j in range(1, eft.getNumberOfLocalNodes() + 1)]


def model_eval(model, k, uvw, frame=0, values=None):
    """Evaluate patch k of the model (geometry, or a control-point field) at uvw."""
    p = model.patches[k]
    pts = model.control_points(frame) if values is None else values
    return evaluate_volume(p.knots, p.degrees, model.patch_points(pts, k), uvw)


def patch_control(model, k, frame=0):
    return model.patch_points(model.control_points(frame), k)


@pytest.fixture(scope="module")
def zinc():
    if zinc_context is None:
        pytest.skip("cmlibs.zinc is not installed (pip install igavox[cmiss])")
    return zinc_context


@pytest.fixture(scope="module")
def data(shared_data, zinc):
    return shared_data


@pytest.fixture(scope="module")
def lv242(data):
    return cmiss.read(data / "opencmiss_examples/LV242/LV242.exnode")


@pytest.fixture(scope="module")
def cap_files(data):
    d = data / "cap_sunnybrook_SCD0000101"
    nodes = sorted(d.glob("SCD0000101_*.model.exnode"),
                   key=lambda p: int(re.search(r"_(\d+)\.model", p.name).group(1)))
    return nodes, d / "GlobalHermiteParam.exelem"


@pytest.fixture(scope="module")
def cap(cap_files):
    nodes, elem = cap_files
    return cmiss.read([str(p) for p in nodes] + [str(elem)])


@pytest.fixture(scope="module")
def cap_zinc(cap_files):
    nodes, elem = cap_files
    times = [int(re.search(r"_(\d+)\.model", p.name).group(1)) for p in nodes]
    return ZincRegion(list(nodes) + [elem], times=times)


def ex3_hex(coords, *, system="rectangular cartesian", times=None, temperature=None):
    """Text of an EX v3 file with one trilinear hexahedron.

    coords : (8, 3) node values, or (T, 8, 3) with ``times`` (a Time sequence block).
    """
    coords = np.asarray(coords, dtype=np.float64)
    tv = times is not None
    comps = {"rectangular cartesian": "xyz", "cylindrical polar": ("r", "theta", "z"),
             "spherical polar": ("r", "theta", "phi")}[system]
    ts = ", time sequence=times1" if tv else ""
    L = ["EX Version: 3", "Region: /"]
    if tv:
        L += [f"Time sequence: times1, size={len(times)}", " ".join(repr(float(t)) for t in times)]
    nf = 2 if temperature is not None else 1
    L += ["!#nodeset nodes", "Define node template: node1", "Shape. Dimension=0", f"#Fields={nf}",
          f"1) coordinates, coordinate, {system}, real, #Components=3{ts}"]
    L += [f" {c}. #Values=1 (value)" for c in comps]
    if temperature is not None:
        L += [f"2) temperature, field, rectangular cartesian, real, #Components=1{ts}",
              " value. #Values=1 (value)"]
    L.append("Node template: node1")
    for n in range(8):
        L.append(f"Node: {n + 1}")
        rows = coords[:, n] if tv else coords[n][None]
        L += [" ".join(repr(float(v)) for v in r) for r in rows]
        if temperature is not None:
            tt = np.asarray(temperature, dtype=np.float64)
            L += [repr(float(v)) for v in (tt[:, n] if tv else [tt[n]])]
    L += ["!#mesh mesh3d, dimension=3, nodeset=nodes", "Define element template: element1",
          "Shape. Dimension=3, line*line*line", "#Scale factor sets=0", "#Nodes=8",
          f"#Fields={nf}", f"1) coordinates, coordinate, {system}, real, #Components=3"]

    def comp(name):
        out = [f" {name}. l.Lagrange*l.Lagrange*l.Lagrange, no modify, standard node based.",
               "  #Nodes=8"]
        for n in range(1, 9):
            out += [f"  {n}. #Values=1", "   Value labels: value"]
        return out
    for c in comps:
        L += comp(c)
    if temperature is not None:
        L += ["2) temperature, field, rectangular cartesian, real, #Components=1"] + comp("value")
    L += ["Element template: element1", "Element: 1", "Nodes:", "1 2 3 4 5 6 7 8"]
    return "\n".join(L) + "\n"


def simplex_xi(shape, uvw):
    """The test's own collapse of the unit cube onto Zinc's wedge / tetrahedron xi."""
    u, v, w = np.asarray(uvw, dtype=np.float64).T
    return {"cube": np.c_[u, v, w],
            "wedge12": np.c_[u * (1 - v), v, w],      # xi1 + xi2 <= 1
            "wedge13": np.c_[u * (1 - w), v, w],      # xi1 + xi3 <= 1
            "wedge23": np.c_[u, v * (1 - w), w],      # xi2 + xi3 <= 1
            "tetrahedron": np.c_[u * (1 - v) * (1 - w), v * (1 - w), w]}[shape]


def unit_cube_nodes():
    return np.array([[i, j, k] for k, j, i in itertools.product((0, 1), repeat=3)], float)


# ------------------------------------------------------------- sniff / basic
def test_sniff(data, tmp_path):
    for f in ["opencmiss_examples/LV242/LV242.exnode", "opencmiss_examples/LV242/LV242.exelem",
              "cmlibs_zinc_tests/element_bases_3d.ex2",
              "cmlibs_zinc_tests/node_time_sequence.exf",
              "cap_sunnybrook_SCD0000101/GlobalHermiteParam.exelem"]:
        p = data / f
        assert cmiss.sniff(str(p), p.read_bytes()[:4096]), f
    assert not cmiss.sniff("a.xml", b'<?xml version="1.0"?>\n<xml><MultiPatch/></xml>')
    assert not cmiss.sniff("a.h5", b"\x89HDF\r\n\x1a\n")


def test_load_through_registry(data):
    m = igavox.load(data / "opencmiss_examples/LV242/LV242.exnode")
    assert m.metadata["format"] == "cmiss" and m.n_patches == 16


# -------------------------------------------------------- polynomial volumes
def test_lv242_volume(lv242, data):
    z = ZincRegion([data / "opencmiss_examples/LV242/LV242.exnode",
                    data / "opencmiss_examples/LV242/LV242.exelem"])
    assert lv242.n_patches == 16 and lv242.n_frames == 1
    assert lv242.metadata["coordinate_system"] == "rectangular cartesian"
    assert lv242.metadata["exact"] is True
    # the given reference, and Zinc's own 4-point Gauss rule reproduced exactly
    assert volume(lv242) == pytest.approx(34205.854, rel=1e-5)
    assert volume(lv242, n=4) == pytest.approx(z.volume("coordinates"), rel=1e-12)


def test_tricubic_axial_extension_two_geometric_fields(data):
    stem = data / "opencmiss_examples/TriCubicAxialExtension/TriCubicAxialExtension.part0"
    m = cmiss.read(str(stem) + ".exnode")
    assert m.n_frames == 2 and m.metadata["frame_fields"] == ["Geometry", "Dependent"]
    assert volume(m, 0) == pytest.approx(1.0, rel=1e-9)
    assert volume(m, 1) == pytest.approx(1.000003, rel=1e-6)
    z = ZincRegion([str(stem) + ".exnode", str(stem) + ".exelem"])
    assert volume(m, 1, n=4) == pytest.approx(z.volume("Dependent"), rel=1e-12)
    # the 4th (pressure) component of Dependent and the other fields become fields
    assert {"Dependent.4", "Density", "del U/del n.1", "Fibre.1"} <= set(m.fields)
    one = cmiss.read(str(stem) + ".exelem", deformed=None)
    assert one.n_frames == 1 and volume(one) == pytest.approx(1.0, rel=1e-9)
    only = cmiss.read(str(stem) + ".exnode", deformed="Dependent", reference=False)
    assert only.n_frames == 1
    np.testing.assert_allclose(only.control_points(0), m.control_points(1), atol=1e-14)


def test_tricubic_fields_match_zinc(data):
    stem = data / "opencmiss_examples/TriCubicAxialExtension/TriCubicAxialExtension.part0"
    m = cmiss.read(str(stem) + ".exnode", fields=["del U/del n", "Density"])
    z = ZincRegion([str(stem) + ".exnode", str(stem) + ".exelem"])
    uvw = np.random.default_rng(3).random((50, 3))
    ref = z.evaluate(z.field("del U/del n"), 1, uvw, n=4)
    for c in range(4):
        got = model_eval(m, 0, uvw, values=m.fields[f"del U/del n.{c + 1}"].frame(1))
        np.testing.assert_allclose(got[:, 0], ref[:, c], rtol=0, atol=1e-12)
    got = model_eval(m, 0, uvw, values=m.fields["Density"].frame(0))
    np.testing.assert_allclose(got, z.evaluate(z.field("Density"), 1, uvw, n=1), atol=1e-12)


def test_small_zinc_files_volumes(data):
    two = cmiss.read(data / "cmlibs_zinc_tests/two_cubes_hermite_nocross.ex2")
    assert volume(two) == pytest.approx(2.0, rel=1e-12)
    f = data / "cmlibs_zinc_tests/element_bases_3d.ex2"
    m = cmiss.read(f)
    assert m.n_patches == 12
    assert volume(m) == pytest.approx(3.717401, rel=1e-5)
    # Zinc's 4-point rule (also on the collapsed wedges and tetrahedra) reproduced exactly
    assert volume(m, n=4) == pytest.approx(ZincRegion([f]).volume("coordinates"), rel=1e-12)


@pytest.mark.parametrize("name", ["opencmiss_examples/LV242/LV242.exnode",
                                  "cmlibs_zinc_tests/two_cubes_hermite_nocross.ex2",
                                  "cmlibs_zinc_tests/element_bases_3d.ex2"])
def test_point_evaluation_equals_zinc(data, name):
    m = cmiss.read(data / name)
    files = [data / name] + ([data / name.replace(".exnode", ".exelem")]
                             if name.endswith(".exnode") else [])
    z = ZincRegion(files)
    coords = z.field("coordinates")
    rng = np.random.default_rng(7)
    for k, (eid, shape) in enumerate(zip(m.metadata["element_ids"],
                                         m.metadata["element_shapes"])):
        uvw = rng.random((30, 3))
        got = model_eval(m, k, uvw)
        ref = z.evaluate(coords, eid, simplex_xi(shape, uvw))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12, err_msg=f"element {eid}")


def test_lv242_equals_explicit_hermite_conversion(lv242, data):
    """Zinc lattice interpolation == hermite_to_bezier(raw node values, scale factors)."""
    z = ZincRegion([data / "opencmiss_examples/LV242/LV242.exnode",
                    data / "opencmiss_examples/LV242/LV242.exelem"])
    coords = z.field("coordinates")
    fe = coords.castFiniteElement()
    E = lv242.n_patches
    H = np.zeros((E, 8, 8, 3))
    S = np.ones((E, 8, 8))
    for n, eid in enumerate(lv242.metadata["element_ids"]):
        e = z.mesh.findElementByIdentifier(eid)
        for comp in (1, 2, 3):
            eft = e.getElementfieldtemplate(coords, comp)
            assert eft.getNumberOfFunctions() == 64
            for f in range(1, 65):
                assert eft.getFunctionNumberOfTerms(f) == 1
                node = e.getNode(eft, eft.getTermLocalNodeIndex(f, 1))
                z.fc.setNode(node)
                rc, val = fe.getNodeParameters(z.fc, comp, eft.getTermNodeValueLabel(f, 1),
                                               eft.getTermNodeVersion(f, 1), 1)
                assert rc == 1
                nsf, idx = eft.getTermScaling(f, 1, 1)
                sf = e.getScaleFactor(eft, idx)[1] if nsf > 0 else 1.0
                H[n, (f - 1) // 8, (f - 1) % 8, comp - 1] = val
                S[n, (f - 1) // 8, (f - 1) % 8] = sf
    explicit = hermite_to_bezier(H, S)
    got = lv242.control_points(0).reshape(E, 4, 4, 4, 3)
    np.testing.assert_allclose(got, explicit, rtol=0, atol=1e-12)
    via_builder = igavox.builder.from_hermite(element_values=H[None], scale_factors=S)
    np.testing.assert_allclose(got.reshape(-1, 3), via_builder.control_points(0), atol=1e-12)


def _exelem_collapsed_ids(path):
    """Elements under a top-level '#Nodes=' header listing fewer than 8 nodes."""
    current, out = 8, set()
    for line in open(path):
        if re.match(r"#Nodes=\s*\d+", line):
            current = int(line.split("=")[1])
        m = re.match(r"\s*Element:\s+(\d+)", line)
        if m and current < 8:
            out.add(int(m.group(1)))
    return out


def _edge_collapsed(ctrl):
    edges = []
    for i in (0, -1):
        for j in (0, -1):
            edges += [ctrl[:, i, j], ctrl[i, :, j], ctrl[i, j, :]]
    return any(np.ptp(e, axis=0).max() < 1e-9 for e in edges)


def test_collapsed_apex_elements(lv242, cap, data):
    expected = _exelem_collapsed_ids(data / "opencmiss_examples/LV242/LV242.exelem")
    assert expected  # the file has apex elements with repeated nodes
    assert set(lv242.metadata["degenerate_elements"]) == expected
    assert set(lv242.metadata["degenerate_reasons"]) == {"repeated nodes"}
    for m in (lv242, cap):
        for t in range(m.n_frames):
            assert np.isfinite(m.control_points(t)).all()
        assert volume(m, m.n_frames - 1) > 0
        for k, eid in enumerate(m.metadata["element_ids"]):
            flagged = eid in m.metadata["degenerate_elements"]
            assert _edge_collapsed(patch_control(m, k)) == flagged, eid
    assert cap.metadata["degenerate_elements"]  # CAP apex: coincident nodes at mu = 0


# ------------------------------------------------------------------ CAP / time
def test_cap_series(cap, cap_files):
    nodes, _ = cap_files
    assert cap.n_frames == 10 and cap.n_patches == 16
    np.testing.assert_array_equal(cap.times, list(CAP_VOLUMES))
    assert cap.metadata["files"][:10] == [str(p) for p in nodes]
    assert cap.metadata["coordinate_system"] == "prolate spheroidal"
    assert cap.metadata["focus"] == pytest.approx(35.8171)
    assert cap.metadata["exact"] is False
    rel = cap.metadata["approximation_max_relative_deviation"]
    assert 0 < rel <= 0.01
    assert cap.metadata["approximation_degree"] >= 3
    for t, (phase, ref) in enumerate(CAP_VOLUMES.items()):
        assert volume(cap, t) == pytest.approx(ref, rel=CAP_VOLUME_RTOL), phase


def test_cap_point_evaluation_within_reported_deviation(cap, cap_zinc):
    rc = cap_zinc.field("coordinates", cartesian=True)
    dev = cap.metadata["approximation_max_deviation"]
    rng = np.random.default_rng(11)
    worst = 0.0
    for t in (0, 4, 9):
        for k, eid in enumerate(cap.metadata["element_ids"]):
            uvw = rng.random((40, 3))
            got = model_eval(cap, k, uvw, frame=t)
            ref = cap_zinc.evaluate(rc, eid, uvw, time=cap.times[t])
            worst = max(worst, np.linalg.norm(got - ref, axis=1).max())
    assert worst <= dev
    assert worst > 1e-6 * dev  # an approximation, not an exact copy


def test_cap_faces_shared_by_neighbours_coincide(cap, cap_zinc):
    coords = cap_zinc.field("coordinates")
    ids = cap.metadata["element_ids"]
    nodes = {eid: cap_zinc.element_nodes(coords, eid) for eid in ids}
    pairs = 0
    for a, b in itertools.permutations(range(len(ids)), 2):
        na, nb = nodes[ids[a]], nodes[ids[b]]
        if [na[i] for i in (1, 3, 5, 7)] == [nb[i] for i in (0, 2, 4, 6)]:
            pairs += 1
            for t in (0, 9):
                fa = patch_control(cap, a, t)[-1]
                fb = patch_control(cap, b, t)[0]
                np.testing.assert_allclose(fa, fb, rtol=0, atol=1e-9)
    assert pairs == 16  # 4 rings of 4 elements around the ventricle


def test_cap_demo(cap, tmp_path, monkeypatch, data):
    from igavox import demos
    m = demos.build("cap")
    assert m.n_frames == 10 and m.metadata["phases"] == list(CAP_VOLUMES)
    np.testing.assert_array_equal(m.control_points(3), cap.control_points(3))
    monkeypatch.setenv("IGAVOX_DATA", str(data))
    assert demos.build("cap").n_frames == 10
    with pytest.raises(IgavoxError, match="CAP demo data not found"):
        demos.build("cap", path=tmp_path)


def test_cap_single_phase_and_element_file_alone(cap, cap_files):
    nodes, elem = cap_files
    one = cmiss.read(nodes[2])  # finds GlobalHermiteParam.exelem next to it
    assert one.n_frames == 1
    np.testing.assert_allclose(one.control_points(0), cap.control_points(2), atol=1e-9)
    series = cmiss.read(elem)  # all node files of the folder, in phase order
    np.testing.assert_array_equal(series.times, cap.times)


def test_ex3_time_sequence_blocks(zinc, tmp_path):
    times = [0.0, 0.5, 2.0]
    X = unit_cube_nodes()
    coords = np.stack([X * [1 + 0.1 * t, 1 + 0.1 * t, 1 + 0.2 * t] for t in times])
    temp = np.stack([t * np.arange(1, 9) for t in times])
    f = tmp_path / "cube_time.exf"
    f.write_text(ex3_hex(coords, times=times, temperature=temp))
    m = cmiss.read(f)
    assert m.n_frames == 3
    np.testing.assert_array_equal(m.times, times)
    for i, t in enumerate(times):
        assert volume(m, i) == pytest.approx((1 + 0.1 * t) ** 2 * (1 + 0.2 * t), rel=1e-12)
    z = ZincRegion([f])
    uvw = np.random.default_rng(5).random((20, 3))
    for i, t in enumerate(times):
        ref = z.evaluate(z.field("temperature"), 1, uvw, n=1, time=t)
        got = model_eval(m, 0, uvw, values=m.fields["temperature"].frame(i))
        np.testing.assert_allclose(got, ref, atol=1e-12)
    # explicit evaluation times: Zinc interpolates between the stored times
    m2 = cmiss.read(f, times=[0.25, 1.0])
    assert m2.n_frames == 2 and volume(m2, 0) == pytest.approx(1.025 ** 2 * 1.05, rel=1e-12)


def test_shared_time_sequence_file_is_one_dimensional(data):
    f = data / "cmlibs_zinc_tests/node_time_sequence.exf"
    with pytest.raises(FormatError) as exc:
        cmiss.read(f)
    msg = str(exc.value)
    assert "node_time_sequence.exf" in msg and "no 3-D elements" in msg and "1-D" in msg
    assert "\n" not in msg


# --------------------------------------------------------------- curvilinear
def test_to_cartesian_matches_zinc(zinc):
    ctx = zinc_context.Context("cs")
    fm = ctx.getDefaultRegion().getFieldmodule()
    fc = fm.createFieldcache()
    rng = np.random.default_rng(2)
    for name, typ in [("cylindrical polar", ZField.COORDINATE_SYSTEM_TYPE_CYLINDRICAL_POLAR),
                      ("spherical polar", ZField.COORDINATE_SYSTEM_TYPE_SPHERICAL_POLAR),
                      ("prolate spheroidal", ZField.COORDINATE_SYSTEM_TYPE_PROLATE_SPHEROIDAL)]:
        for _ in range(5):
            q = rng.random(3) * [1.5, 3.0, 6.0]
            f = fm.createFieldConstant(q.tolist())
            f.setCoordinateSystemType(typ)
            f.setCoordinateSystemFocus(2.5)
            t = fm.createFieldCoordinateTransformation(f)
            t.setCoordinateSystemType(ZField.COORDINATE_SYSTEM_TYPE_RECTANGULAR_CARTESIAN)
            rc, v = t.evaluateReal(fc, 3)
            assert rc == 1
            np.testing.assert_allclose(cc.to_cartesian(name, q, 2.5), v, atol=1e-13)
    # oblate (Zinc cannot convert it): lambda = const is an oblate spheroid about y
    q = np.c_[np.full(50, 0.7), rng.uniform(-1.5, 1.5, 50), rng.uniform(0, 6, 50)]
    x, y, zz = cc.to_cartesian("oblate spheroidal", q, 2.0).T
    a, c = 2.0 * np.cosh(0.7), 2.0 * np.sinh(0.7)
    np.testing.assert_allclose((x ** 2 + zz ** 2) / a ** 2 + y ** 2 / c ** 2, 1.0, atol=1e-12)


def test_cylindrical_element_degree_raising_and_splitting(zinc, tmp_path):
    X = unit_cube_nodes()
    span = 1.5 * np.pi
    q = np.c_[1 + X[:, 1], span * X[:, 0], X[:, 2]]  # r = 1..2 (xi2), theta (xi1), z (xi3)
    f = tmp_path / "sector.exf"
    f.write_text(ex3_hex(q, system="cylindrical polar"))
    exact = span / 2 * (2 ** 2 - 1 ** 2)
    z = ZincRegion([f])
    rc = z.field("coordinates", cartesian=True)
    uvw = np.random.default_rng(4).random((2000, 3))
    ref = z.evaluate(rc, 1, uvw)
    seen = set()
    for kw in [{}, {"tolerance": 1e-5}, {"tolerance": 1e-4, "max_degree": 3}]:
        m = cmiss.read(f, **kw)
        md = m.metadata
        tol = kw.get("tolerance", 0.01)
        assert md["coordinate_system"] == "cylindrical polar"
        assert md["approximation_max_relative_deviation"] <= tol
        p, s = md["approximation_degree"], md["approximation_splits"]
        assert m.patches[0].degrees == (p, p, p) and p >= 3
        assert m.patches[0].n_elements == s ** 3
        seen.add((p, s))
        err = np.linalg.norm(model_eval(m, 0, uvw) - ref, axis=1).max()
        assert err <= md["approximation_max_deviation"]
        # the volume error is bounded by boundary area x deviation
        area = 2 * span / 2 * 3 + span * (1 + 2) + 2
        assert abs(volume(m) - exact) <= area * md["approximation_max_deviation"]
    assert any(p > 3 for p, _ in seen) and any(s > 1 for _, s in seen)
    with pytest.raises(FormatError, match="tolerance"):
        cmiss.read(f, tolerance=1e-12, max_degree=4, max_splits=2)


# ------------------------------------------------- library volume and the CLI
def test_library_volume_agrees(lv242, cap, data):
    quadrature = pytest.importorskip("igavox.spline.quadrature")
    two = cmiss.read(data / "cmlibs_zinc_tests/element_bases_3d.ex2")
    for m, t in [(lv242, 0), (two, 0), (cap, 0), (cap, 9)]:
        assert quadrature.model_volume(m, t) == pytest.approx(volume(m, t), rel=1e-12)


def _info(capsys, *args):
    from igavox.cli import main
    rc = main(["info", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def test_igavox_info_volumes(capsys, data, cap_files):
    cases = [("opencmiss_examples/LV242/LV242.exnode", [34205.854], 1e-5),
             ("opencmiss_examples/TriCubicAxialExtension/TriCubicAxialExtension.part0.exnode",
              [1.0, 1.000003], 1e-6),
             ("cmlibs_zinc_tests/two_cubes_hermite_nocross.ex2", [2.0], 1e-12),
             ("cmlibs_zinc_tests/element_bases_3d.ex2", [3.717401], 1e-5),
             ("cap_sunnybrook_SCD0000101/GlobalHermiteParam.exelem", list(CAP_VOLUMES.values()),
              CAP_VOLUME_RTOL)]
    for name, ref, rtol in cases:
        rc, out, err = _info(capsys, "--json", data / name)
        assert rc == 0, err
        d = json.loads(out)
        assert d["volumes"] == pytest.approx(ref, rel=rtol), name
        if "LV242" in name:
            assert len(d["degenerate_elements"]) == 8  # the collapsed apex elements


def test_igavox_info_errors(capsys, tmp_path):
    bad = tmp_path / "broken.exnode"
    bad.write_text("Node: 1 2 3 x y z\n")
    for path in (tmp_path / "missing.exnode", bad):
        rc, out, err = _info(capsys, path)
        assert rc == 2 and out == ""
        assert err.count("\n") == 1 and path.name in err and "Traceback" not in err


# -------------------------------------------------------------------- errors
def _one_line_error(exc, name):
    msg = str(exc.value)
    assert name in msg and "\n" not in msg and "Traceback" not in msg
    return msg


def test_missing_file(tmp_path):
    with pytest.raises(FormatError) as exc:
        cmiss.read(tmp_path / "nothing.exnode")
    assert "no such file" in _one_line_error(exc, "nothing.exnode")
    with pytest.raises(FormatError) as exc:
        igavox.load(tmp_path / "nothing.ex2")
    _one_line_error(exc, "nothing.ex2")


def test_malformed_node_file(zinc, tmp_path):
    bad = tmp_path / "garbage.exnode"
    bad.write_text("this is not\n an EX file 1 2 3\n")
    with pytest.raises(FormatError) as exc:
        cmiss.read(bad)
    assert "malformed" in _one_line_error(exc, "garbage.exnode")
    with pytest.raises(FormatError) as exc:
        igavox.load(bad)
    _one_line_error(exc, "garbage.exnode")


def test_malformed_element_file_is_named(tmp_path, data):
    node = data / "opencmiss_examples/LV242/LV242.exnode"
    elem = tmp_path / "broken.exelem"
    text = (data / "opencmiss_examples/LV242/LV242.exelem").read_text()
    elem.write_text(text[:3000] + "\n #Nodes= banana\n")
    with pytest.raises(FormatError) as exc:
        cmiss.read([str(node), str(elem)])
    msg = _one_line_error(exc, "broken.exelem")
    assert msg.startswith(str(elem))


def test_truncated_node_file_without_elements(zinc, tmp_path):
    f = tmp_path / "nodes_only.exnode"
    f.write_text(" Group name: a\n #Fields=1\n 1) coordinates, coordinate, rectangular "
                 "cartesian, #Components=3\n   x.  Value index= 1, #Derivatives= 0\n"
                 "   y.  Value index= 2, #Derivatives= 0\n   z.  Value index= 3, "
                 "#Derivatives= 0\n Node: 1\n 0 0 0\n")
    with pytest.raises(FormatError) as exc:
        cmiss.read(f)
    assert "no 3-D elements" in _one_line_error(exc, "nodes_only.exnode")


def test_zinc_not_installed(monkeypatch, shared_data):
    monkeypatch.setitem(sys.modules, "cmlibs.zinc.context", None)
    with pytest.raises(FormatError) as exc:
        cmiss.read(shared_data / "opencmiss_examples/LV242/LV242.exnode")
    msg = _one_line_error(exc, "LV242.exnode")
    assert "pip install igavox[cmiss]" in msg


def test_bad_options(data):
    f = data / "cmlibs_zinc_tests/two_cubes_hermite_nocross.ex2"
    with pytest.raises(FormatError, match="degree"):
        cmiss.read(f, degree=2)
    with pytest.raises(FormatError, match="no field 'nope'"):
        cmiss.read(f, coordinates="nope")
    with pytest.raises(FormatError, match="no real finite-element field 'nope'"):
        cmiss.read(f, fields=["nope"])
    m = cmiss.read(f, degree=5)  # exact degree elevation
    assert m.patches[0].degrees == (5, 5, 5) and volume(m) == pytest.approx(2.0, rel=1e-12)
