"""The offline renderer against analytic truth, and ``igavox render`` (frames, movies, resume)."""

import os

import numpy as np
import pytest

from igavox.cli import main
from igavox.render import Renderer, raycast, render_frame, to_rgb8
from igavox.render.overlay import nice_ticks
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.view import ViewSpec, colormap_table
from igavox.grid import VoxelGrid

N, R = 40, 0.4          # a ball of radius R in the unit cube, N voxels per side


def _ball_grid():
    return VoxelGrid(origin=(0.0, 0.0, 0.0), spacing=1.0 / N, shape=(N, N, N))


def _centres():
    c = (np.arange(N) + 0.5) / N
    return np.meshgrid(c, c, c, indexing="ij")          # z, y, x


@pytest.mark.parametrize("step", [1.0, 0.5, 0.3])
def test_constant_ball_is_beer_lambert(step):
    """Orthographic view of a ball of constant density: opacity 1 - exp(-sigma * chord)."""
    z, y, x = _centres()
    r2 = (x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2
    field = np.where(r2 < R * R, 1.0, np.nan).astype(np.float32)
    sigma = 0.06                                      # extinction per voxel
    spec = ViewSpec.from_dict({
        "camera": {"projection": "orthographic", "position": [0.5, 0.5, 3.0],
                   "focal_point": [0.5, 0.5, 0.5], "up": "y", "ortho_scale": 0.5},
        "colormap": "gray", "range": [0.0, 1.0], "opacity": "flat", "density": sigma,
        "step": step})
    W = H = 64
    img = raycast(spec, _ball_grid(), field=field, size=(W, H))
    px = 0.5 + ((np.arange(W) + 0.5) / W * 2 - 1) * 0.5     # pixel centres, world x / y
    X, Y = np.meshgrid(px, px[::-1])
    rho2 = (X - 0.5) ** 2 + (Y - 0.5) ** 2
    chord = 2 * np.sqrt(np.maximum(R * R - rho2, 0)) * N      # in voxels
    expect = 1 - np.exp(-sigma * chord)
    A = img[..., 3]
    inner = rho2 < (R - 1.5 / N) ** 2
    # the voxelized surface sits within a voxel of the sphere at each end of a chord
    assert np.abs(A - expect)[inner].max() < 1.2 * sigma
    assert np.abs(A - expect)[inner].mean() < 0.25 * sigma
    assert np.all(A[rho2 > (R + 1.5 / N) ** 2] == 0)
    np.testing.assert_allclose(img[..., 0], A, atol=1e-6)     # white premultiplied
    rgb = to_rgb8(img, (0.0, 0.0, 1.0))
    np.testing.assert_array_equal(rgb[..., 2], np.floor((1.0) * 255 + 0.5).astype(np.uint8))
    assert np.abs(rgb[..., 0] / 255 - A).max() <= 0.5 / 255 + 1e-9


def _linear_field():
    z, y, x = _centres()
    return (0.3 + 2.0 * x - 1.0 * y + 0.5 * z).astype(np.float32)   # trilinear-exact


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 1, 2), (-0.3, 0.2, 1)])
def test_plane_cut_shows_the_field_at_the_plane(normal):
    """Clip and slice on one plane, seen from the removed side: the pixel is f at the plane."""
    f = _linear_field()
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    q = np.array([0.5, 0.45, 0.52])
    lo, hi = float(f.min()), float(f.max())
    spec = ViewSpec.from_dict({
        "camera": {"projection": "orthographic", "position": [0.5, 0.5, -3.0],
                   "focal_point": [0.5, 0.5, 0.5], "up": "y", "ortho_scale": 0.3},
        "colormap": "gray", "range": [lo, hi], "opacity": "flat", "density": 0.5,
        "planes": [{"normal": list(n), "point": list(q)},          # keep the far side
                   {"normal": list(n), "point": list(q), "mode": "slice"}]})
    W = H = 32
    img = raycast(spec, _ball_grid(), field=f, size=(W, H))
    s = (np.arange(W) + 0.5) / W * 2 - 1
    # camera looks along +z from below: right = f x up = (0,0,1) x (0,1,0) = (-1, 0, 0)
    X = 0.5 - s[None, :] * 0.3 + 0 * s[:, None]
    Y = 0.5 + s[::-1, None] * 0.3 + 0 * s[None, :]
    Zp = q[2] - ((X - q[0]) * n[0] + (Y - q[1]) * n[1]) / n[2]      # on the plane
    value = 0.3 + 2.0 * X - 1.0 * Y + 0.5 * Zp
    gray = (value - lo) / (hi - lo)
    np.testing.assert_allclose(img[..., 3], 1.0)
    np.testing.assert_allclose(img[..., 0], gray, atol=2e-6)


