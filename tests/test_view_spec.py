"""The view spec: JSON round trip, defaults, every error path, store-dependent defaults, tables."""

import json
import os

import numpy as np
import pytest

from igavox.errors import IgavoxError
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.view import (Camera, Plane, ViewSpec, colormap_table, default_view, label_table,
                         mean_chord, resolve, transfer_function)
from igavox.view.quantize import dequantize, quantize
from igavox.grid import VoxelGrid

FULL = {
    "version": 1,
    "camera": {"projection": "orthographic", "position": [1, 2, 3], "focal_point": [0, 0, 0],
               "up": "y", "fov": 45, "ortho_scale": 2.5},
    "mode": "labels", "field": "p", "colormap": ["red", "#00ff00", [0, 0, 1]],
    "range": [-1, 2], "opacity": [[0, 0], [0.25, 0.5], [1, 1]], "density": 0.3,
    "step": 0.5, "volume": False,
    "planes": [{"normal": [0, 0, 2], "point": [0, 0, 0.1], "mode": "slice", "opacity": 0.5},
               {"enabled": False, "normal": "-x"}],
    "background": "white",
    "shading": {"enabled": True, "ambient": 0.2, "diffuse": 0.7, "specular": 0.3,
                "shininess": 8},
    "labels": {"opacity": 0.4, "hidden": [3, 1], "highlight": [0], "colormap": "tab10"},
    "frame": 1, "frames": {"start": 1, "stop": 9, "stride": 2}, "fps": 24, "loop": False,
    "colorbar": False, "time_label": False, "size": [640, 480],
}


def test_round_trip_every_key(tmp_path):
    s = ViewSpec.from_dict(FULL)
    assert s.camera.up == (0.0, 1.0, 0.0) and s.planes[0].normal == (0.0, 0.0, 1.0)
    assert s.colormap == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert s.background == (1.0, 1.0, 1.0) and s.labels.hidden == (1, 3)
    d = s.to_dict()
    assert d["version"] == 1 and json.loads(json.dumps(d)) == d
    assert ViewSpec.from_dict(d) == s
    assert ViewSpec.from_json(s.to_json()) == s
    path = tmp_path / "v.json"
    s.to_json(path)
    assert ViewSpec.from_json(path) == s and ViewSpec.from_json(str(path)) == s
    assert [p.name for p in tmp_path.iterdir()] == ["v.json"]       # no temporary left


def test_missing_keys_take_defaults():
    s = ViewSpec.from_dict({"camera": {"fov": 20}})
    assert s == ViewSpec(camera=Camera(fov=20))
    assert s.colormap == "viridis" and s.step == 1.0 and s.planes == () and s.version == 1
    assert ViewSpec.from_dict({}) == ViewSpec()
    assert ViewSpec().replace(step=2).step == 2.0


