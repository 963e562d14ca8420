"""G+Smo XML reader and writer (igavox.io.gismo).

References are independent of igavox: G+Smo itself (pygismo reads and
evaluates every file), geomdl, and the patch counts that G+Smo wrote into
gismo/VOLUMES_by_gismo.txt.
"""

from __future__ import annotations

import base64
import re
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import igavox
from igavox.errors import FormatError, ModelError
from igavox.io import gismo
from igavox.model import Model, Patch
from igavox.spline.evaluate import evaluate_volume

from _refdata import gismo_volumes

FOLDERS = ("gismo/hist2014", "gismo/head2024", "gismo/c3a24cee_2023", "gsElasticity",
           "gsIncompressibleFlow", "splinepy_tests")
SPLINEPY_ASCII = "splinepy_tests/gismo_indent_nolabels_ascii_3d.xml"
SPLINEPY_B64 = "splinepy_tests/gismo_noindent_nolabels_b64_3d.xml"


def volume_files(shared: Path) -> list[Path]:
    files = sorted(p for f in FOLDERS for p in (shared / f).glob("*.xml"))
    assert len(files) >= 49, f"expected the 49 G+Smo volume files, found {len(files)}"
    return files


def reference_counts(shared: Path) -> dict[str, int]:
    """``folder/file -> patches`` from G+Smo's own listing."""
    ref = {r.name: r.patches for r in gismo_volumes(shared)}
    assert len(ref) == 47
    return ref


def rel(shared: Path, p: Path) -> str:
    return p.relative_to(shared).as_posix()


def domain(p: Patch) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([k[d] for k, d in zip(p.knots, p.degrees)])
    hi = np.array([k[-d - 1] for k, d in zip(p.knots, p.degrees)])
    return lo, hi


def random_params(p: Patch, n: int, seed: int) -> np.ndarray:
    lo, hi = domain(p)
    return lo + (hi - lo) * np.random.default_rng(seed).random((n, 3))


def pygismo_patches(path: Path, tmp_path: Path) -> list:
    """The patches of a file as read by G+Smo (MultiPatch order if there is one)."""
    gs = pytest.importorskip("pygismo")
    text = path.read_text(encoding="utf-8")
    if not text.lstrip().startswith("<?xml"):  # comment before the declaration
        path = tmp_path / path.name
        path.write_text(re.sub(r"<\?xml[^>]*\?>", "", text, count=1), encoding="utf-8")
    fd = gs.io.gsFileData(str(path))
    if "<MultiPatch" in text:
        mp = gs.core.gsMultiPatch()
        assert fd.getFirst(mp), path
        out = _Owned(mp.patch(i) for i in range(mp.nPatches()))
    else:
        mp = None
        out = _Owned(fd.getAll())
    out.owners = (fd, mp)  # mp.patch(i) dies with mp: keep the owners alive
    return out


class _Owned(list):
    owners = ()


def assert_same_model(a: Model, b: Model) -> None:
    assert a.n_patches == b.n_patches
    for p, q in zip(a.patches, b.patches):
        assert p.degrees == q.degrees
        assert all(np.array_equal(x, y) for x, y in zip(p.knots, q.knots))
        assert (p.weights is None) == (q.weights is None)
        assert p.weights is None or np.array_equal(p.weights, q.weights)
    assert np.array_equal(a.control_points(0), b.control_points(0))


# ------------------------------------------------------------ shared data
def test_every_volume_file_loads_with_gismos_patch_count(shared_data):
    ref = reference_counts(shared_data)
    files = volume_files(shared_data)
    names = {rel(shared_data, p) for p in files}
    assert set(ref) <= names
    assert names - set(ref) == {SPLINEPY_ASCII, SPLINEPY_B64}
    for p in files:
        m = igavox.load(p)  # through the registry: sniffing picks G+Smo
        assert m.metadata["format"] == "gismo"
        assert m.metadata["files"] == [str(p)]
        assert m.source == str(p)
        assert m.n_frames == 1
        assert m.n_control_points == sum(q.n_control_points for q in m.patches)
        if rel(shared_data, p) in ref:
            assert m.n_patches == ref[rel(shared_data, p)], p
    assert igavox.load(shared_data / SPLINEPY_ASCII).n_patches == 4
    rational = igavox.load(shared_data / "gsElasticity/springMP.xml")
    assert rational.rational and all(q.weights.shape == q.shape for q in rational.patches)


