"""The viewer's HTTP server (igavox.viewer.server): payloads, errors, path safety, load.

Payloads are checked against the synthetic store's own arrays (tests/_viewer_store.py)
and the quantization formula of docs/view.md written out here; every error must be
a JSON body with a 4xx/5xx status and no traceback.
"""

from __future__ import annotations

import gzip
import http.client
import json
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from importlib import resources

import numpy as np
import pytest

pytest.importorskip("aiohttp")

from _viewer_store import TIMES, first_view_truth, frame_arrays, make_store  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402
from igavox.viewer.data import StoreSource, occupancy  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("viewer") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store).start()
    yield srv
    srv.stop()


def request(srv, path, *, method="GET", body=None, headers=None):
    """A raw HTTP request (the path is sent exactly as given): (status, headers, body)."""
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=60)
    try:
        c.putrequest(method, path, skip_accept_encoding=True)
        for k, v in (headers or {}).items():
            c.putheader(k, v)
        data = None if body is None else (body if isinstance(body, bytes)
                                         else json.dumps(body).encode())
        if data is not None:
            c.putheader("Content-Type", "application/json")
            c.putheader("Content-Length", str(len(data)))
        c.endheaders(data)
        r = c.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        c.close()


def get_json(srv, path, **kw):
    status, h, body = request(srv, path, **kw)
    assert h.get("Content-Type", "").startswith("application/json"), (path, h, body[:200])
    return status, json.loads(body)


def assert_error(srv, path, status, words=(), **kw):
    got, d = get_json(srv, path, **kw)
    assert got == status, (path, got, d)
    assert set(d) == {"error", "status"} and d["status"] == status
    assert "Traceback" not in d["error"] and "\n" not in d["error"]
    for w in words:
        assert w in d["error"], (path, d["error"])
    return d["error"]


def global_range(name):
    vals = np.concatenate([frame_arrays(i)[1][name].ravel() for i in range(4)])
    return float(np.nanmin(vals)), float(np.nanmax(vals))


# ------------------------------------------------------------------ payloads
def test_meta_lists_fields_with_global_ranges(server):
    status, m = get_json(server, "/api/meta")
    assert status == 200
    assert m["n_frames"] == 4 and m["done"] == [True] * 4 and m["times"] == list(TIMES)
    assert m["time_unit"] == "s" and m["length_unit"] == "mm"
    assert m["array_shape"] == [16, 20, 24]
    f = {d["name"]: d for d in m["fields"]}
    assert f["temp"]["units"] == "K" and f["pressure"]["units"] == "kPa"
    lo, hi = global_range("temp")
    assert f["temp"]["min"] == pytest.approx(lo) and f["temp"]["max"] == pytest.approx(hi)
    lo, hi = global_range("pressure")     # stored as float16: rounded ends
    assert f["pressure"]["min"] == pytest.approx(lo, rel=1e-3, abs=1e-3)
    assert f["pressure"]["max"] == pytest.approx(hi, rel=1e-3)
    assert m["labels"]["max_label"] == 2


@pytest.mark.parametrize("bits", [8, 16])
def test_field_frame_is_quantized_over_the_global_range(server, bits):
    status, h, body = request(server, f"/api/frame?field=temp&t=2&bits={bits}",
                              headers={"Accept-Encoding": "gzip"})
    assert status == 200 and h["Content-Encoding"] == "gzip"
    meta = json.loads(h["X-Igavox-Meta"])
    raw = gzip.decompress(body)
    assert len(body) < len(raw)
    dtype = np.uint8 if bits == 8 else np.float16
    a = np.frombuffer(raw, dtype).reshape(meta["shape"])
    v = frame_arrays(2)[1]["temp"].astype(np.float64)
    lo, hi = global_range("temp")
    L = 2 ** bits - 2
    inside = np.isfinite(v)
    q = 1 + np.floor((np.where(inside, v, lo) - lo) / (hi - lo) * L + 0.5)
    assert a.shape == (18, 22, 26, 2)
    border = np.ones(a.shape[:3], bool)
    border[1:-1, 1:-1, 1:-1] = False
    assert not a[border].any(), "the one-voxel border is empty"
    core = a[1:-1, 1:-1, 1:-1].astype(np.float64)
    if bits == 8:
        np.testing.assert_array_equal(core[..., 0], np.where(inside, q - 1, 0))
        np.testing.assert_array_equal(core[..., 1], np.where(inside, 255, 0))
    else:
        np.testing.assert_allclose(core[..., 0], np.where(inside, (q - 1) / L, 0), atol=5e-4)
        np.testing.assert_array_equal(core[..., 1], inside)
    assert meta["range"] == pytest.approx([lo, hi]) and meta["time"] == TIMES[2]


