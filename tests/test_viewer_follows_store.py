"""The viewer server follows its store on disk: frames written, rewritten or regridded
while it serves are read again, and a store deleted or unreadable is a 503.

The metadata and every payload of one answer come from one version of the store
(its ``generation``): a payload is never quantized over another version's range,
nor of another version's grid.
"""

from __future__ import annotations

import gzip
import http.client
import json
import os
import shutil
import threading
import time

import numpy as np
import pytest

pytest.importorskip("aiohttp")

from _viewer_store import GRID, TIMES, frame_arrays, make_store  # noqa: E402
from igavox.grid import VoxelGrid  # noqa: E402
from igavox.store import FieldSpec, StoreSpec, VoxelStore  # noqa: E402
from igavox.viewer.data import StoreSource, pack_field  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402

#: the regridded store: half the voxels per axis, its field 17 times larger
COARSE = VoxelGrid(origin=GRID.origin, spacing=1.0, shape=(12, 10, 8))
SCALE = 17.0


def request(srv, path, *, method="GET", body=None):
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=60)
    try:
        data = None if body is None else json.dumps(body).encode()
        c.request(method, path, body=data, headers={"Accept-Encoding": "gzip"})
        r = c.getresponse()
        raw = r.read()
        if r.getheader("Content-Encoding") == "gzip":
            raw = gzip.decompress(raw)
        return r.status, dict(r.getheaders()), raw
    finally:
        c.close()


def meta(srv):
    status, _, body = request(srv, "/api/meta")
    assert status == 200, body
    return json.loads(body)


def payload(srv, path):
    """(description, array) of a volume endpoint."""
    status, h, body = request(srv, path)
    assert status == 200, (path, status, body[:300])
    m = json.loads(h["X-Igavox-Meta"])
    return m, np.frombuffer(body, m["dtype"]).reshape(m["shape"])


def temp_range(m):
    f = next(f for f in m["fields"] if f["name"] == "temp")
    return [f["min"], f["max"]]


def arrays_on(grid: VoxelGrid, i: int, scale: float = 1.0):
    """The arrays of frame ``i`` of the test store (tests/_viewer_store.py) on ``grid``,
    the temperature times ``scale``."""
    x, y, z = (grid.centres(a) for a in range(3))
    Z, Y, X = np.meshgrid(z, y, x, indexing="ij")
    labels = np.zeros(X.shape, np.uint16)
    labels[(X + 2) ** 2 + (Y - (i - 1.5)) ** 2 + Z ** 2 <= 3.5 ** 2] = 1
    labels[(np.abs(X - 3) <= 2) & (np.abs(Y) <= 3) & (np.abs(Z) <= 2.5)] = 2
    inside = labels > 0
    temp = np.where(inside, (X + 10 + 2 * i) * scale, np.nan).astype(np.float32)
    pressure = np.where(inside, Y ** 2 + Z, np.nan).astype(np.float32)
    return labels, {"temp": temp, "pressure": pressure}


def write_store(path, grid=GRID, scale=1.0, *, frames=range(4), overwrite=False):
    """Write (or replace, with ``overwrite``) the test store on ``grid``."""
    spec = StoreSpec(grid=grid, frame_indices=(0, 1, 2, 3), times=TIMES,
                     fields=(FieldSpec(name="temp", units="K", source_field="T"),
                             FieldSpec(name="pressure", units="kPa", dtype="float16",
                                       source_field="p")),
                     parameters={"resolution": grid.shape[0]}, input_checksum="sha256:test",
                     length_unit="mm", time_unit="s")
    with VoxelStore.create_or_resume(path, spec, overwrite=overwrite) as st:
        for i in frames:
            st.write_frame(i, *arrays_on(grid, i, scale))
        if not st.pending():
            st.finalize()


def until(fn, timeout=5.0):
    """Poll ``fn`` until it is true (a server that follows the store needs no wait;
    the time lets one that re-reads it now and then show what it serves then)."""
    end = time.monotonic() + timeout
    while not fn():
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def expected_field(values, lo, hi):
    return pack_field(values, lo, hi, 8)