def test_evaluation_matches_pygismo(shared_data, tmp_path):
    """Points to 1e-12 and Jacobians to 1e-10 of the patch size, every patch of every file."""
    n_checked = 0
    for path in volume_files(shared_data):
        m = gismo.read(path)
        ref = pygismo_patches(path, tmp_path)
        assert len(ref) == m.n_patches, path
        pts = m.control_points(0)
        for i, (p, g) in enumerate(zip(m.patches, ref)):
            grid = m.patch_points(pts, i)
            size = np.ptp(grid.reshape(-1, 3), axis=0).max()
            prm = random_params(p, 200, seed=i)
            x, jac = evaluate_volume(p.knots, p.degrees, grid, prm, weights=p.weights,
                                     derivatives=True)
            xr = np.asarray(g.eval(prm.T)).T
            jr = np.asarray(g.deriv(prm.T)).T.reshape(-1, 3, 3)  # rows c * 3 + d
            err = np.abs(x - xr).max() / size
            assert err <= 1e-12, f"{path}: patch {i}: point error {err:.2e}"
            jerr = np.abs(jac - jr).max() / np.abs(jr).max()
            assert jerr <= 1e-10, f"{path}: patch {i}: Jacobian error {jerr:.2e}"
            n_checked += 1
    assert n_checked >= 250


@pytest.mark.parametrize("name", ["gismo/hist2014/horseshoe.xml",
                                  "gismo/hist2014/water_passage_3p.xml",
                                  "gsElasticity/springMP.xml", SPLINEPY_B64])
def test_evaluation_matches_geomdl(shared_data, name):
    from geomdl import BSpline, NURBS
    m = gismo.read(shared_data / name)
    for i, p in enumerate(m.patches[:2]):
        grid = m.patch_points(m.control_points(0), i)
        vol = NURBS.Volume() if p.rational else BSpline.Volume()
        vol.degree_u, vol.degree_v, vol.degree_w = p.degrees
        vol.ctrlpts_size_u, vol.ctrlpts_size_v, vol.ctrlpts_size_w = p.shape
        flat = grid.transpose(2, 0, 1, 3).reshape(-1, 3)  # geomdl: v fastest, then u, w
        if p.rational:
            w = p.weights.transpose(2, 0, 1).reshape(-1)
            vol.ctrlptsw = np.c_[flat * w[:, None], w].tolist()
        else:
            vol.ctrlpts = flat.tolist()
        vol.knotvector_u, vol.knotvector_v, vol.knotvector_w = [k.tolist() for k in p.knots]
        prm = random_params(p, 40, seed=7 + i)
        xr = np.array(vol.evaluate_list(prm.tolist()))
        x = evaluate_volume(p.knots, p.degrees, grid, prm, weights=p.weights)
        size = np.ptp(flat, axis=0).max()
        assert np.abs(x - xr).max() <= 1e-12 * size, f"{name}: patch {i}"


# ----------------------------------------------------------------- base64
def _recode(src: Path, dst: Path, to: str) -> None:
    """Re-encode every numeric element of a file (ASCII <-> B64Float64), test-side."""
    root = ET.fromstring(src.read_text(encoding="utf-8"))
    n = 0
    for el in root.iter():
        fmt = el.get("format")
        if el.tag not in ("KnotVector", "weights", "coefs") or (fmt or "ASCII") == to:
            continue
        if to == "ASCII":
            raw = base64.b64decode(el.text)
            vals = struct.unpack(f"<{len(raw) // 8}d", raw)
            el.text = " ".join(repr(v) for v in vals)
        else:
            vals = [float(t) for t in el.text.split()]
            el.text = base64.b64encode(struct.pack(f"<{len(vals)}d", *vals)).decode()
        el.set("format", to)
        n += 1
    assert n >= 5
    dst.write_bytes(ET.tostring(root))


