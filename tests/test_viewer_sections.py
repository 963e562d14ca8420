"""``/api/histogram`` and ``/api/slice`` of the viewer's server against the store's arrays.

Histograms are compared with ``numpy.histogram`` of the stored frame; slices with a
slow NumPy reference of the sampling rules written out here (nearest voxel, and the
NaN-aware trilinear rule of docs/view.md) and, where the field is linear, with the
field's formula itself.
"""

from __future__ import annotations

import http.client
import json
import time

import numpy as np
import pytest

pytest.importorskip("aiohttp")

from _viewer_store import GRID, frame_arrays, make_store  # noqa: E402
from igavox.store import VoxelStore  # noqa: E402
from igavox.view.defaults import default_range  # noqa: E402
from igavox.viewer.resample import histogram, plane_axes  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("sections") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store, warm=False).start()
    yield srv
    srv.stop()


def get(srv, path):
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=60)
    try:
        c.request("GET", path)
        r = c.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        c.close()


def global_range(store, name):
    st = VoxelStore.open(store).field_stats[name]
    return default_range(st["min"], st["max"])


@pytest.mark.parametrize("name, t", [("temp", 0), ("pressure", 2), ("temp", 3)])
def test_histogram_of_a_frame_is_numpys(server, store, name, t):
    st, _, body = get(server, f"/api/histogram?field={name}&t={t}&bins=37")
    assert st == 200, body
    r = json.loads(body)
    v = VoxelStore.open(store).read_frame(t)["fields"][name].astype(np.float32)  # float16 too
    lo, hi = global_range(store, name)
    counts, edges = np.histogram(v[np.isfinite(v)], bins=37, range=(lo, hi))
    assert r["counts"] == counts.tolist()
    np.testing.assert_allclose(r["edges"], edges, rtol=0, atol=0)
    assert r["total"] == np.isfinite(v).sum() and r["range"] == [lo, hi]


def test_histogram_over_all_frames_sums_them(server, store):
    st, _, body = get(server, "/api/histogram?field=temp")
    assert st == 200
    r = json.loads(body)
    lo, hi = global_range(store, "temp")
    vs = VoxelStore.open(store)
    allv = np.concatenate([vs.read_frame(i)["fields"]["temp"].ravel() for i in range(4)]
                          ).astype(np.float32)
    counts, _ = np.histogram(allv[np.isfinite(allv)], bins=128, range=(lo, hi))
    assert r["counts"] == counts.tolist() and r["frames"] == 4 and r["frame"] == "all"
    assert json.loads(get(server, "/api/histogram?field=temp&t=all")[2]) == r


def test_histogram_kernel_at_the_edges():
    """Values exactly on bin edges, the range's ends, NaN and values outside: numpy's bins."""
    rng = np.random.default_rng(3)
    edges = np.linspace(-1.0, 2.0, 11)
    v = np.concatenate([edges, rng.uniform(-1.5, 2.5, 5000), [np.nan, np.inf, -np.inf]])
    v = v.astype(np.float32)
    counts, e = histogram(v, -1.0, 2.0, 10)
    f = v[np.isfinite(v)]
    assert counts.tolist() == np.histogram(f, bins=10, range=(-1.0, 2.0))[0].tolist()


def test_histogram_is_fast_once_cached(server):
    get(server, "/api/histogram?field=pressure&t=1")
    t0 = time.perf_counter()
    for _ in range(10):
        assert get(server, "/api/histogram?field=pressure&t=1")[0] == 200
    assert (time.perf_counter() - t0) / 10 < 0.2


def reference_plane(values, origin, normal, size, spacing, nearest):
    """Slow reference: every pixel's world point, then the rule written out per pixel."""
    n, u, v = plane_axes(normal)
    W, H = size
    Z, Y, X = values.shape
    out = np.full((H, W), np.nan)
    for j in range(H):
        for i in range(W):
            p = np.asarray(origin) + (i + 0.5 - W / 2) * spacing * u \
                + (H / 2 - j - 0.5) * spacing * v
            q = (p - np.asarray(GRID.origin)) / GRID.spacing - 0.5       # x, y, z
            if nearest:
                a, b, c = np.floor(q + 0.5).astype(int)
                if 0 <= a < X and 0 <= b < Y and 0 <= c < Z:
                    out[j, i] = values[c, b, a]
                continue
            f = np.floor(q).astype(int)
            acc = wsum = 0.0
            for corner in np.ndindex(2, 2, 2):
                idx = f + np.asarray(corner)
                if np.any(idx < 0) or np.any(idx >= (X, Y, Z)):
                    continue
                x = values[idx[2], idx[1], idx[0]]
                if np.isnan(x):
                    continue
                w = np.prod(np.where(corner, q - f, 1 - (q - f)))
                acc += w * x
                wsum += w
            if wsum >= 0.5:
                out[j, i] = acc / wsum
    return out