def test_clip_plane_removes_one_side_and_switches_off():
    f = _linear_field()
    base = {"camera": {"projection": "orthographic", "position": [0.5, 0.5, 3.0],
                       "focal_point": [0.5, 0.5, 0.5], "up": "y", "ortho_scale": 0.5},
            "range": [-1, 3], "opacity": "flat", "density": 0.2}
    grid, W = _ball_grid(), 40
    clip = {"normal": "x", "point": [0.6, 0, 0]}
    a = raycast(ViewSpec.from_dict(dict(base, planes=[clip])), grid, field=f, size=(W, W))
    xs = (np.arange(W) + 0.5) / W
    assert np.all(a[:, xs < 0.6 - 1e-9, 3] == 0) and np.all(a[:, xs > 0.6 + 0.03, 3] > 0.9)
    off = raycast(ViewSpec.from_dict(dict(base, planes=[dict(clip, enabled=False)])), grid,
                  field=f, size=(W, W))
    none = raycast(ViewSpec.from_dict(base), grid, field=f, size=(W, W))
    np.testing.assert_array_equal(off, none)


def test_label_view_colours_each_patch():
    z, y, x = _centres()
    labels = np.zeros((N, N, N), np.uint16)
    inside = (np.abs(y - 0.5) < 0.3) & (np.abs(z - 0.5) < 0.3)
    labels[inside & (x < 0.5)] = 1
    labels[inside & (x >= 0.5)] = 2
    spec = ViewSpec.from_dict({
        "mode": "labels", "labels": {"opacity": 1.0},
        "camera": {"projection": "orthographic", "position": [0.5, 0.5, 3.0],
                   "focal_point": [0.5, 0.5, 0.5], "up": "y", "ortho_scale": 0.5}})
    img = raycast(spec, _ball_grid(), labels=labels, size=(20, 20))
    g = colormap_table("glasbey")
    np.testing.assert_allclose(img[10, 4, :3], g[0], atol=1e-6)    # patch 0 on the left
    np.testing.assert_allclose(img[10, 15, :3], g[1], atol=1e-6)
    assert img[1, 10, 3] == 0                                       # outside
    hid = raycast(spec.replace(labels={"opacity": 1.0, "hidden": [0]}), _ball_grid(),
                  labels=labels, size=(20, 20))
    assert hid[10, 4, 3] == 0 and hid[10, 15, 3] == pytest.approx(1.0)


def test_nice_ticks():
    assert nice_ticks(0, 1) == pytest.approx([0, 0.25, 0.5, 0.75, 1.0])
    for lo, hi in ((4e-19, 2.7e-4), (-60.0, 60.3), (3.2, 3.3), (-1e5, 7)):
        t = np.array(nice_ticks(lo, hi))
        step = np.diff(t)
        eps = 1e-6 * (hi - lo)
        assert t[0] >= lo - eps and t[-1] <= hi + eps and 3 <= len(t) <= 9
        np.testing.assert_allclose(step, step[0], rtol=1e-9)
        mant = step[0] / 10 ** np.floor(np.log10(step[0]))
        assert min(abs(mant - m) for m in (1, 2, 2.5, 5)) < 1e-9      # a round step
        assert np.allclose(t / step[0], np.round(t / step[0]))        # multiples of it