def test_base64_and_ascii_give_identical_models(shared_data, tmp_path):
    # the two splinepy files hold different geometry, so each is compared with
    # its own re-encoding made here with struct/base64
    b64 = shared_data / SPLINEPY_B64
    _recode(b64, tmp_path / "b64_as_ascii.xml", "ASCII")
    assert_same_model(gismo.read(b64), gismo.read(tmp_path / "b64_as_ascii.xml"))
    asc = shared_data / SPLINEPY_ASCII
    _recode(asc, tmp_path / "ascii_as_b64.xml", "B64Float64")
    assert_same_model(gismo.read(asc), gismo.read(tmp_path / "ascii_as_b64.xml"))
    m = gismo.read(b64)
    assert m.rational and m.patches[0].degrees == (2, 2, 3)
    assert not np.all(m.patches[0].weights == 1.0)


@pytest.mark.parametrize("encoding", ["ASCII", "B64Float64"])
def test_writer_round_trip_and_pygismo_reads_it(shared_data, tmp_path, encoding):
    for name in ("gsElasticity/springMP.xml", SPLINEPY_ASCII, "gismo/hist2014/camembert_u3p.xml"):
        m = gismo.read(shared_data / name)
        out = tmp_path / f"{Path(name).stem}_{encoding}.xml"
        gismo.write(m, out, encoding=encoding)
        back = gismo.read(out)
        assert_same_model(m, back)
        ref = pygismo_patches(out, tmp_path)
        assert len(ref) == m.n_patches
        for i, (p, g) in enumerate(zip(m.patches, ref)):
            prm = random_params(p, 20, seed=i)
            x = evaluate_volume(p.knots, p.degrees, m.patch_points(m.control_points(0), i),
                                prm, weights=p.weights)
            assert np.allclose(x, np.asarray(g.eval(prm.T)).T, rtol=0, atol=1e-12)


def test_sniff(shared_data, tmp_path):
    for p in volume_files(shared_data):
        assert gismo.sniff(p, p.read_bytes()[:4096]), p
    assert not gismo.sniff("a.xml", b'<?xml version="1.0"?>\n<xml><Function/></xml>')
    assert not gismo.sniff("a.xml", b"<root><Geometry/></root>")
    exnode = next((shared_data / "opencmiss_examples").rglob("*.exnode"))
    assert not gismo.sniff(exnode, exnode.read_bytes()[:4096])


# ------------------------------------------------------------ time series
@pytest.fixture
def series(shared_data, tmp_path):
    """Four geometry frames and scalar/vector/tensor field frames written in tmp_path."""
    base = gismo.read(shared_data / SPLINEPY_ASCII)  # 4 patches, B-spline and NURBS
    x0 = base.control_points(0)
    T = 4
    frames = np.stack([x0 * (1 + 0.1 * t) + [0.5 * t, 0, -t] for t in range(T)])
    disp = frames - x0
    pres = frames[..., :1] ** 2
    stress = np.concatenate([frames, 2 * frames], axis=-1)
    m = igavox.from_arrays(patches=base.patches, control_points=frames, fields={
        "disp": {"values": disp, "kind": "vector"},
        "p": {"values": pres, "kind": "scalar"},
        "sigma": {"values": stress, "kind": "tensor"}})
    for t in range(T):
        gismo.write(m, tmp_path / f"step_{t:02d}.xml", frame=t)
        for name in ("disp", "p", "sigma"):
            gismo.write(m, tmp_path / f"{name}_{t:02d}.xml", frame=t, field=name,
                        encoding="B64Float64" if name == "sigma" else "ASCII")
    return m, tmp_path