@pytest.mark.parametrize("d, where", [
    ({"bogus": 1}, "bogus: unknown key"),
    ({"camera": {"zoom": 1}}, "camera.zoom: unknown key"),
    ({"camera": {"projection": "fisheye"}}, "camera.projection"),
    ({"camera": {"position": [0, 0]}}, "camera.position"),
    ({"camera": {"position": [0, "a", 0]}}, "camera.position[1]"),
    ({"camera": {"up": [0, 0, 0]}}, "camera.up"),
    ({"camera": {"fov": 0}}, "camera.fov"),
    ({"camera": {"fov": 180}}, "camera.fov"),
    ({"camera": {"ortho_scale": -1}}, "camera.ortho_scale"),
    ({"camera": [1]}, "camera: expected an object"),
    ({"mode": "surface"}, "mode"),
    ({"field": 3}, "field"),
    ({"colormap": "nonexistent_map"}, "colormap: unknown colormap"),
    ({"colormap": ["red"]}, "colormap"),
    ({"colormap": ["red", "notacolour"]}, "colormap[1]"),
    ({"colormap": ["red", [0, 2, 0]]}, "colormap[1][1]"),
    ({"colormap": 5}, "colormap"),
    ({"range": [1, 1]}, "range"),
    ({"range": [0, float("nan")]}, "range[1]"),
    ({"range": [0]}, "range"),
    ({"opacity": "spiky"}, "opacity"),
    ({"opacity": [[0, 0]]}, "opacity"),
    ({"opacity": [[0, 0], [0.5]]}, "opacity[1]"),
    ({"opacity": [[0.5, 0], [0.2, 1]]}, "opacity[1][0]"),
    ({"opacity": [[0, 0], [1, 1.5]]}, "opacity[1][1]"),
    ({"density": -1}, "density"),
    ({"step": 0}, "step"),
    ({"step": True}, "step"),
    ({"volume": 1}, "volume"),
    ({"planes": {}}, "planes"),
    ({"planes": [{}] * 4}, "planes: at most 3"),
    ({"planes": [{"mode": "cut"}]}, "planes[0].mode"),
    ({"planes": [{}, {"normal": [0, 0, 0]}]}, "planes[1].normal"),
    ({"planes": [{"normal": "w"}]}, "planes[0].normal"),
    ({"planes": [{"opacity": 2}]}, "planes[0].opacity"),
    ({"planes": [{"enabled": "yes"}]}, "planes[0].enabled"),
    ({"planes": [{"color": 1}]}, "planes[0].color: unknown key"),
    ({"background": "nope"}, "background"),
    ({"background": [0, 0]}, "background"),
    ({"shading": {"enabled": 1}}, "shading.enabled"),
    ({"shading": {"shininess": 0.5}}, "shading.shininess"),
    ({"labels": {"opacity": -0.1}}, "labels.opacity"),
    ({"labels": {"hidden": [-1]}}, "labels.hidden[0]"),
    ({"labels": {"hidden": 3}}, "labels.hidden"),
    ({"labels": {"highlight": [1.5]}}, "labels.highlight[0]"),
    ({"labels": {"colormap": "nope_map"}}, "labels.colormap"),
    ({"frame": -1}, "frame"),
    ({"frames": {"stride": 0}}, "frames.stride"),
    ({"frames": {"start": 0.5}}, "frames.start"),
    ({"fps": 0}, "fps"),
    ({"loop": "no"}, "loop"),
    ({"colorbar": None}, "colorbar"),
    ({"size": [0, 10]}, "size[0]"),
    ({"size": [10]}, "size"),
    ({"version": 2}, "version"),
    ({"version": 0}, "version"),
    # values each renderer would take but neither can draw
    ({"camera": {"fov": 1e-300}}, "camera.fov"),
    ({"camera": {"fov": 0.05}}, "camera.fov"),
    ({"camera": {"fov": float("inf")}}, "camera.fov"),
    ({"camera": {"fov": float("nan")}}, "camera.fov"),
    ({"camera": {"ortho_scale": 1e-300}}, "camera.ortho_scale"),
    ({"camera": {"ortho_scale": 1e300}}, "camera.ortho_scale"),
    ({"camera": {"position": [1e300, 0, 0]}}, "camera.position[0]"),
    ({"camera": {"focal_point": [0, -1e16, 0]}}, "camera.focal_point[1]"),
    ({"camera": {"position": [0, 0, 1], "focal_point": [0, 0, 1]}}, "camera.focal_point"),
    ({"camera": {"position": [0, 0, 5], "focal_point": [0, 0, 0], "up": "z"}}, "camera.up"),
    ({"range": [0, 5e-324]}, "range"),
    ({"range": [1, 1 + 1e-12]}, "range"),
    ({"range": [-1e308, 1e308]}, "range[0]"),
    ({"range": [0, float("inf")]}, "range[1]"),
    ({"fps": 1e-300}, "fps"),
    ({"frame": 10 ** 400}, "frame"),
    ({"frame": 2 ** 40}, "frame"),
    ({"labels": {"hidden": [2 ** 63]}}, "labels.hidden[0]"),
    ({"planes": [{"point": [0, float("nan"), 0]}]}, "planes[0].point[1]"),
    ({"background": "hsl(0, 200%, 50%)"}, "background"),
])
def test_errors_name_the_key(d, where):
    with pytest.raises(IgavoxError) as e:
        ViewSpec.from_dict(d)
    assert str(e.value).startswith(where), str(e.value)
    assert "\n" not in str(e.value)


def test_not_an_object_and_bad_files(tmp_path):
    with pytest.raises(IgavoxError, match="view: expected an object"):
        ViewSpec.from_dict([1, 2])
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(IgavoxError, match="bad.json: not valid JSON"):
        ViewSpec.from_json(bad)
    bad.write_text('{"camera": {"fov": -3}}')
    with pytest.raises(IgavoxError, match=r"bad.json: camera.fov"):
        ViewSpec.from_json(bad)
    with pytest.raises(IgavoxError, match="missing.json: cannot read"):
        ViewSpec.from_json(tmp_path / "missing.json")