# ---------------------------------------------------------------- the parameter vector
def test_parameter_slots_tile_the_vector():
    """The named slots of ``P`` cover 0 .. N_PARAMS - 1 once each; the plane columns too."""
    from igavox.render import params
    taken = sorted(i for start, width in params.SLOTS.values()
                   for i in range(start, start + width))
    assert taken == list(range(params.N_PARAMS))
    for name, (start, _) in params.SLOTS.items():
        assert getattr(params, name.upper()) == start, name
    cols = sorted([params.PLANE_NORMAL + i for i in range(3)] +
                  [params.PLANE_POINT + i for i in range(3)] +
                  [params.PLANE_KIND, params.PLANE_OPACITY])
    assert cols == list(range(params.PLANE_WIDTH))


def test_pack_params_writes_each_value_to_its_slot():
    from igavox.render import params
    values = {name: (np.arange(width) + 10.0 * start if width > 1 else 10.0 * start + 0.5)
              for name, (start, width) in params.SLOTS.items()}
    P = params.pack_params(**values)
    assert P.shape == (params.N_PARAMS,) and P.dtype == np.float64
    assert P[params.FOV_TAN] == 10.0 * params.FOV_TAN + 0.5
    np.testing.assert_array_equal(P[params.GRID_SHAPE:params.GRID_SHAPE + 3],
                                  [10.0 * params.GRID_SHAPE + i for i in range(3)])
    with pytest.raises(TypeError, match="missing.*'step'"):
        params.pack_params(**{k: v for k, v in values.items() if k != "step"})
    with pytest.raises(TypeError, match="unknown.*'fov'"):
        params.pack_params(fov=1.0, **values)


def test_render_modules_index_the_vectors_by_name():
    """No literal index into ``P`` or ``PL`` in the render modules: they go through
    the names of :mod:`igavox.render.params`."""
    import re

    import igavox.render
    root = os.path.dirname(igavox.render.__file__)
    bare = re.compile(r"\bP\[\s*\d|\bPL\[[^\],]*,\s*\d")
    for f in sorted(os.listdir(root)):
        if f.endswith(".py") and f != "params.py":
            with open(os.path.join(root, f)) as fh:
                hits = [n for n, line in enumerate(fh, 1) if bare.search(line)]
            assert not hits, f"{f}: lines {hits}"


# ---------------------------------------------------------------- the CLI
def _store(path, T=3, n=16):
    grid = VoxelGrid(origin=(0.0, 0.0, 0.0), spacing=1.0 / n, shape=(n, n, n))
    spec = StoreSpec(grid=grid, frame_indices=tuple(range(T)),
                     times=tuple(0.01 * i for i in range(T)),
                     fields=(FieldSpec(name="pressure", units="kPa"),), length_unit="mm",
                     time_unit="s")
    st = VoxelStore.create_or_resume(path, spec)
    c = (np.arange(n) + 0.5) / n - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    inside = x * x + y * y + z * z < 0.16
    for i in range(T):
        st.write_frame(i, inside.astype(np.uint16),
                       {"pressure": np.where(inside, x + 0.2 * i, np.nan).astype(np.float32)})
    st.finalize()
    return VoxelStore.open(path)


def test_overlays_and_frames_differ(tmp_path):
    st = _store(tmp_path / "s.zarr")
    r = Renderer(st, size=(160, 120))
    a, b = r.image(0), r.image(2)
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8 and not np.array_equal(a, b)
    bare = Renderer(st, ViewSpec(colorbar=False, time_label=False), size=(160, 120)).image(0)
    lut = (colormap_table("viridis") * 255 + 0.5).astype(int)
    # some column of the overlay holds the colormap over 45 % of the height (the bar)
    changed = np.abs(a.astype(int) - bare).sum(axis=2) > 0
    d = np.abs(a[:, :, None, :].astype(int) - lut[None, None]).sum(axis=3).min(axis=2)
    assert ((d <= 6) & changed).sum(axis=0).max() >= 0.45 * 120 - 2
    assert np.array_equal(render_frame(st, ViewSpec(colorbar=False, time_label=False),
                                       size=(160, 120)), bare)