def test_frames_written_while_serving_are_served(tmp_path):
    """A viewer started on a store still being written: the new frames appear, and
    the frames it had served are quantized again over the grown global range."""
    path = tmp_path / "s.zarr"
    make_store(path, frames=[0], finalize=False)
    with ViewerServer(path) as srv:
        m0 = meta(srv)
        assert m0["done"] == [True, False, False, False] and not m0["complete"]
        p0, a0 = payload(srv, "/api/frame?field=temp&t=0&bits=8")
        assert p0["range"] == temp_range(m0)
        assert request(srv, "/api/labels?t=2")[0] == 409
        make_store(path, frames=[1, 2, 3], finalize=False)
        with VoxelStore.open(path, mode="r+") as st:
            st.finalize()
        assert until(lambda: meta(srv)["complete"])
        m1 = meta(srv)
        assert m1["done"] == [True] * 4
        assert temp_range(m1)[1] > temp_range(m0)[1]          # frame 3 is the hottest
        p1, a1 = payload(srv, "/api/frame?field=temp&t=0&bits=8")
        assert p1["range"] == temp_range(m1)
        np.testing.assert_array_equal(a1, expected_field(frame_arrays(0)[1]["temp"],
                                                         *temp_range(m1)))
        lab, a = payload(srv, "/api/labels?t=2")
        np.testing.assert_array_equal(a, frame_arrays(2)[0])
        assert m1["generation"] > m0["generation"] == p0["generation"]
        assert p1["generation"] == m1["generation"]
        assert p1["identity"] == p0["identity"] == m1["frame_ids"][0]
        assert lab["identity"] == m1["frame_ids"][2] is not None


def test_a_regridded_store_is_served_anew(tmp_path):
    """``igavox voxelize --overwrite`` with another grid replaces the folder: meta,
    frames, labels, occupancy and raw files all come from the new store."""
    path = tmp_path / "s.zarr"
    write_store(path)
    with ViewerServer(path) as srv:
        m0 = meta(srv)
        for p in ("/api/frame?field=temp&t=1", "/api/labels?t=1", "/api/occupancy?t=1",
                  "/api/frame?field=temp&t=1&level=1"):
            payload(srv, p)
        write_store(path, COARSE, SCALE, overwrite=True)
        assert until(lambda: meta(srv)["array_shape"] == [8, 10, 12])
        m1 = meta(srv)
        assert m1["grid"]["spacing"] == 1.0
        assert temp_range(m1)[1] > 10 * temp_range(m0)[1]
        labels, fields = arrays_on(COARSE, 1, SCALE)
        pf, af = payload(srv, "/api/frame?field=temp&t=1")
        assert pf["shape"] == [10, 12, 14, 2] and pf["range"] == temp_range(m1)
        np.testing.assert_array_equal(af, expected_field(fields["temp"], *temp_range(m1)))
        pl, al = payload(srv, "/api/labels?t=1")
        np.testing.assert_array_equal(al, labels)
        po, ao = payload(srv, "/api/occupancy?t=1")
        assert ao.shape == (1, 2, 2)
        assert payload(srv, "/api/frame?field=temp&t=1&level=1")[0]["shape"] == [6, 7, 8, 2]
        assert m1["generation"] > m0["generation"]
        for p in (pf, pl, po):
            assert p["generation"] == m1["generation"]
            assert p["identity"] == m1["frame_ids"][1]
        status, h, raw = request(srv, "/store/zarr.json")
        assert status == 200 and int(h["X-Igavox-Generation"]) == m1["generation"]
        assert json.loads(raw)["attributes"]["igavox"]["spec"]["grid"]["shape"] == [12, 10, 8]
        status, view = request(srv, "/api/view")[::2]
        assert status == 200 and json.loads(view)["range"] == temp_range(m1)