def test_bad_view_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    for content, words in [(b'\xff\xfe{"fov": 1}', "bad.json: not UTF-8 text"),
                           (b'{"camera": {"fov": NaN}}', "bad.json: not valid JSON: NaN"),
                           (b'{"range": [0, Infinity]}', "bad.json: not valid JSON: Infinity"),
                           (b'{"frame": 1e999}', "bad.json: not valid JSON: 1e999"),
                           (b'{"a": ' * 100 + b'1' + b'}' * 100, "bad.json: not valid JSON: "
                            "arrays and objects nested deeper"),
                           (b'[' * 100000 + b']' * 100000, "nested deeper"),
                           (b'{"frame": ' + b'9' * 5000 + b'}', "digits"),
                           (b'\x00\x01\x02', "bad.json: not valid JSON")]:
        bad.write_bytes(content)
        with pytest.raises(IgavoxError) as e:
            ViewSpec.from_json(bad)
        assert str(e.value).startswith(words) or words in str(e.value), str(e.value)
        assert "\n" not in str(e.value) and len(str(e.value)) < 300
    with pytest.raises(IgavoxError, match="cannot read the view spec"):
        ViewSpec.from_json("view\x00.json")
    with pytest.raises(IgavoxError, match="is not a regular file"):
        ViewSpec.from_json(tmp_path)                     # a directory
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)                                      # reading it would block
    with pytest.raises(IgavoxError, match="is not a regular file"):
        ViewSpec.from_json(fifo)
    with pytest.raises(IgavoxError, match="is not a regular file"):
        ViewSpec.from_json("/dev/zero")                  # reading it would never end


def test_vectors_normalize_without_overflow_and_read_back_equal():
    p = Plane(normal=(1e200, 1e200, 0))
    assert p.normal == pytest.approx((2 ** -0.5, 2 ** -0.5, 0))
    for v in [(1, 2, 3), (0.1, 0.7, 0.2), (1e-11, 3e-11, 0), (1e300, 1, 1)]:
        p = Plane(normal=v)
        assert Plane.from_dict(p.to_dict()) == p
        assert ViewSpec.from_json(ViewSpec(planes=[p]).to_json()).planes[0] == p


def test_direct_construction_validates():
    with pytest.raises(IgavoxError, match="fov"):
        Camera(fov=-1)
    with pytest.raises(IgavoxError, match="normal"):
        Plane(normal=(0, 0, 0))
    assert Plane(normal=(0, 3, 4)).normal == pytest.approx((0, 0.6, 0.8))


# ---------------------------------------------------------------- store defaults
def _store(tmp_path, frames, *, fields=("p",), h=0.5, origin=(0.0, 0.0, 0.0), labels=None,
           units="kPa"):
    Z, Y, X = next(iter(frames[0].values())).shape if fields else labels[0].shape
    grid = VoxelGrid(origin=origin, spacing=h, shape=(X, Y, Z))
    spec = StoreSpec(grid=grid, frame_indices=tuple(range(len(frames))),
                     times=tuple(0.1 * i for i in range(len(frames))),
                     fields=tuple(FieldSpec(name=f, units=units) for f in fields),
                     length_unit="mm", time_unit="s")
    st = VoxelStore.create_or_resume(tmp_path / "s.zarr", spec)
    for i, fr in enumerate(frames):
        lab = labels[i] if labels is not None else \
            np.where(np.isnan(next(iter(fr.values()))), 0, 1).astype(np.uint16)
        st.write_frame(i, lab, fr)
    st.finalize()
    return VoxelStore.open(tmp_path / "s.zarr")


def _ball(n=24, r=0.35):
    c = (np.arange(n) + 0.5) / n - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.sqrt(x * x + y * y + z * z) < r