@pytest.mark.parametrize("bits,level", [(8, 1), (16, 1), (8, 2)])
def test_coarse_field_levels_are_block_means(server, bits, level):
    """``level=L``: the payload of a grid 2**L coarser per axis, each coarse voxel the
    mean of both channels over its block (checked against a loop over the blocks of
    the level-0 payload; missing voxels of the last blocks count as empty)."""
    dtype = np.uint8 if bits == 8 else np.float16
    arrays = {}
    for lev in (0, level):
        status, h, body = request(server, f"/api/frame?field=temp&t=1&bits={bits}&level={lev}")
        assert status == 200
        meta = json.loads(h["X-Igavox-Meta"])
        arrays[lev] = np.frombuffer(body, dtype).reshape(meta["shape"])
        assert meta["level"] == lev
    fine, coarse = arrays[0].astype(np.float64), arrays[level].astype(np.float64)
    f = 2 ** level
    n = np.array(fine.shape[:3]) - 2
    assert coarse.shape == tuple(-(-n // f) + 2) + (2,)
    border = np.ones(coarse.shape[:3], bool)
    border[1:-1, 1:-1, 1:-1] = False
    assert not coarse[border].any()
    inner = fine[1:-1, 1:-1, 1:-1]
    for i in range(coarse.shape[0] - 2):
        for j in range(coarse.shape[1] - 2):
            for k in range(coarse.shape[2] - 2):
                block = inner[i * f:(i + 1) * f, j * f:(j + 1) * f, k * f:(k + 1) * f]
                mean = block.reshape(-1, 2).sum(axis=0) / f ** 3
                if bits == 8:
                    np.testing.assert_array_equal(coarse[i + 1, j + 1, k + 1],
                                                  np.floor(mean + 0.5))
                else:
                    np.testing.assert_allclose(coarse[i + 1, j + 1, k + 1], mean,
                                               rtol=1e-3, atol=1e-4)
    assert (coarse[1:-1, 1:-1, 1:-1, 1] > 0).any() and (coarse[..., 1] == 0).any()


def test_labels_and_occupancy(server):
    status, h, body = request(server, "/api/labels?t=3")     # no gzip asked: plain bytes
    assert status == 200 and "Content-Encoding" not in h
    lab = np.frombuffer(body, np.uint8).reshape(json.loads(h["X-Igavox-Meta"])["shape"])
    np.testing.assert_array_equal(lab, frame_arrays(3)[0])
    status, h, body = request(server, "/api/occupancy?t=3")
    occ = np.frombuffer(body, np.uint8).reshape(json.loads(h["X-Igavox-Meta"])["shape"])
    inside = frame_arrays(3)[0] > 0
    naive = np.zeros(occ.shape, np.uint8)     # block (8^3) grown by one voxel: any inside?
    for k, j, i in np.ndindex(*occ.shape):
        sl = inside[max(8 * k - 1, 0):8 * k + 9, max(8 * j - 1, 0):8 * j + 9,
                    max(8 * i - 1, 0):8 * i + 9]
        naive[k, j, i] = sl.any()
    np.testing.assert_array_equal(occ, naive)


def test_occupancy_never_drops_a_voxel_next_to_a_block():
    lab = np.zeros((20, 17, 9), np.uint8)
    lab[8, 3, 4] = 1                     # first voxel of block z=1: block z=0 must be on too
    occ = occupancy(lab)
    assert occ[0, 0, 0] == 1 and occ[1, 0, 0] == 1 and occ.sum() == 2


def test_page_and_static_modules(server):
    status, h, body = request(server, "/")
    assert status == 200 and h["Content-Type"].startswith("text/html")
    page = body.decode()
    # relative paths: the same page serves from a published site's folder (igavox publish)
    assert '<script type="module" src="static/main.js">' in page
    # every module the page's entry imports, directly or not, is served and preloaded
    seen, todo = set(), ["main.js"]
    while todo:
        name = todo.pop()
        seen.add(name)
        status, h, body = request(server, f"/static/{name}")
        assert status == 200 and h["Content-Type"].startswith("text/javascript"), name
        assert b"http://" not in body and b"https://" not in body, f"{name}: no CDN"
        todo += [d for d in re.findall(r'from "\./([\w-]+\.js)";', body.decode())
                 if d not in seen]
    preloaded = set(re.findall(r'<link rel="modulepreload" href="static/([\w-]+\.js)">', page))
    assert preloaded == seen - {"main.js"}, (preloaded, seen)
    status, h, _ = request(server, "/static/widget.js")
    assert status == 200 and h["Content-Type"].startswith("text/javascript")
    assert_error(server, "/static/nothing.js", 404)
    assert_error(server, "/nowhere", 404)
    assert_error(server, "/api/meta", 405, method="POST", body={})


def test_meta_carries_what_the_controls_offer(server):
    """The page's menus, fallbacks and bounds come from Python (igavox.view): the
    metadata carries them, and the static modules hold no copy of a preset name."""
    from igavox.view import Plane, ViewSpec
    from igavox.view.quantize import BITS
    from igavox.view.spec import (AXES, COLORMAP_PRESETS, MODES, OPACITY_PRESETS, PLANE_MODES,
                                  PROJECTIONS, STEP_RANGE)
    _, m = get_json(server, "/api/meta")
    assert m["presets"] == {"colormaps": list(COLORMAP_PRESETS),
                            "opacity": list(OPACITY_PRESETS),
                            "opacity_points": {k: [list(p) for p in v]
                                               for k, v in OPACITY_PRESETS.items()}}
    assert m["choices"] == {"projection": list(PROJECTIONS), "plane_mode": list(PLANE_MODES),
                            "mode": list(MODES),
                            "normal": {k: list(v) for k, v in AXES.items()},
                            "bits": list(BITS), "step": list(STEP_RANGE)}
    assert m["defaults"] == {"view": ViewSpec().to_dict(), "plane": Plane().to_dict()}
    root = resources.files("igavox.viewer") / "static"
    names = "|".join(re.escape(n) for n in [*COLORMAP_PRESETS, *OPACITY_PRESETS])
    for p in root.iterdir():
        if p.name.endswith((".js", ".html")):
            copies = re.findall(rf"""["'`]({names})["'`]""", p.read_text(encoding="utf-8"))
            assert not copies, f"{p.name} repeats preset names {copies}: take them from meta"


# ------------------------------------------------------------------ view specs
def test_view_endpoints(server, store):
    from igavox.store import VoxelStore
    from igavox.view import ViewSpec, resolve, transfer_function
    status, v = get_json(server, "/api/view?width=256&height=192")
    assert status == 200
    # the first view: the frame where the field spreads most, its robust range
    frame, rng = first_view_truth()
    assert v["field"] == "temp" and v["range"] == pytest.approx(rng) and v["frame"] == frame
    vs = VoxelStore.open(store)
    assert v == resolve(ViewSpec(frame=frame, range=rng), vs, size=(256, 192)).to_dict()
    # PUT a view: normalized, then it is the current view of every tab
    status, put = get_json(server, "/api/view", method="PUT",
                           body={"colormap": "magma", "field": "pressure", "frame": 3})
    assert status == 200 and put["colormap"] == "magma" and put["field"] == "pressure"
    assert get_json(server, "/api/view")[1] == put
    status, tf = get_json(server, "/api/tf")
    ref = transfer_function(ViewSpec.from_dict(put))
    np.testing.assert_allclose(np.reshape(tf["table"], (256, 4)), ref.table, atol=1e-7)
    assert tf["title"] == "pressure [kPa]"
    ticks = [t["value"] for t in tf["ticks"]]
    assert len(ticks) >= 3 and all(ref.vmin <= t <= ref.vmax for t in ticks)
    assert np.all(np.diff(ticks) > 0)
    assert [float(t["label"]) for t in tf["ticks"]] == pytest.approx(ticks)
    # labels: row p + 1 the patch colour, hidden patches invisible
    status, tf = get_json(server, "/api/tf", method="POST",
                          body={"mode": "labels", "labels": {"hidden": [1], "opacity": 0.5}})
    assert tf["n_patches"] == 2 and tf["visible"] == [0, 1, 0]
    assert np.reshape(tf["labels"], (3, 4))[1, 3] == pytest.approx(0.5)
    get_json(server, "/api/view", method="PUT", body={})      # back to the default


@pytest.mark.parametrize("body, words", [
    (b"{not json", ("body: not valid JSON",)),
    ({"colormap": "nope"}, ("colormap",)),
    ({"planes": [{"normal": [0, 0, 0]}]}, ("planes[0].normal",)),
    ({"field": "nope"}, ("nope",)),
    ({"frame": 99}, ("frame",)),
    ({"camera": {"fov": "wide"}}, ("camera.fov",)),
    ({"unknown": 1}, ("unknown",)),
    ([1, 2], ("object",)),
])
def test_bad_view_specs_are_400(server, body, words):
    for method, path in (("PUT", "/api/view"), ("POST", "/api/tf")):
        assert_error(server, path, 400, words, method=method, body=body)


def test_huge_body_is_refused(server):
    status, d = get_json(server, "/api/tf", method="POST", body=b"[" + b"0," * 600000 + b"0]")
    assert 400 <= status < 500 and "error" in d
    assert_error(server, "/api/view", 400, ("body: larger than",), method="PUT",
                 body=b" " * ((4 << 20) + 1))


@pytest.mark.parametrize("body, words", [
    (b"[" * 100000 + b"]" * 100000, ("body: not valid JSON", "nested deeper")),
    (b'{"planes": ' + b"[" * 40 + b"]" * 40 + b"}", ("nested deeper",)),
    (b'{"camera": {"fov": NaN}}', ("body: not valid JSON: NaN",)),
    (b'{"range": [0, Infinity]}', ("Infinity",)),
    (b'{"range": [-Infinity, 0]}', ("-Infinity",)),
    (b'{"frame": 1e999}', ("1e999",)),
    (b'{"frame": ' + b"9" * 5000 + b"}", ("digits",)),
    (b'{"frame": ' + b"9" * 399 + b"}", ("frame",)),
    (b"\xff\xfe{}", ("body: not UTF-8 text",)),
    (b"", ("body: not valid JSON",)),
    (b'{"camera": {"fov": 1e-300}}', ("camera.fov",)),
    (b'{"camera": {"fov": 0}}', ("camera.fov",)),
    (b'{"camera": {"fov": -30}}', ("camera.fov",)),
    (b'{"range": [1, 1]}', ("range",)),
    (b'{"range": [0, 5e-324]}', ("range",)),
    (b'{"range": [-1e308, 1e308]}', ("range[0]",)),
    (b'{"camera": {"position": [1e300, 0, 0]}}', ("camera.position[0]",)),
    (b'{"camera": {"position": [1e9, 0, 0]}}', ("camera.position", "box diagonals")),
    (b'{"camera": {"projection": "orthographic", "ortho_scale": 1e-300}}',
     ("camera.ortho_scale",)),
    (b'{"camera": {"projection": "orthographic", "ortho_scale": 1e-9}}',
     ("camera.ortho_scale", "box diagonals")),
    (b'{"camera": {"position": [0, 0, 9], "focal_point": [0, 0, 9]}}', ("camera.focal_point",)),
    (b'{"camera": {"position": [0, 0, 9], "focal_point": [0, 0, 0], "up": "z"}}',
     ("camera.up",)),
    (b'{"fps": 1e-300}', ("fps",)),
    (b'{"labels": {"hidden": [99999999999999999999]}}', ("labels.hidden[0]",)),
    (b'{"colormap": "' + b"x" * 5000 + b'"}', ("colormap",)),
])
def test_bodies_that_cannot_be_read_or_drawn_are_400(server, body, words):
    """Refused when set, naming what is wrong: the current view and every later
    request stay as they were."""
    before = get_json(server, "/api/view")[1]
    for method, path in (("PUT", "/api/view"), ("POST", "/api/tf")):
        message = assert_error(server, path, 400, words, method=method, body=body)
        assert len(message) < 400
    assert get_json(server, "/api/view") == (200, before)
    assert get_json(server, "/api/tf")[0] == 200
    assert request(server, "/api/frame?field=temp&t=0")[0] == 200


# ------------------------------------------------------------------ errors
def test_unknown_field_and_frame_out_of_range(server):
    assert_error(server, "/api/frame?field=nope&t=0", 404, ("no field 'nope'", "temp"))
    assert_error(server, "/api/frame?field=temp&t=4", 404, ("frame 4 out of range",))
    assert_error(server, "/api/labels?t=99", 404, ("out of range",))
    assert_error(server, "/api/occupancy?t=1000000", 404)


@pytest.mark.parametrize("query", [
    "field=temp&t=-1", "field=temp&t=abc", "field=temp&t=1.5", "field=temp&t=",
    "field=temp&t=%C2%B3", "field=temp&t=1_0", "field=temp&t=0x1", "field=temp",
    "t=1", "field=temp&t=1&bits=7", "field=temp&t=1&bits=", "field=temp&t=1&t=2",
    "field=temp&t=99999999999999999999", "field=temp&t=%00",
    "field=temp&t=1&level=3", "field=temp&t=1&level=-1", "field=temp&t=1&level=x",
])
def test_malformed_query_values_are_400(server, query):
    assert_error(server, f"/api/frame?{query}", 400)


@pytest.mark.parametrize("query", ["width=0&height=10", "width=10", "width=a&height=b",
                                   "width=100000&height=10"])
def test_malformed_view_size_is_400(server, query):
    assert_error(server, f"/api/view?{query}", 400)


SECRET = "top secret outside the store"


@pytest.fixture(scope="module")
def outside(tmp_path_factory):
    d = tmp_path_factory.mktemp("outside")
    (d / "secret.txt").write_text(SECRET)
    return d


@pytest.mark.parametrize("path", [
    "/store/../../../../etc/passwd", "/store/zarr.json/../../s.zarr.secret",
    "/store/%2e%2e/%2e%2e/etc/passwd", "/store/%2E%2E%2F%2E%2E%2Fetc%2Fpasswd",
    "/store/..%2f..%2fetc/passwd", "/store/fields/%2e%2e/%2e%2e/x",
    "/store//etc/passwd", "/store/%2fetc%2fpasswd", "/store/..%5c..%5cetc%5cpasswd",
    "/store/.%2e/.%2e/etc/passwd", "/store/%252e%252e/%252e%252e/etc/passwd",
    "/store/./zarr.json", "/store/fields//temp/zarr.json", "/store/zarr.json%00.txt",
    "/static/../server.py", "/static/%2e%2e%2fserver.py", "/static/..%2f..%2fdata.py",
    "/api/frame?field=../../../etc/passwd&t=0", "/api/frame?field=%2e%2e%2ftemp&t=0",
    "/api/frame?field=/etc/passwd&t=0", "/api/frame?field=temp/../temp&t=0",
])
def test_path_traversal_is_refused(server, path):
    status, h, body = request(server, path)
    assert 400 <= status < 500, (path, status)
    d = json.loads(body)
    assert "error" in d and b"root:" not in body and SECRET.encode() not in body


def test_raw_store_files_inside_are_served(server, store):
    status, h, body = request(server, "/store/zarr.json")
    assert status == 200 and json.loads(body)["attributes"]["igavox"]["spec"]
    with open(os.path.join(store, "fields", "temp", "zarr.json"), "rb") as fh:
        assert request(server, "/store/fields/temp/zarr.json")[2] == fh.read()
    assert_error(server, "/store/fields", 404)          # a directory, not a file
    assert_error(server, "/store/no/such/file", 404)


def test_symlinks_leaving_the_store_are_refused(tmp_path, outside):
    path = make_store(tmp_path / "s.zarr")
    os.symlink(outside / "secret.txt", os.path.join(path, "leak.txt"))
    os.symlink(outside, os.path.join(path, "leakdir"))
    # a frame chunk that points outside: the frame endpoint refuses it too
    chunk_dir = os.path.join(path, "fields", "temp", "c", "1")
    chunk = next(os.path.join(d, f) for d, _, fs in os.walk(chunk_dir) for f in fs)
    shutil.copy(chunk, outside / "chunk")
    os.remove(chunk)
    os.symlink(outside / "chunk", chunk)
    link = tmp_path / "link.zarr"           # the store itself given through a symlink: fine
    os.symlink(path, link)
    with ViewerServer(link) as srv:
        for p in ("/store/leak.txt", "/store/leakdir/secret.txt"):
            status, _, body = request(srv, p)
            assert status == 403 and SECRET.encode() not in body, p
        assert_error(srv, "/api/frame?field=temp&t=1", 403, ("outside the store",))
        assert request(srv, "/api/frame?field=temp&t=0")[0] == 200
        assert request(srv, "/store/zarr.json")[0] == 200


def test_missing_and_half_written_stores(tmp_path):
    with pytest.raises(IgavoxError, match="no such voxel store"):
        StoreSource(tmp_path / "missing.zarr")
    (tmp_path / "empty.zarr").mkdir()
    with pytest.raises(IgavoxError, match="not a Zarr v3 group"):
        StoreSource(tmp_path / "empty.zarr")
    (tmp_path / "file.zarr").write_text("x")
    with pytest.raises(IgavoxError, match="is a file"):
        StoreSource(tmp_path / "file.zarr")
    # frames 0 and 2 written, 1 and 3 not (an interrupted voxelize)
    half = make_store(tmp_path / "half.zarr", frames=[0, 2], finalize=False)
    with ViewerServer(half) as srv:
        status, m = get_json(srv, "/api/meta")
        assert m["done"] == [True, False, True, False] and not m["complete"]
        assert_error(srv, "/api/frame?field=temp&t=1", 409, ("not written yet",))
        assert_error(srv, "/api/labels?t=3", 409)
        assert request(srv, "/api/frame?field=temp&t=2")[0] == 200


def test_damaged_chunk_is_a_409_json_naming_the_check(tmp_path):
    path = make_store(tmp_path / "s.zarr")
    chunk_dir = os.path.join(path, "fields", "temp", "c", "2")
    chunk = next(os.path.join(d, f) for d, _, fs in os.walk(chunk_dir) for f in fs)
    with open(chunk, "wb") as fh:
        fh.write(b"garbage" * 10)
    with ViewerServer(path) as srv:
        assert_error(srv, "/api/frame?field=temp&t=2", 409, ("frame 2", "igavox check"))
        assert request(srv, "/api/frame?field=temp&t=1")[0] == 200     # still serving


def test_fifty_concurrent_requests(server):
    paths = []
    for k in range(50):
        paths.append([f"/api/frame?field=temp&t={k % 4}&bits={8 if k % 3 else 16}",
                      "/api/meta", f"/api/labels?t={k % 4}", f"/api/occupancy?t={k % 4}",
                      "/api/frame?field=nope&t=0", "/store/%2e%2e/x", "/api/frame?t=zz",
                      "/api/tf"][k % 8])
    expect = {"/api/frame?field=nope&t=0": 404, "/store/%2e%2e/x": 403,
              "/api/frame?t=zz": 400}
    with ThreadPoolExecutor(50) as pool:
        got = list(pool.map(lambda p: request(server, p, headers={"Accept-Encoding": "gzip"}),
                            paths))
    for p, (status, h, body) in zip(paths, got):
        assert status == expect.get(p, 200), (p, status, body[:200])
        if status != 200:
            assert "error" in json.loads(body)
    # same frame from many "tabs": the same bytes
    frames = {p: b for p, (s, h, b) in zip(paths, got) if p.startswith("/api/frame?field=temp")}
    for p, b in frames.items():
        assert b == frames[p]
    assert get_json(server, "/api/meta")[0] == 200      # and it keeps serving


def test_listens_on_loopback_by_default(store):
    with ViewerServer(store) as srv:
        assert srv.host == "127.0.0.1" and srv.url.startswith("http://127.0.0.1:")
        assert [a[0] for a in srv._runner.addresses] == ["127.0.0.1"]


BAD_REQUESTS = [
    b"GARBAGE\r\n\r\n",
    b"GET / HTTP/9.9\r\n\r\n",
    b"BREW /api/meta HTTP/1.1\r\nHost: x\r\n\r\n",
    b"GET /api/meta HTTP/1.1\r\nHost: x\r\nContent-Length: abc\r\n\r\n",
    b"GET /api/meta HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\nContent-Length: 3"
    b"\r\n\r\n",
    b"GET /\x00 HTTP/1.1\r\nHost: x\r\n\r\n",
    b"GET /api/meta HTTP/1.1\r\nHost: x\r\nX: " + b"a" * 20000 + b"\r\n\r\n",
    b"GET /" + b"a" * 20000 + b" HTTP/1.1\r\nHost: x\r\n\r\n",
    b"PUT /api/view HTTP/1.1\r\nHost: x\r\nContent-Length: 10\r\n\r\n[[[[[[[[[[",
    b"PUT /api/view HTTP/1.1\r\nHost: x\r\nContent-Length: 200001\r\n\r\n" + b"[" * 200000
    + b"]",
    b"PUT /api/view HTTP/1.1\r\nHost: x\r\nContent-Length: 5000\r\n\r\n" + b"1" * 5000,
    b"PUT /api/view HTTP/1.1\r\nHost: x\r\nContent-Length: 420\r\n\r\n" + b'{"frame": '
    + b"9" * 400 + b"}" + b" " * 9,
    b"PUT /api/view HTTP/1.1\r\nHost: x\r\nContent-Length: 25\r\n\r\n" + b'{"range": [0, 5e-324]}   ',
    b"GET /api/tf HTTP/1.1\r\nHost: x\r\n\r\n",
    b"DELETE /api/view HTTP/1.1\r\nHost: x\r\n\r\n",
    b"GET /api/frame?field=%ZZ&t=%FF HTTP/1.1\r\nHost: x\r\n\r\n",
]


def send_raw(port: int, data: bytes) -> bytes:
    """Send bytes as they are (no HTTP client would) and read the answer."""
    import socket
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(data if b"Connection:" in data else data.replace(
            b"\r\n\r\n", b"\r\nConnection: close\r\n\r\n", 1))
        out = b""
        try:
            while chunk := s.recv(65536):
                out += chunk
        except (ConnectionResetError, TimeoutError):
            pass
    return out


def test_client_errors_are_4xx_and_logged_at_debug_only(server, caplog):
    """aiohttp's own 400s (requests it cannot parse) and the viewer's refusals print
    nothing: no traceback, nothing at warning or above."""
    import logging
    with caplog.at_level(logging.WARNING):
        for data in BAD_REQUESTS:
            answer = send_raw(server.port, data)
            status = int(answer.split(b" ", 2)[1])
            assert 400 <= status < 500 or data.startswith(b"GET /api/tf"), (data[:40], answer[:200])
            if status >= 400 and b"application/json" in answer.split(b"\r\n\r\n")[0]:
                body = json.loads(answer.split(b"\r\n\r\n", 1)[1])
                assert body["status"] == status and "\n" not in body["error"]
    assert not caplog.records, [r.getMessage()[:200] for r in caplog.records]
    assert get_json(server, "/api/meta")[0] == 200
    assert get_json(server, "/api/tf")[0] == 200


def _cli(*args, timeout=60):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "igavox", "view", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_cli_prints_its_url_and_serves(store):
    p = _cli(store, "--port", "0")
    try:
        line = p.stdout.readline()
        assert "http://127.0.0.1:" in line, line
        url = line.split("at ", 1)[1].split()[0]
        port = int(url.rsplit(":", 1)[1].strip("/"))
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        c.request("GET", "/api/meta")
        assert c.getresponse().status == 200
    finally:
        p.terminate()
        p.wait(30)


def test_cli_prints_nothing_for_client_errors(store):
    """``igavox view`` under malformed requests: only its URL line, no traceback."""
    p = _cli(store, "--port", "0")
    try:
        line = p.stdout.readline()
        port = int(line.split("at ", 1)[1].split()[0].rsplit(":", 1)[1].strip("/"))
        for data in BAD_REQUESTS:
            send_raw(port, data)
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        c.request("GET", "/api/meta")
        assert c.getresponse().status == 200
    finally:
        p.terminate()
        out, err = p.communicate(timeout=30)
    assert err == "", err[:3000]


def test_cli_says_when_not_on_loopback(store):
    p = _cli(store, "--host", "0.0.0.0")
    try:
        assert "0.0.0.0" in p.stdout.readline()
        assert "not only on loopback" in p.stderr.readline()
    finally:
        p.terminate()
        p.wait(30)


@pytest.mark.parametrize("args, words", [
    (["/nonexistent/x.zarr"], "no such voxel store"),
    (["STORE", "--view", "/nonexistent/view.json"], "cannot read the view spec"),
    (["STORE", "--port", "70000"], "--port"),
    (["STORE", "--view", "VIEW"], "planes"),
])
def test_cli_errors_are_one_line(store, tmp_path, args, words):
    bad = tmp_path / "view.json"
    bad.write_text(json.dumps({"planes": [{"mode": "cut"}]}))
    args = [store if a == "STORE" else str(bad) if a == "VIEW" else a for a in args]
    p = subprocess.run([sys.executable, "-m", "igavox", "view", *args], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1 and words in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize("min_edge,level", [(None, 0), (16, 1)])
def test_the_first_frame_is_prepared_when_the_server_starts(store, monkeypatch,
                                                            min_edge, level):
    """The warm-up computes the current view's frame once, under the requests' keys:
    the page's requests for it then compute nothing (and answer the same bytes).
    The preview's coarse field (``preview_level`` 1) only where the grid is large
    enough (the test store's 16-24 voxels are not, unless the threshold is lowered)."""
    import time

    from igavox.viewer import data
    if min_edge is not None:
        monkeypatch.setattr(data, "PREVIEW_MIN_EDGE", min_edge)

    class Counting(StoreSource):
        calls: list = []

        def field_frame(self, name, t, bits, level=0, **kw):
            self.calls.append(("field", int(t), bits, level))
            return super().field_frame(name, t, bits, level, **kw)

        def occupancy_frame(self, t, **kw):
            self.calls.append(("occupancy", int(t)))
            return super().occupancy_frame(t, **kw)

    src = Counting(store)
    meta = src.metadata()
    assert meta["preview_level"] == level
    field = meta["fields"][0]["name"]
    prepared = [("field", 0, 8, 0), ("occupancy", 0)] + ([("field", 0, 8, 1)] if level else [])
    with ViewerServer(src) as srv:
        for _ in range(200):                  # the warm-up runs in the background
            if len(src.calls) >= len(prepared):
                break
            time.sleep(0.05)
        time.sleep(0.2)
        host, port = srv.url.split("//")[1].rstrip("/").split(":")
        got = {}
        for path in (f"/api/frame?field={field}&t=0&bits=8", "/api/occupancy?t=0") + (
                (f"/api/frame?field={field}&t=0&bits=8&level=1",) if level else ()):
            c = http.client.HTTPConnection(host, int(port), timeout=30)
            c.request("GET", path)
            r = c.getresponse()
            assert r.status == 200, path
            got[path] = r.read()
    assert sorted(src.calls) == sorted(prepared), src.calls
    with ViewerServer(store, warm=False) as srv:
        host, port = srv.url.split("//")[1].rstrip("/").split(":")
        for path, body in got.items():
            c = http.client.HTTPConnection(host, int(port), timeout=30)
            c.request("GET", path)
            assert c.getresponse().read() == body, path


def test_a_view_whose_frames_select_none_of_the_store_is_refused(server):
    n = get_json(server, "/api/meta")[1]["n_frames"]
    body = json.dumps({"frames": {"start": n + 50}}).encode()
    assert_error(server, "/api/view", 400, ("frames", "selects no frame"), method="PUT",
                 body=body)


def test_stopping_does_not_wait_for_a_browsers_open_connections(store):
    import time
    srv = ViewerServer(store).start()
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=60)
    c.request("GET", "/api/meta")
    c.getresponse().read()                 # the connection stays open (keep-alive)
    c.request("GET", "/api/frame?field=temp&t=0")
    t0 = time.perf_counter()
    srv.stop()
    assert time.perf_counter() - t0 < 5
    c.close()