def test_time_series_with_fields(series):
    ref, d = series
    paths = sorted(str(p) for p in d.glob("p_*.xml"))
    m = igavox.load(str(d / "step_*.xml"), times=[0.0, 0.5, 1.0, 2.0],
                    fields={"disp": str(d / "disp_*.xml"), "p": paths,
                            "sigma": str(d / "sigma_*.xml")},
                    field_units={"p": "Pa"})
    assert m.n_frames == 4 and m.n_patches == 4
    assert np.array_equal(m.times, [0.0, 0.5, 1.0, 2.0])
    assert m.metadata["files"] == sorted(str(p) for p in d.glob("step_*.xml"))
    assert {n: f.kind for n, f in m.fields.items()} == {"disp": "vector", "p": "scalar",
                                                      "sigma": "tensor"}
    assert m.fields["p"].units == "Pa" and m.fields["disp"].units == ""
    for t in (2, 0, 3, 1):
        assert np.array_equal(m.control_points(t), ref.control_points(t))
        for name in ("disp", "p", "sigma"):
            assert np.array_equal(m.fields[name].frame(t), ref.fields[name].frame(t))
    m.validate(all_frames=True)
    assert np.array_equal(gismo.read(d / "step_00.xml").times, [0.0])


def test_field_matches_pygismo_evaluation(series):
    """A written tensor field file read by G+Smo evaluates like igavox's field."""
    ref, d = series
    m = gismo.read(d / "step_02.xml", fields={"sigma": d / "sigma_02.xml"})
    vals = m.fields["sigma"].frame(0)
    g = pygismo_patches(d / "sigma_02.xml", d)
    for i, p in enumerate(m.patches):
        prm = random_params(p, 30, seed=i)
        x = evaluate_volume(p.knots, p.degrees, m.patch_points(vals, i), prm,
                            weights=p.weights)
        xr = np.asarray(g[i].eval(prm.T)).T
        assert xr.shape == (30, 6)
        assert np.allclose(x, xr, rtol=0, atol=1e-12)


def test_frames_are_read_lazily(series, monkeypatch):
    _, d = series
    parsed = []
    real = gismo.read_file

    def counting(path, *args, **kwargs):
        parsed.append(Path(path).name)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(gismo, "read_file", counting)
    m = gismo.read(sorted(d.glob("step_*.xml")), fields={"p": str(d / "p_*.xml")})
    # Model validation looks at the first and last frame only
    assert sorted(parsed) == ["p_00.xml", "p_03.xml", "step_00.xml", "step_03.xml"]
    parsed.clear()
    m.control_points(1)
    m.control_points(1)
    assert parsed == ["step_01.xml"]
    m.fields["p"].frame(2)
    assert parsed == ["step_01.xml", "p_02.xml"]
    frames = m.frames
    assert len(frames) == 4 and frames[-1].shape == (m.n_control_points, 3)
    with pytest.raises(IndexError):
        frames[4]


def _write_with_knots(model, path, patch, direction, knots):
    pats = list(model.patches)
    p = pats[patch]
    kn = list(p.knots)
    kn[direction] = np.asarray(knots, dtype=np.float64)
    pats[patch] = Patch(degrees=p.degrees, knots=tuple(kn), weights=p.weights)
    gismo.write(Model(patches=pats, control_points=model.control_points(0)), path)


def test_topology_mismatch_between_frames(series):
    ref, d = series
    # patch 1 has v knots 0 0 0.5 1 1; move the interior knot in frame 2
    _write_with_knots(ref, d / "step_02.xml", 1, 1, [0, 0, 0.4, 1, 1])
    m = igavox.load(str(d / "step_*.xml"))  # lazy: frame 2 not parsed yet
    with pytest.raises(FormatError) as exc:
        m.control_points(2)
    msg = str(exc.value)
    assert msg.startswith(str(d / "step_02.xml"))
    assert "patch 1: topology differs from the first frame (knots in v)" in msg
    # a mismatch in the last frame is found at load time
    _write_with_knots(ref, d / "step_03.xml", 3, 2, [0, 0, 0, 2, 2, 2])
    with pytest.raises(FormatError, match=r"step_03\.xml: patch 3: topology differs"):
        igavox.load(str(d / "step_*.xml"))