def fetch_plane(server, query):
    st, hdr, body = get(server, "/api/slice?" + query)
    assert st == 200, body
    meta = json.loads(hdr["X-Igavox-Meta"])
    return np.frombuffer(body, "<f4").reshape(meta["shape"]), meta


@pytest.mark.parametrize("origin, normal, interp", [
    ((0.3, 0.2, 0.1), (0, 0, 1), "linear"),
    ((-1.0, 0.4, 0.0), (1, 0, 0), "nearest"),
    ((0.5, -0.3, 0.7), (0.3, -0.5, 0.8), "linear"),        # oblique
    ((0.5, -0.3, 0.7), (0.3, -0.5, 0.8), "nearest"),
])
def test_slice_is_the_reference_resampling(server, store, origin, normal, interp):
    W, H, s = 23, 17, 0.41
    img, meta = fetch_plane(server, f"field=pressure&t=1&origin={','.join(map(str, origin))}"
                            f"&normal={','.join(map(str, normal))}&size={W},{H}&spacing={s}"
                            f"&interp={interp}")
    vals = VoxelStore.open(store).read_frame(1)["fields"]["pressure"].astype(np.float64)
    ref = reference_plane(vals, origin, normal, (W, H), s, interp == "nearest")
    assert np.isfinite(ref).sum() > 50
    np.testing.assert_array_equal(np.isnan(img), np.isnan(ref))
    np.testing.assert_allclose(img[np.isfinite(img)], ref[np.isfinite(ref)], rtol=1e-5,
                               atol=1e-5)
    assert meta["spacing"] == s and meta["interp"] == interp


def test_slice_of_a_linear_field_is_the_formula(server):
    """temp = x + 10 + 2 t is linear: trilinear samples inside the model equal it."""
    origin, normal = (3.0, 0.0, 0.0), (0.2, 0.1, 1.0)
    img, meta = fetch_plane(server, "field=temp&t=2&origin=3,0,0&normal=0.2,0.1,1&size=40,30")
    u, v, c = (np.asarray(meta[k]) for k in ("u", "v", "corner"))
    s = meta["spacing"]
    jj, ii = np.mgrid[0:30, 0:40]
    p = c + (ii[..., None] + 0.5) * s * u - (jj[..., None] + 0.5) * s * v
    labels, _ = frame_arrays(2)
    # pixels whose 8 voxels are all inside the box patch: plain trilinear, exact
    inside = (np.abs(p[..., 0] - 3) <= 1.4) & (np.abs(p[..., 1]) <= 2.4) & \
        (np.abs(p[..., 2]) <= 1.9)
    assert inside.sum() > 100
    np.testing.assert_allclose(img[inside], p[..., 0][inside] + 10 + 4, atol=1e-4)
    # the default spacing fits the box seen along the normal
    assert meta["spacing"] == pytest.approx(max(np.abs(u) @ (12, 10, 8) / 40,
                                                np.abs(v) @ (12, 10, 8) / 30))


@pytest.mark.parametrize("query, status", [
    ("field=temp&t=0&origin=0,0&normal=0,0,1&size=4,4", 400),
    ("field=temp&t=0&origin=0,0,0&normal=0,0,0&size=4,4", 400),
    ("field=temp&t=0&origin=0,0,nan&normal=0,0,1&size=4,4", 400),
    ("field=temp&t=0&origin=0,0,0&normal=0,0,1&size=0,4", 400),
    ("field=temp&t=0&origin=0,0,0&normal=0,0,1&size=4,4&interp=cubic", 400),
    ("field=temp&t=0&origin=0,0,0&normal=0,0,1&size=4,4&spacing=-1", 400),
    ("field=nope&t=0&origin=0,0,0&normal=0,0,1&size=4,4", 404),
    ("field=temp&t=9&origin=0,0,0&normal=0,0,1&size=4,4", 404),
])
def test_slice_refuses_malformed_requests(server, query, status):
    st, _, body = get(server, "/api/slice?" + query)
    assert st == status and "error" in json.loads(body), body


@pytest.mark.parametrize("query, status", [
    ("field=temp&t=x", 400), ("field=temp&bins=0", 400), ("field=nope", 404),
    ("t=0", 400), ("field=temp&t=7", 404)])
def test_histogram_refuses_malformed_requests(server, query, status):
    st, _, body = get(server, "/api/histogram?" + query)
    assert st == status and "error" in json.loads(body), body
