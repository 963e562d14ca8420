"""igavox.from_pygismo against G+Smo's own evaluation (gsGeometry.eval)."""

from __future__ import annotations

import numpy as np
import pytest

import igavox
from igavox.errors import ModelError
from igavox.spline.evaluate import evaluate_volume

gs = pytest.importorskip("pygismo")


def bspline(rng, dim=3, knots=([0, 0, 0, 0.3, 1, 1, 1], [0, 0, 1, 1],
                               [0, 0, 0, 0, 0.6, 0.6, 1, 1, 1, 1])):
    kvs = [gs.nurbs.gsKnotVector(np.array(k, float), d) for k, d in zip(knots, (2, 1, 3))]
    basis = gs.nurbs.gsTensorBSplineBasis3(*kvs)
    return gs.nurbs.gsTensorBSpline3(basis, rng.random((basis.size(), dim)))


def evaluate(model, patch, prm, values=None, frame=0):
    p = model.patches[patch]
    vals = model.control_points(frame) if values is None else values
    return evaluate_volume(p.knots, p.degrees, model.patch_points(vals, patch), prm,
                           weights=p.weights)


def gismo_eval(g, prm):
    return np.asarray(g.eval(np.ascontiguousarray(prm.T))).T


def test_bspline_geometry_and_fields_match_eval():
    rng = np.random.default_rng(1)
    geo, temp, vel = bspline(rng), bspline(rng, dim=1), bspline(rng, dim=3)
    m = igavox.from_pygismo(geo, fields={"T": {"values": temp, "units": "K"}, "v": vel},
                            time_unit="s")
    assert m.patches[0].degrees == (2, 1, 3) and not m.rational
    assert m.fields["T"].kind == "scalar" and m.fields["v"].kind == "vector"
    assert m.metadata["time_unit"] == "s"
    prm = rng.random((80, 3))
    assert np.abs(evaluate(m, 0, prm) - gismo_eval(geo, prm)).max() <= 1e-10
    for name, g in (("T", temp), ("v", vel)):
        got = evaluate(m, 0, prm, m.fields[name].frame(0))
        assert np.abs(got - gismo_eval(g, prm)).max() <= 1e-10


def test_nurbs_multipatch_series_matches_eval(tmp_path):
    # pygismo binds no NURBS class: G+Smo reads a rational multipatch from XML
    rng = np.random.default_rng(2)
    k = np.array([0, 0, 0, 0.4, 1, 1, 1.0])
    pats = [{"degrees": (2, 2, 2), "knots": (k, k, k), "weights": 0.4 + rng.random((4, 4, 4))},
            {"degrees": (2, 2, 2), "knots": (k, k, k)}]
    frames, fields, sources = [], [], []
    for t in range(2):
        src = igavox.from_arrays(patches=pats, control_points=[rng.random((4, 4, 4, 3)),
                                                               rng.random((4, 4, 4, 3))])
        igavox.io.gismo.write(src, tmp_path / f"g{t}.xml", encoding="B64Float64")
        fd = gs.io.gsFileData(str(tmp_path / f"g{t}.xml"))
        mp = gs.core.gsMultiPatch()
        assert fd.getFirst(mp)
        frames.append(mp)
        sources.append(src)
        fields.append([rng.random(64), rng.random(64)])   # coefficients, G+Smo order
    m = igavox.from_pygismo(frames, fields={"p": fields})
    assert m.n_frames == 2 and m.n_patches == 2 and m.patches[0].rational
    assert not m.patches[1].rational
    # through G+Smo's 17-digit XML every double comes back bit for bit
    assert np.array_equal(m.patches[0].weights, sources[0].patches[0].weights)
    for t in range(2):
        assert np.array_equal(m.control_points(t), sources[t].control_points(0))
    prm = rng.random((60, 3))
    for t, mp in enumerate(frames):
        for i in range(2):
            g = mp.patch(i)
            assert np.abs(evaluate(m, i, prm, frame=t) - gismo_eval(g, prm)).max() <= 1e-10
            # the same coefficients set on G+Smo's own patch: rational like the geometry
            g.setCoefs(np.c_[fields[t][i], fields[t][i], fields[t][i]])
            got = evaluate(m, i, prm, m.fields["p"].frame(t))[:, 0]
            assert np.abs(got - gismo_eval(g, prm)[:, 0]).max() <= 1e-10


def test_what_cannot_be_represented_is_an_error():
    rng = np.random.default_rng(3)
    kv = gs.nurbs.gsKnotVector(np.array([0, 0, 0, 0.5, 1, 1, 1.0]), 2)
    thb = gs.hsplines.gsTHBSplineBasis3(gs.nurbs.gsTensorBSplineBasis3(kv, kv, kv))
    with pytest.raises(ModelError, match="hierarchical THB"):
        igavox.from_pygismo(gs.hsplines.gsTHBSpline3(thb, rng.random((thb.size(), 3))))
    surf = gs.nurbs.gsTensorBSpline2(gs.nurbs.gsTensorBSplineBasis2(kv, kv),
                                     rng.random((16, 3)))
    with pytest.raises(ModelError, match="2-D G\\+Smo geometry"):
        igavox.from_pygismo(surf)
    geo = bspline(rng)
    with pytest.raises(ModelError, match="not a G\\+Smo multipatch"):
        igavox.from_pygismo(geo, fields={"T": gs.core.gsFunctionExpr("x", 3)})
    other = bspline(rng, dim=1, knots=([0, 0, 0, 0.5, 1, 1, 1], [0, 0, 1, 1],
                                       [0, 0, 0, 0, 0.6, 0.6, 1, 1, 1, 1]))
    with pytest.raises(ModelError, match="field 'T': patch 0: basis differs"):
        igavox.from_pygismo(geo, fields={"T": other})
    with pytest.raises(ModelError, match="frame 1: patch 0: basis differs from frame 0"):
        igavox.from_pygismo([[geo], [bspline(rng, knots=([0, 0, 0, 0.5, 1, 1, 1], [0, 0, 1, 1],
                                                        [0, 0, 0, 0, 0.6, 0.6, 1, 1, 1, 1]))]])


def test_one_patch_series_with_a_field_per_frame():
    rng = np.random.default_rng(4)
    geos = [bspline(rng) for _ in range(3)]
    temps = [bspline(rng, dim=1) for _ in range(3)]
    m = igavox.from_pygismo([[g] for g in geos], fields={"T": temps}, times=[0, 0.1, 0.2])
    assert m.n_frames == 3
    prm = rng.random((30, 3))
    for t in range(3):
        assert np.abs(evaluate(m, 0, prm, frame=t) - gismo_eval(geos[t], prm)).max() <= 1e-10
        got = evaluate(m, 0, prm, m.fields["T"].frame(t))
        assert np.abs(got - gismo_eval(temps[t], prm)).max() <= 1e-10
