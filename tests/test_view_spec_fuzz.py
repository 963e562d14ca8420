"""The view spec under random input (hypothesis): built and drawable, or refused.

Whatever dict or JSON text it is given, :class:`igavox.view.ViewSpec` either
builds a spec that reads back equal to itself (``to_dict`` / ``from_dict``,
``to_json`` / ``from_json``) and that can be drawn once resolved against a
store (finite camera vectors and tables, colour-bar ticks), or raises
:class:`~igavox.errors.IgavoxError`; nothing else.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings, strategies as st  # noqa: E402

from _viewer_store import make_store  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402
from igavox.store import VoxelStore  # noqa: E402
from igavox.view import ViewSpec, camera_basis, label_table, resolve, transfer_function  # noqa: E402
from igavox.viewer.views import ticks  # noqa: E402

SETTINGS = settings(max_examples=150, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])

# numbers a client may send: ordinary, tiny, huge, at the edges, non-finite
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10, 10), st.floats(0, 1),
    st.sampled_from([0, 1, -1, 0.5, 1e-300, 5e-324, 1e300, 1e308, -1e308, 1e15, 1e16,
                     179, 179.5, 180, 0.1, 0.05, 1e-12, 1e30, 1e31, 2 ** 31, 2 ** 63,
                     10 ** 400]),
    st.integers(-10, 100), st.integers(), st.booleans())
SCALARS = st.one_of(NUMBERS, st.none(), st.text(max_size=12),
                    st.sampled_from(["x", "-z", "viridis", "magma_r", "red", "#fff",
                                     "glasbey", "perspective", "orthographic", "slice",
                                     "clip", "labels", "field", "temp", "soft_ramp"]))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=12)
VEC3 = st.one_of(st.lists(NUMBERS, min_size=3, max_size=3), VALUES)


def mostly(valid: st.SearchStrategy, junk: st.SearchStrategy = VALUES) -> st.SearchStrategy:
    """A key's value: mostly a plausible one (so that whole specs get built), now and
    then anything."""
    return st.integers(0, 7).flatmap(lambda k: junk if k == 0 else valid)


def unit(lo, hi):
    return st.floats(lo, hi, allow_nan=False)


def coords(lo=-50.0, hi=50.0):
    return st.lists(st.one_of(unit(lo, hi), unit(lo, hi), NUMBERS), min_size=3, max_size=3)


def keyed(keys: dict) -> st.SearchStrategy:
    """Dicts of some of ``keys``, each with its strategy."""
    return st.fixed_dictionaries({}, optional=keys)


CAMERA = keyed({
    "projection": mostly(st.sampled_from(["perspective", "orthographic"]),
                         st.sampled_from(["fisheye", 3])),
    "position": mostly(st.one_of(st.none(), coords())),
    "focal_point": mostly(st.one_of(st.none(), coords(-5, 5))),
    "up": mostly(st.one_of(st.sampled_from(["x", "y", "z", "-y"]), coords(-1, 1))),
    "fov": mostly(st.one_of(unit(0.05, 180), NUMBERS)),
    "ortho_scale": mostly(st.one_of(st.none(), unit(1e-6, 1e6), NUMBERS))})
PLANE = keyed({"enabled": mostly(st.booleans()),
               "normal": mostly(st.one_of(st.sampled_from(["x", "-z"]), coords(-1, 1))),
               "point": mostly(st.one_of(st.none(), coords())),
               "mode": mostly(st.sampled_from(["clip", "slice"])),
               "opacity": mostly(unit(0, 1), NUMBERS)})
SPEC = keyed({
    "version": mostly(st.just(1), NUMBERS), "camera": mostly(CAMERA),
    "mode": mostly(st.sampled_from(["field", "labels"]), st.sampled_from(["surface", 1])),
    "field": mostly(st.one_of(st.none(), st.sampled_from(["temp", "pressure"])),
                    st.sampled_from(["nope", "", 3])),
    "colormap": mostly(st.one_of(st.sampled_from(["viridis", "magma_r", "glasbey"]),
                                 st.lists(st.one_of(coords(0, 1), st.sampled_from(
                                     ["red", "#00f", "rgb(300, 0, 0)", "bad"])),
                                     min_size=2, max_size=4))),
    "range": mostly(st.one_of(st.none(), st.lists(NUMBERS, min_size=2, max_size=2),
                              st.tuples(unit(-1e3, 1e3), unit(-1e3, 1e3)).map(sorted))),
    "opacity": mostly(st.one_of(st.sampled_from(["ramp", "tent"]),
                                st.lists(st.tuples(unit(0, 1), unit(0, 1)), min_size=2,
                                         max_size=4).map(sorted))),
    "density": mostly(st.one_of(st.none(), unit(0, 10), NUMBERS)),
    "step": mostly(unit(0.01, 64), NUMBERS),
    "volume": mostly(st.booleans()),
    "planes": mostly(st.lists(mostly(PLANE), max_size=4)),
    "background": mostly(st.one_of(coords(0, 1), st.sampled_from(["white", "#123456"]))),
    "shading": mostly(keyed({"enabled": st.booleans(), "ambient": mostly(unit(0, 1), NUMBERS),
                             "shininess": mostly(unit(1, 1024), NUMBERS)})),
    "labels": mostly(keyed({"opacity": mostly(unit(0, 1), NUMBERS),
                            "hidden": mostly(st.lists(st.integers(0, 5), max_size=3),
                                             st.lists(NUMBERS, max_size=3)),
                            "highlight": mostly(st.lists(st.integers(0, 5), max_size=3),
                                                st.lists(NUMBERS, max_size=3)),
                            "colormap": mostly(st.sampled_from(["glasbey", "tab10"]))})),
    "frame": mostly(st.integers(0, 5), NUMBERS),
    "frames": mostly(keyed({"start": mostly(st.integers(0, 5), NUMBERS),
                            "stop": mostly(st.one_of(st.none(), st.integers(0, 9)), NUMBERS),
                            "stride": mostly(st.integers(1, 3), NUMBERS)})),
    "fps": mostly(unit(0.01, 1000), NUMBERS), "loop": mostly(st.booleans()),
    "colorbar": mostly(st.booleans()), "time_label": mostly(st.booleans()),
    "size": mostly(st.one_of(st.none(), st.lists(st.integers(1, 4000), min_size=2,
                                                  max_size=2)), st.lists(NUMBERS, max_size=3)),
})


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return VoxelStore.open(make_store(tmp_path_factory.mktemp("fuzz") / "s.zarr"))


def assert_drawable(spec: ViewSpec, store) -> None:
    """A resolved spec that both renderers can draw: finite camera and tables."""
    cam = spec.camera
    f, r, u = camera_basis(cam)
    for vec in (f, r, u, cam.position, cam.focal_point):       # in the viewer's precision
        assert np.all(np.isfinite(np.asarray(vec, np.float32))), spec
    for a, b in ((f, r), (f, u), (r, u)):
        assert abs(float(np.dot(a, b))) < 1e-6
    t = math.tan(math.radians(cam.fov) / 2)
    assert math.isfinite(t) and t > 0 and math.isfinite(1 / t)
    assert math.isfinite(cam.ortho_scale) and math.isfinite(1 / cam.ortho_scale)
    assert cam.ortho_scale > 0
    assert np.isfinite(np.float32(1 / cam.ortho_scale)) and np.float32(cam.ortho_scale) > 0
    for p in spec.planes:
        assert np.all(np.isfinite(p.point)) and math.isclose(math.hypot(*p.normal), 1.0)
    if spec.field is not None:
        tf = transfer_function(spec)
        assert np.all(np.isfinite(tf.table)) and tf.vmax > tf.vmin
        lo, hi = np.float32(tf.vmin), np.float32(tf.vmax)      # the viewer's precision
        assert np.isfinite(hi - lo) and hi - lo > 0
        ticks(tf.vmin, tf.vmax)
    assert np.all(np.isfinite(label_table(spec, 3)))


def check(d, store) -> None:
    try:
        spec = ViewSpec.from_dict(d)
    except IgavoxError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 600, str(exc)
        return
    assert ViewSpec.from_dict(spec.to_dict()) == spec
    assert ViewSpec.from_json(spec.to_json()) == spec
    assert json.loads(json.dumps(spec.to_dict(), allow_nan=False)) == spec.to_dict()
    try:
        r = resolve(spec, store, size=(320, 200))
    except IgavoxError:
        return
    assert ViewSpec.from_dict(r.to_dict()) == r
    assert_drawable(r, store)


@SETTINGS
@given(d=SPEC)
@example(d={"camera": {"fov": 1e-300}})                   # framed from beyond single precision
@example(d={"range": [0, 5e-324]})                        # no width to map colours over
@example(d={"range": [-1e308, 1e308]})
@example(d={"camera": {"projection": "orthographic", "ortho_scale": 1e-300}})
@example(d={"camera": {"position": [1e300, 0, 0]}})
@example(d={"camera": {"position": [0, 0, 1], "focal_point": [0, 0, 1]}})
@example(d={"planes": [{"normal": [1e200, 1e200, 0]}]})  # a norm that overflows
@example(d={"frame": 10 ** 400})
def test_spec_dicts_build_a_drawable_spec_or_raise_igavox_error(store, d):
    check(d, store)


@SETTINGS
@given(d=VALUES)
def test_any_json_value_builds_a_spec_or_raises_igavox_error(store, d):
    check(d, store)
    check({"camera": d}, store)


@SETTINGS
@given(text=st.one_of(st.text(max_size=60), st.binary(max_size=60),
                      st.builds(lambda d: json.dumps(d), VALUES),
                      st.sampled_from(['{"camera": {"fov": NaN}}', '{"range": [0, Infinity]}',
                                       '{"frame": 1e999}', '{"a": ' * 40 + '1' + '}' * 40,
                                       '{"frame": ' + "9" * 500 + '}', '{"fov": -Infinity}',
                                       '{"colormap": "\\ud800"}'])))
def test_json_text_builds_a_spec_or_raises_igavox_error(store, text):
    if isinstance(text, str) and not text.lstrip().startswith("{"):
        text = "{" + text          # text, not a file name
    try:
        spec = ViewSpec.from_json(text)
    except IgavoxError as exc:
        assert "\n" not in str(exc)
        return
    assert ViewSpec.from_json(spec.to_json()) == spec


@SETTINGS
@given(text=st.one_of(st.text(max_size=40), st.binary(max_size=40)))
def test_strict_json_parses_or_raises_igavox_error(text):
    from igavox.view.spec import parse_json
    try:
        obj = parse_json(text, "body")
    except IgavoxError as exc:
        assert str(exc).startswith("body: ")
        return
    json.dumps(obj, allow_nan=False)          # no NaN or Infinity got through