def test_weights_and_field_mismatch(series):
    ref, d = series
    pats = list(ref.patches)
    w = pats[2].weights.copy()
    w[0, 0, 0] = 0.5
    pats[2] = Patch(degrees=pats[2].degrees, knots=pats[2].knots, weights=w)
    gismo.write(Model(patches=pats, control_points=ref.control_points(3)), d / "step_03.xml")
    with pytest.raises(FormatError, match=r"step_03\.xml: patch 2: .*\(weights\)"):
        gismo.read(sorted(d.glob("step_*.xml")))
    # field basis differs from the geometry
    _write_with_knots(ref, d / "bad_field.xml", 1, 1, [0, 0, 0.3, 1, 1])
    with pytest.raises(FormatError) as exc:
        gismo.read(d / "step_00.xml", fields={"u": d / "bad_field.xml"})
    assert str(exc.value).startswith(str(d / "bad_field.xml"))
    assert "field 'u': patch 1: basis differs from the geometry (knots in v)" in str(exc.value)
    with pytest.raises(FormatError, match="2 files for 1 geometry frames"):
        gismo.read(d / "step_00.xml", fields={"p": [d / "p_00.xml", d / "p_01.xml"]})
    with pytest.raises(FormatError, match="field_units"):
        gismo.read(d / "step_00.xml", field_units={"q": "m"})


# ------------------------------------------------------------- bad input
GOOD = SPLINEPY_ASCII  # patches 100..103 in file order; the edits hit patch 2 (id 102)


def _edit(shared_data, tmp_path, fn, name="bad.xml") -> Path:
    text = (shared_data / GOOD).read_text()
    start = text.index('<Geometry id="102"')
    end = text.index("</Geometry>", start)
    new = fn(text[start:end])
    assert new != text[start:end]
    p = tmp_path / name
    p.write_text(text[:start] + new + text[end:])
    return p


def _lines_removed(s, tag, n):
    a = s.index(f"<{tag}")
    head, body = s[:a], s[a:]
    lines = body.split("\n")
    return head + "\n".join(lines[:1] + lines[1 + n:])


EDITS = {
    "missing coefs": (lambda s: re.sub(r"<coefs.*?</coefs>", "", s, flags=re.S),
                      "has no <coefs>"),
    "wrong coef count": (lambda s: _lines_removed(s, "coefs", 1),
                         "coefs: 51 values, expected 54"),
    "odd number of values": (lambda s: s.replace("2.0 2.0 1.0</coefs>", "2.0 2.0</coefs>"),
                             "coefs: 53 values, expected 54"),
    "non-monotone knots": (lambda s: s.replace("0.0 0.0 0.5 1.0 1.0", "0.0 0.0 1.0 0.5 1.0"),
                           "knot vector in v is not non-decreasing"),
    "zero weight": (lambda s: s.replace('<weights format="ASCII">1.0',
                                        '<weights format="ASCII">0.0'),
                    "weight 0 is not positive"),
    "weight count": (lambda s: _lines_removed(s, "weights", 2),
                     "weights: 16 values, expected 18"),
    "NaN coef": (lambda s: s.replace("2.0 1.5 0.5", "2.0 nan 0.5"),
                 "coefs: row 9 (control point 9 in file order) is NaN or inf"),
    "non-numeric": (lambda s: s.replace("2.0 1.5 0.5", "2.0 1,5 0.5"),
                    "coefs: value 28 ('1,5') is not a number"),
    "unknown type": (lambda s: s.replace('type="TensorNurbs3"', 'type="THBSplineX"'),
                     "unknown Geometry type 'THBSplineX'"),
    "2-D type": (lambda s: s.replace('type="TensorNurbs3"', 'type="TensorNurbs2"'),
                 "is a 2-D geometry"),
    "2-D space": (lambda s: s.replace('geoDim="3"', 'geoDim="2"'),
                  "coefs geoDim 2; expected 3"),
    "missing degree": (lambda s: s.replace('degree="1" ', "", 1),
                       "knot vector in u has no degree attribute"),
    "bad format": (lambda s: s.replace('format="ASCII"', 'format="B32"', 1),
                   "unknown data format 'B32'"),
    "broken XML": (lambda s: s.replace("</weights>", "</weight>"),
                   "not well-formed XML"),
    "two bases": (lambda s: re.sub(r'<Basis index="2".*?</Basis>', "", s, flags=re.S),
                  "has 2 <Basis> children, expected 3"),
}