def test_cli_png_movies_and_folder_resume(tmp_path, capsys):
    import imageio.v2 as iio
    from PIL import Image
    st = _store(tmp_path / "s.zarr")
    s = str(st.path)
    assert main(["render", s, "--size", "64x48", "-o", str(tmp_path / "a.png"),
                 "--quiet"]) == 0
    assert Image.open(tmp_path / "a.png").size == (64, 48)
    assert main(["render", s, "--size", "64x48", "-o", str(tmp_path / "m.mp4"),
                 "--quiet"]) == 0
    rd = iio.get_reader(tmp_path / "m.mp4")
    assert rd.count_frames() == 3 and rd.get_meta_data()["size"] == (64, 48)
    assert main(["render", s, "--size", "64x48", "--frames", "0:3:2", "--fps", "5",
                 "-o", str(tmp_path / "m.gif"), "--quiet"]) == 0
    assert Image.open(tmp_path / "m.gif").n_frames == 2
    out = tmp_path / "frames"
    assert main(["render", s, "--size", "64x48", "-o", f"{out}/", "--quiet"]) == 0
    names = sorted(os.listdir(out))
    assert names == ["frame_00000.png", "frame_00001.png", "frame_00002.png", "view.json"]
    first = (out / "frame_00000.png").stat().st_mtime_ns
    os.remove(out / "frame_00001.png")
    capsys.readouterr()
    assert main(["render", s, "--size", "64x48", "-o", f"{out}/", "--quiet"]) == 0
    assert "1 frame of 64x48 rendered (2 already there)" in capsys.readouterr().out
    assert (out / "frame_00000.png").stat().st_mtime_ns == first
    assert sorted(os.listdir(out)) == names
    # another view into the same folder is refused, then replaced with --overwrite
    assert main(["render", s, "--size", "32x24", "-o", f"{out}/", "--quiet"]) == 2
    assert "holds frames rendered with another view" in capsys.readouterr().err
    assert main(["render", s, "--size", "32x24", "-o", f"{out}/", "--quiet",
                 "--overwrite"]) == 0
    assert Image.open(out / "frame_00001.png").size == (32, 24)
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f]


def test_cli_progress_and_view_file(tmp_path, capsys):
    st = _store(tmp_path / "s.zarr")
    v = tmp_path / "v.json"
    ViewSpec(colormap="magma", frame=2).to_json(v)
    assert main(["render", str(st.path), "--view", str(v), "--size", "40x30",
                 "-o", str(tmp_path / "b.png")]) == 0
    err = capsys.readouterr().err
    assert "frame 1/1" in err and "ETA" in err


@pytest.mark.parametrize("argv, msg", [
    (["--size", "10"], "--size '10': expected WIDTHxHEIGHT"),
    (["--frames", "0:9"], "--frames '0:9': stop 9 is past the store's 3 frames"),
    (["--frames", "a:b"], "--frames 'a:b': expected START:STOP:STEP"),
    (["--frames", "0:3"], "a .png holds one frame"),
    (["--field", "nope"], "field: no field 'nope'"),
    (["--fps", "0"], "--fps"),
    (["--view", "missing.json"], "missing.json: cannot read"),
])
def test_cli_errors_are_one_line(tmp_path, capsys, argv, msg):
    st = _store(tmp_path / "s.zarr")
    assert main(["render", str(st.path), "-o", str(tmp_path / "x.png"), "--quiet"]
                + argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err
    assert not os.path.exists(tmp_path / "x.png")


def test_cli_bad_output_and_store(tmp_path, capsys):
    st = _store(tmp_path / "s.zarr")
    assert main(["render", str(st.path), "-o", str(tmp_path / "x.jpg")]) == 2
    assert "expected a .png, .mp4, .gif or a folder" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "none.zarr"), "-o", str(tmp_path / "x.png")]) == 2
    assert "no such voxel store" in capsys.readouterr().err
