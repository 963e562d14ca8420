"""Model validation: every bad input is rejected with a message naming the place."""

import numpy as np
import pytest

import igavox
from igavox.errors import ModelError
from igavox.model import Field, Model, Patch


def _grid(n=3):
    g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, n)], indexing="ij"), -1)
    return g.reshape(-1, 3)


K2 = np.array([0, 0, 0, 1, 1, 1.0])


def _model(**kw):
    patches = kw.pop("patches", [Patch(degrees=(2, 2, 2), knots=(K2, K2, K2))] * 2)
    cps = kw.pop("control_points", np.stack([np.concatenate([_grid(), _grid() + 2])] * 3))
    return Model(patches=patches, control_points=cps, source="m.xml", **kw)


def test_valid_model_sizes():
    m = _model()
    assert (m.n_patches, m.n_frames, m.n_control_points, m.n_elements) == (2, 3, 54, 2)
    assert m.n_faces == 12
    assert np.array_equal(m.patch_points(m.control_points(1), 1).reshape(-1, 3), _grid() + 2)


@pytest.mark.parametrize("knots, message", [
    (np.array([0, 0, 0, 0.6, 0.4, 1, 1, 1.0]), "not non-decreasing"),
    (np.array([0, 0, 1, 1.0]), "needs at least 6"),
    (np.array([0, 0, 0.5, 1, 1, 1.0]), "not open"),
    (np.array([0, 0, 0, np.nan, 1, 1, 1.0]), "NaN or inf"),
    (np.array([0, 0, 0, 0.5, 0.5, 0.5, 1, 1, 1.0]), "repeated 3 times"),
])
def test_bad_knot_vectors(knots, message):
    p = Patch(degrees=(2, 2, 2), knots=(K2, knots, K2))
    good = Patch(degrees=(2, 2, 2), knots=(K2, K2, K2))
    n = good.n_control_points + p.n_control_points if p.n_control_points > 0 else 27
    with pytest.raises(ModelError) as e:
        Model(patches=[good, p], control_points=np.zeros((1, max(n, 27), 3)), source="m.xml")
    assert "m.xml" in str(e.value) and "patch 1" in str(e.value)
    assert "knot vector in v" in str(e.value) and message in str(e.value)


def test_wrong_control_point_count():
    with pytest.raises(ModelError, match=r"m\.xml: frame 0: control points have shape "
                                         r"\(53, 3\), expected \(54, 3\)"):
        _model(control_points=np.zeros((3, 53, 3)))


@pytest.mark.parametrize("w, message", [(0.0, "not positive"), (-1.0, "not positive"),
                                        (np.inf, "NaN or inf")])
def test_bad_weights(w, message):
    weights = np.ones((3, 3, 3))
    weights[1, 2, 0] = w
    p = Patch(degrees=(2, 2, 2), knots=(K2, K2, K2), weights=weights)
    with pytest.raises(ModelError, match=f"m.xml: patch 1: .*{message}"):
        _model(patches=[Patch(degrees=(2, 2, 2), knots=(K2, K2, K2)), p])


def test_weights_of_wrong_shape():
    p = Patch(degrees=(2, 2, 2), knots=(K2, K2, K2), weights=np.ones((3, 3, 2)))
    with pytest.raises(ModelError, match="patch 0: 18 weights"):
        _model(patches=[p, p])


def test_nan_control_point_names_frame_and_patch():
    cps = np.stack([np.concatenate([_grid(), _grid() + 2])] * 3)
    cps[2, 30, 1] = np.nan
    with pytest.raises(ModelError, match="m.xml: frame 2: patch 1: control point 3 is NaN"):
        _model(control_points=cps)


def test_nan_in_middle_frame_found_by_full_validation():
    cps = np.stack([np.concatenate([_grid(), _grid() + 2])] * 3)
    cps[1, 0, 0] = np.inf
    m = _model(control_points=cps)  # default validation reads first and last frame
    with pytest.raises(ModelError, match="frame 1: patch 0"):
        m.validate(all_frames=True)


def test_bad_degree():
    p = Patch(degrees=(0, 2, 2), knots=(np.array([0, 1.0]), K2, K2))
    with pytest.raises(ModelError, match="patch 0: degree in u is 0"):
        _model(patches=[p])


def test_field_shape_mismatch():
    f = Field(name="p", kind="scalar", location="control_points", values=np.zeros((3, 50, 1)))
    with pytest.raises(ModelError, match=r"field 'p'.*shape \(50, 1\), expected \(54, 1\)"):
        _model(fields=[f])


def test_field_frame_count_mismatch():
    f = Field(name="v", kind="vector", location="control_points", values=np.zeros((2, 54, 3)))
    with pytest.raises(ModelError, match="field 'v': 2 frames of values"):
        _model(fields=[f])


def test_gauss_field_shape_and_positions():
    g = np.array([0.2, 0.5, 0.8])
    ok = Field(name="E", kind="tensor", location="gauss_points",
               values=np.zeros((3, 2, 27, 6)), gauss_points=(g, g, g))
    _model(fields=[ok])
    bad = Field(name="E", kind="tensor", location="gauss_points",
                values=np.zeros((3, 2, 26, 6)), gauss_points=(g, g, g))
    with pytest.raises(ModelError, match="expected \\(2, 27, 6\\)"):
        _model(fields=[bad])
    outside = Field(name="E", kind="tensor", location="gauss_points",
                    values=np.zeros((3, 2, 27, 6)), gauss_points=(g, g, g + 0.5))
    with pytest.raises(ModelError, match="direction 2"):
        _model(fields=[outside])


def test_nan_field_value():
    v = np.zeros((3, 54, 3))
    v[2, 5, 1] = np.nan
    with pytest.raises(ModelError, match="frame 2: field 'v': values contain NaN"):
        _model(fields=[Field(name="v", kind="vector", location="control_points", values=v)])


def test_frame_times():
    with pytest.raises(ModelError, match="not increasing"):
        _model(times=[0, 2, 1])
    with pytest.raises(ModelError, match="2 frame times for 3 frames"):
        _model(times=[0, 1])


def test_from_arrays_rejects_grid_of_wrong_shape():
    with pytest.raises(ModelError, match=r"patch 0: control points: shape .*expected "
                                         r"\(T, 3, 3, 3, C\)"):
        igavox.from_arrays(patches=[{"degrees": (2, 2, 2), "knots": (K2, K2, K2)}],
                           control_points=[np.zeros((2, 3, 3, 2, 3))])


def test_from_arrays_topology_checked_before_shapes():
    bad = np.array([0, 0, 0, 0.7, 0.3, 1, 1, 1.0])
    with pytest.raises(ModelError, match="patch 0: knot vector in w is not non-decreasing"):
        igavox.from_arrays(patches=[{"degrees": (2, 2, 2), "knots": (K2, K2, bad)}],
                           control_points=[np.zeros((1, 3, 3, 5, 3))])