@pytest.mark.parametrize("case", sorted(EDITS))
def test_bad_patch_gives_error_naming_file_and_patch(shared_data, tmp_path, case):
    fn, expect = EDITS[case]
    p = _edit(shared_data, tmp_path, fn)
    with pytest.raises((FormatError, ModelError)) as exc:
        igavox.load(p)
    msg = str(exc.value)
    assert msg.startswith(str(p)), msg
    assert "patch 2" in msg, msg
    assert expect in msg, msg


def test_bad_base64(shared_data, tmp_path):
    text = (shared_data / SPLINEPY_B64).read_text()
    p = tmp_path / "bad64.xml"
    p.write_text(text.replace('format="B64Float64">1Yyh', 'format="B64Float64">1Y*h', 1))
    with pytest.raises(FormatError, match=r"bad64\.xml: patch 0: weights: bad base64"):
        gismo.read(p)
    p.write_text(text.replace('format="B64Float64">1Yyh', 'format="B64Float64">1Yy', 1))
    with pytest.raises(FormatError, match=r"bad64\.xml: patch 0: weights: bad base64"):
        gismo.read(p)


@pytest.mark.parametrize("content, expect", [
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not"),
    ("hello, not xml at all", "not well-formed XML"),
    ("<xml><Function type='FunctionExpr'/></xml>", "no <Geometry> or <MultiPatch>"),
    ("<root><Geometry/></root>", "root element is <root>"),
    ("<xml><MultiPatch parDim='3'><patches type='id_range'>0 1</patches></MultiPatch>"
     "<Geometry id='0' type='TensorBSpline3'/></xml>", "no <Geometry id=\"1\">"),
    ("<xml><Geometry type='TensorBSpline2'><Basis type='TensorBSplineBasis2'/>"
     "</Geometry></xml>", "patch 0: <Geometry type=\"TensorBSpline2\"> is a 2-D geometry"),
    ("<xml><Geometry type='BSpline'/></xml>", "patch 0: <Geometry type=\"BSpline\"> is a 1-D"),
])
def test_bad_files(tmp_path, content, expect):
    p = tmp_path / "bad.xml"
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content)
    with pytest.raises(FormatError) as exc:
        gismo.read(p)
    assert str(exc.value).startswith(str(p)) and expect in str(exc.value), str(exc.value)


def test_broken_xml_names_the_patch(shared_data, tmp_path):
    text = (shared_data / GOOD).read_text()
    p = tmp_path / "cut.xml"
    p.write_text(text[: text.index('<Geometry id="103"') + 200])  # truncated in patch 3
    with pytest.raises(FormatError, match=r"cut\.xml: not well-formed XML .* in patch 3"):
        gismo.read(p)


def test_comment_before_declaration(shared_data, tmp_path):
    src = shared_data / "gismo/hist2014/pole_u2p.xml"
    assert not src.read_text().lstrip().startswith("<?xml")
    with pytest.raises(ET.ParseError):  # why the reader must strip the declaration
        ET.fromstring(src.read_bytes())
    assert gismo.read(src).n_patches == 2