def test_resolve_defaults(tmp_path):
    inside = _ball()
    rng = np.random.default_rng(0)
    frames = [{"p": np.where(inside, rng.uniform(lo, hi, inside.shape), np.nan)
               .astype(np.float32), "q": np.where(inside, 5.0, np.nan).astype(np.float32)}
              for lo, hi in ((0, 1), (-2, 0.5), (0.2, 3))]
    st = _store(tmp_path, frames, fields=("p", "q"))
    v = default_view(st)
    assert v.field == "p" and v.mode == "field"
    allp = np.stack([f["p"] for f in frames]).astype(np.float64)
    # the first view: the frame of the largest spread, the 1st to 99th percentiles
    assert v.frame == 2
    assert v.range == pytest.approx(np.percentile(allp[np.isfinite(allp)], [1, 99]))
    assert resolve(ViewSpec(), st).range == pytest.approx((np.nanmin(allp), np.nanmax(allp)))
    assert resolve(ViewSpec(field="q"), st).range == (4.5, 5.5)          # constant field
    # density: optical depth 2 over one mean chord; a ball's mean chord is 4R/3
    assert mean_chord(inside) == pytest.approx(4 / 3 * 0.35 * 24, rel=0.08)
    assert v.density == pytest.approx(2 / mean_chord(inside))
    with pytest.raises(IgavoxError, match="field: no field 'zz'"):
        resolve(ViewSpec(field="zz"), st)
    with pytest.raises(IgavoxError, match="frame: 3 out of range"):
        resolve(ViewSpec(frame=3), st)
    # planes without a point go through the grid's centre
    r = resolve(ViewSpec(planes=[{"normal": "z"}]), st)
    assert r.planes[0].point == pytest.approx((6.0, 6.0, 6.0))


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
@pytest.mark.parametrize("size", [(1920, 1080), (300, 600)])
def test_default_camera_frames_the_box(tmp_path, projection, size):
    inside = _ball(16)
    st = _store(tmp_path, [{"p": np.where(inside, 1.0, np.nan).astype(np.float32)}],
                h=0.25, origin=(-1.0, 2.0, 0.5))
    v = resolve(ViewSpec(camera={"projection": projection}), st, size=size)
    c = v.camera
    lo, hi = np.array([-1.0, 2.0, 0.5]), np.array([-1.0, 2.0, 0.5]) + 16 * 0.25
    assert c.focal_point == pytest.approx(tuple((lo + hi) / 2))
    # project the 8 corners with a look-at matrix written out here
    f = np.subtract(c.focal_point, c.position)
    f /= np.linalg.norm(f)
    r = np.cross(f, c.up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    aspect = size[0] / size[1]
    sx, sy = [], []
    for corner in np.array(np.meshgrid(*zip(lo, hi))).reshape(3, -1).T:
        p = corner - np.asarray(c.position)
        if projection == "perspective":
            t = np.tan(np.radians(c.fov) / 2)
            sx.append(p @ r / (p @ f) / (t * aspect))
            sy.append(p @ u / (p @ f) / t)
        else:
            sx.append(p @ r / (c.ortho_scale * aspect))
            sy.append(p @ u / c.ortho_scale)
    ext = max(np.max(np.abs(sx)), np.max(np.abs(sy)))
    assert 0.85 < ext <= 1.0          # inside the image, and filling it


def test_a_camera_absurd_for_the_store_is_refused(tmp_path):
    """Given camera positions and orthographic scales are bounded relative to the
    grid's box (the viewer's single precision); the defaults always resolve."""
    st = _store(tmp_path, [{"p": np.where(_ball(16), 1.0, np.nan).astype(np.float32)}])
    for cam, where in [({"position": [1e9, 0, 0]}, "camera.position"),
                       ({"projection": "orthographic", "ortho_scale": 1e-9},
                        "camera.ortho_scale"),
                       ({"projection": "orthographic", "ortho_scale": 1e9},
                        "camera.ortho_scale")]:
        with pytest.raises(IgavoxError, match=where):
            resolve(ViewSpec(camera=cam), st)
    resolve(ViewSpec(camera={"position": [100, 0, 0]}), st)
    for size in [(16384, 1), (1, 16384)]:
        for projection in ("perspective", "orthographic"):
            v = resolve(ViewSpec(camera={"projection": projection}), st, size=size)
            assert np.all(np.isfinite(np.asarray(v.camera.position, np.float32)))


def test_default_ranges_are_drawable():
    from igavox.view.defaults import default_range
    from igavox.view.spec import range_drawable
    assert default_range(None, None) == (0.0, 1.0)
    assert default_range(2.0, 2.0) == (1.5, 2.5)            # a constant field
    assert default_range(-1.0, 3.0) == (-1.0, 3.0)
    for lo, hi in [(1e10, 1e10), (0.0, 1e-35), (1e29, 1e29 * (1 + 1e-12)), (-1e35, 1e35),
                   (3.0, float("inf"))]:
        assert range_drawable(*default_range(lo, hi)), (lo, hi)


@pytest.mark.parametrize("content, words", [
    (b'\xff{"camera": {}}', "view.json: not UTF-8 text"),
    (b'{"camera": {"fov": 1e-300}}', "view.json: camera.fov"),
    (b'{"range": [0, 5e-324]}', "view.json: range"),
    (b'{"camera": {"fov": NaN}}', "view.json: not valid JSON: NaN"),
    # too far for this store's box: found when the view is resolved against it
    (b'{"camera": {"position": [1e9, 0, 0]}}', "camera.position"),
])
def test_render_refuses_a_view_file_that_cannot_be_drawn(tmp_path, capsys, content, words):
    from igavox.cli import main
    st = _store(tmp_path, [{"p": np.where(_ball(8), 1.0, np.nan).astype(np.float32)}])
    view = tmp_path / "view.json"
    view.write_bytes(content)
    out = tmp_path / "x.png"
    assert main(["render", str(st.path), "--view", str(view), "--size", "32x24",
                 "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_store_without_fields_shows_labels(tmp_path):
    lab = _ball(8).astype(np.uint16)
    st = _store(tmp_path, [{}], fields=(), labels=[lab])
    assert default_view(st).mode == "labels"


# ---------------------------------------------------------------- tables
@pytest.mark.parametrize("name", ["viridis", "magma", "inferno", "plasma", "cividis",
                                  "coolwarm", "turbo", "gray"])
def test_presets_match_matplotlib(name):
    mpl = pytest.importorskip("matplotlib")
    ref = mpl.colormaps[name](np.linspace(0, 1, 256))[:, :3]
    assert np.abs(colormap_table(name) - ref).max() < 5e-3
    assert np.abs(colormap_table(name + "_r") - ref[::-1]).max() < 5e-3


def test_transfer_function_table():
    s = ViewSpec(opacity=[[0.0, 0.0], [0.5, 0.2], [0.5, 0.6], [0.75, 1.0]], density=0.7,
                 range=(-1.0, 3.0), colormap=["black", "white"])
    tf = transfer_function(s)
    assert tf.table.shape == (256, 4) and tf.table.dtype == np.float32
    assert (tf.vmin, tf.vmax) == (-1.0, 3.0)
    x = np.arange(256) / 255
    w = np.where(x <= 0.5, 0.4 * x, np.minimum(0.6 + (x - 0.5) * 1.6, 1.0))
    np.testing.assert_allclose(tf.table[:, 3], 1 - np.exp(-0.7 * w), atol=1e-6)
    np.testing.assert_allclose(tf.table[:, :3], np.repeat(x[:, None], 3, 1), atol=1e-6)
    with pytest.raises(IgavoxError, match="resolve it"):
        transfer_function(ViewSpec())


def test_label_table():
    s = ViewSpec(labels={"opacity": 0.4, "hidden": [1], "highlight": [0, 1]})
    t = label_table(s, 3)
    assert t.shape == (4, 4) and np.all(t[0] == 0)
    assert t[1, 3] == pytest.approx(0.4) and t[2, 3] == 0 and t[3, 3] == pytest.approx(0.1)
    glasbey = colormap_table("glasbey")
    np.testing.assert_allclose(t[1:, :3], glasbey[:3])
    assert len({tuple(c) for c in glasbey}) == 256      # 256 distinct patch colours


def test_quantize_round_trip():
    v = np.array([np.nan, -5.0, 0.0, 0.3, 1.0, 7.0, 0.123456])
    for bits, dt in ((8, np.uint8), (16, np.uint16)):
        q = quantize(v, 0.0, 1.0, bits=bits)
        assert q.dtype == dt and q[0] == 0 and q[1] == 1 and q[5] == 2 ** bits - 1
        back = dequantize(q, 0.0, 1.0, bits=bits)
        assert np.isnan(back[0])
        step = 1 / (2 ** bits - 2)
        assert np.all(np.abs(back[1:] - np.clip(v[1:], 0, 1)) <= step / 2 + 1e-7)
    with pytest.raises(IgavoxError, match="bits"):
        quantize(v, 0, 1, bits=12)