def test_a_frame_rewritten_in_place_is_read_again(tmp_path):
    path = tmp_path / "s.zarr"
    write_store(path)
    with ViewerServer(path) as srv:
        payload(srv, "/api/labels?t=1")
        p0, _ = payload(srv, "/api/frame?field=pressure&t=1&bits=16")
        with VoxelStore.open(path, mode="r+") as st:
            st.write_frame(1, *arrays_on(GRID, 3))        # frame 1 now holds frame 3
        m = meta(srv)
        _, lab = payload(srv, "/api/labels?t=1")
        np.testing.assert_array_equal(lab, frame_arrays(3)[0])
        p1, a = payload(srv, "/api/frame?field=pressure&t=1&bits=16")
        assert p1["identity"] != p0["identity"] and p1["identity"] == m["frame_ids"][1]
        np.testing.assert_array_equal(a, pack_field(frame_arrays(3)[1]["pressure"]
                                                    .astype(np.float16).astype(np.float32),
                                                    *p1["range"], 16))


ENDPOINTS = [("GET", "/api/meta", None), ("GET", "/api/view", None),
             ("GET", "/api/view/default", None), ("GET", "/api/tf", None),
             ("POST", "/api/tf", {}), ("PUT", "/api/view", {}),
             ("GET", "/api/frame?field=temp&t=0", None), ("GET", "/api/labels?t=0", None),
             ("GET", "/api/occupancy?t=0", None), ("GET", "/store/zarr.json", None),
             ("GET", "/store/fields/temp/zarr.json", None)]


def assert_all_503(srv, words):
    for method, path, body in ENDPOINTS:
        status, h, raw = request(srv, path, method=method, body=body)
        assert status == 503, (path, status, raw[:200])
        assert h["Content-Type"].startswith("application/json")
        d = json.loads(raw)
        assert d["status"] == 503 and words in d["error"] and "\n" not in d["error"], d


def test_a_deleted_store_is_503_until_it_is_back(tmp_path):
    path = tmp_path / "s.zarr"
    write_store(path)
    with ViewerServer(path) as srv:
        g0 = meta(srv)["generation"]
        for _, p, _ in ENDPOINTS[6:]:
            assert request(srv, p)[0] == 200        # in the cache now
        shutil.rmtree(path)
        assert_all_503(srv, "the store is gone")
        write_store(path, COARSE)
        m = meta(srv)
        assert m["generation"] > g0 and m["array_shape"] == [8, 10, 12]
        assert payload(srv, "/api/frame?field=temp&t=0")[0]["shape"] == [10, 12, 14, 2]


@pytest.mark.parametrize("replacement", ["garbage", "foreign", "file"])
def test_a_store_replaced_by_something_unreadable_is_503(tmp_path, replacement):
    path = tmp_path / "s.zarr"
    write_store(path)
    with ViewerServer(path) as srv:
        for _, p, _ in ENDPOINTS[6:]:
            assert request(srv, p)[0] == 200
        shutil.rmtree(path)
        if replacement == "file":
            path.write_text("not a store")
            words = "the store is gone"
        else:
            path.mkdir()
            (path / "zarr.json").write_text("{not json" if replacement == "garbage" else
                                            json.dumps({"zarr_format": 3, "node_type": "group",
                                                        "attributes": {}}))
            words = "can no longer be read"
        assert_all_503(srv, words)
        assert_all_503(srv, words)            # the same answer while nothing changes


def test_the_current_view_that_no_longer_fits_is_409(tmp_path):
    """A view PUT for a field the new store lacks: the view endpoints say so (409),
    the rest keeps serving."""
    path = tmp_path / "s.zarr"
    write_store(path)
    with ViewerServer(path) as srv:
        assert request(srv, "/api/view", method="PUT", body={"field": "pressure"})[0] == 200
        shutil.rmtree(path)
        make = StoreSpec(grid=COARSE, frame_indices=(0,), times=(0.0,),
                         fields=(FieldSpec(name="temp", units="K"),), length_unit="mm",
                         time_unit="s")
        with VoxelStore.create_or_resume(path, make) as st:
            labels, fields = arrays_on(COARSE, 0)
            st.write_frame(0, labels, {"temp": fields["temp"]})
            st.finalize()
        for p in ("/api/view", "/api/tf"):
            status, _, raw = request(srv, p)
            assert status == 409 and "no longer fits" in json.loads(raw)["error"], raw
        assert request(srv, "/api/frame?field=temp&t=0")[0] == 200
        assert request(srv, "/api/view", method="PUT", body={})[0] == 200
        assert request(srv, "/api/tf")[0] == 200


def test_metadata_and_payloads_come_from_one_version(tmp_path):
    """While a writer regrids the store again and again, every payload described as of
    a version matches that version's metadata (grid, range, frame identity)."""
    path = tmp_path / "s.zarr"
    write_store(path)
    stop = threading.Event()

    def writer():
        k = 0
        while not stop.is_set() and k < 12:
            k += 1
            grid, scale = (COARSE, SCALE) if k % 2 else (GRID, 1.0)
            write_store(path, grid, scale, overwrite=True)
            time.sleep(0.05)

    with ViewerServer(path, warm=False) as srv:
        th = threading.Thread(target=writer)
        th.start()
        checked, statuses = 0, set()
        try:
            deadline = time.monotonic() + 20
            while th.is_alive() and time.monotonic() < deadline:
                s1, _, b1 = request(srv, "/api/meta")
                got = [request(srv, p) for p in ("/api/frame?field=temp&t=0&bits=8",
                                                 "/api/labels?t=0")]
                s2, _, b2 = request(srv, "/api/meta")
                statuses |= {s1, s2, *(g[0] for g in got)}
                if s1 != 200 or s2 != 200 or any(g[0] != 200 for g in got):
                    continue
                m1, m2 = json.loads(b1), json.loads(b2)
                for _, h, raw in got:
                    d = json.loads(h["X-Igavox-Meta"])
                    if not m1["generation"] == d["generation"] == m2["generation"]:
                        continue
                    Z, Y, X = m1["array_shape"]
                    assert d["identity"] == m1["frame_ids"][0]
                    if d["kind"] == "field":
                        assert d["shape"] == [Z + 2, Y + 2, X + 2, 2]
                        assert d["range"] == temp_range(m1)
                    else:
                        assert d["shape"] == [Z, Y, X]
                    checked += 1
        finally:
            stop.set()
            th.join(60)
    assert statuses <= {200, 409, 503}, statuses
    print(f"{checked} payloads checked against their version; statuses {sorted(statuses)}")
    assert checked >= 4, checked


def test_a_change_the_stat_misses_is_seen_once_the_bytes_are_compared(tmp_path, monkeypatch):
    """File times are coarse and inode numbers reused: the metadata's bytes are
    compared now and then even when its stat looks unchanged."""
    from igavox.viewer import follow
    path = tmp_path / "s.zarr"
    write_store(path, frames=[0, 1])
    monkeypatch.setattr(follow.Follower, "_key", lambda self: ("same",))
    monkeypatch.setattr(follow, "RECHECK", 1e6)
    src = StoreSource(path)
    v0 = src.version()
    assert src.metadata()["done"] == [True, True, False, False]
    write_store(path, frames=[2])
    assert src.version() is v0                      # the stat looks the same
    monkeypatch.setattr(follow, "RECHECK", 0.0)     # ... until the bytes are compared
    assert src.metadata()["done"] == [True, True, True, False]
    assert src.version().generation == v0.generation + 1


def test_a_payload_read_while_the_store_changes_is_read_again(tmp_path, monkeypatch):
    """A frame whose store changes between its read and the check after it is read
    again from the new version, never cached as the old one."""
    path = tmp_path / "s.zarr"
    write_store(path)
    src = StoreSource(path)
    real = VoxelStore.read_frame
    calls = []

    def read_and_regrid(self, i, **kw):
        out = real(self, i, **kw)
        if not calls:
            write_store(path, COARSE, SCALE, overwrite=True)
        calls.append(i)
        return out

    monkeypatch.setattr(VoxelStore, "read_frame", read_and_regrid)
    arr, d = src.field_frame("temp", 0, 8)
    assert len(calls) == 2 and arr.shape == (10, 12, 14, 2)
    assert d["generation"] == src.version().generation
    assert os.path.isdir(path)
