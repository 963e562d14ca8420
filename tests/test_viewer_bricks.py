"""Field bricks (igavox.viewer.bricks): the server's /api/brick and the published files.

The truth is the synthetic store's own arrays (tests/_viewer_store.py) quantized
here with the formula of docs/view.md and padded by one empty voxel: a brick
must be the slice ``P[b*B : b*B + B + 2]`` of that payload per axis, zero past
its end; at a coarser level the slice of the block means, computed here by a
loop over the blocks.  Published bricks must be the server's bytes.
"""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

pytest.importorskip("aiohttp")

from _viewer_store import frame_arrays, make_store  # noqa: E402
from test_viewer_server import assert_error, global_range, request  # noqa: E402
from igavox.viewer.bricks import brick_counts, occupied_bricks  # noqa: E402
from igavox.viewer.payloads import occupancy  # noqa: E402
from igavox.viewer.publish import publish  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("bricks") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store, warm=False).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    """The same store with each frame a shard of 8^3-voxel chunks (a brick and its
    apron then span up to 27 of them), served."""
    import dataclasses

    from igavox.store import VoxelStore
    base = VoxelStore.open(make_store(tmp_path_factory.mktemp("plain") / "p.zarr")).spec
    spec = dataclasses.replace(base, shards="frame", chunks=8)
    path = tmp_path_factory.mktemp("sharded") / "s.zarr"
    st = VoxelStore.create_or_resume(path, spec)
    for i in range(4):
        labels, fields = frame_arrays(i)
        st.write_frame(i, labels, fields)
    st.finalize()
    srv = ViewerServer(str(path), warm=False).start()
    yield srv
    srv.stop()


@pytest.mark.parametrize("level,size", [(0, 8), (0, 16), (1, 8)])
def test_bricks_of_a_sharded_frame_are_the_same(server, sharded, level, size):
    """(The sharded frame's bricks are assembled from several chunks: the same bytes
    as the one-chunk frame's, which the slice test checks against the formula.)"""
    counts = brick_counts((16, 20, 24), size, level)
    for b in np.ndindex(*counts):
        q = f"field=temp&t=3&bits=8&level={level}&size={size}&b={','.join(map(str, b))}"
        want = get_brick(server, q)[2]
        assert get_brick(sharded, q)[2] == want, q


def payload_truth(name, frame, bits):
    """The padded level-0 payload of a frame, from the formula: (Z+2, Y+2, X+2, 2) float64."""
    v = frame_arrays(frame)[1][name].astype(np.float32).astype(np.float64)
    lo, hi = global_range(name)
    L = 2 ** bits - 2
    inside = np.isfinite(v)
    q = 1 + np.floor((np.clip(np.where(inside, v, lo), lo, hi) - lo) / (hi - lo) * L + 0.5)
    P = np.zeros(tuple(n + 2 for n in v.shape) + (2,))
    if bits == 8:
        P[1:-1, 1:-1, 1:-1, 0] = np.where(inside, q - 1, 0)
        P[1:-1, 1:-1, 1:-1, 1] = np.where(inside, 255, 0)
    else:
        P[1:-1, 1:-1, 1:-1, 0] = np.where(inside, (q - 1) / L, 0)
        P[1:-1, 1:-1, 1:-1, 1] = inside
    return P


def coarse_truth(P, level, bits):
    """Block means of a padded payload over 2**level voxels (missing ones count 0)."""
    f = 1 << level
    inner = P[1:-1, 1:-1, 1:-1]
    n = [-(-k // f) for k in inner.shape[:3]]
    out = np.zeros(tuple(k + 2 for k in n) + (2,))
    for z in range(n[0]):
        for y in range(n[1]):
            for x in range(n[2]):
                blk = inner[z * f:(z + 1) * f, y * f:(y + 1) * f, x * f:(x + 1) * f]
                s = blk.reshape(-1, 2).sum(axis=0)
                out[z + 1, y + 1, x + 1] = np.floor((s + f ** 3 // 2) / f ** 3) if bits == 8 \
                    else s / f ** 3
    return out


def cut(P, b, B):
    out = np.zeros((B + 2,) * 3 + (2,))
    part = P[b[0] * B:b[0] * B + B + 2, b[1] * B:b[1] * B + B + 2, b[2] * B:b[2] * B + B + 2]
    out[:part.shape[0], :part.shape[1], :part.shape[2]] = part
    return out


def get_brick(srv, query):
    status, h, body = request(srv, "/api/brick?" + query)
    assert status == 200, (query, body[:300])
    meta = json.loads(h["X-Igavox-Meta"])
    dtype = np.uint8 if meta["dtype"] == "uint8" else np.float16
    return np.frombuffer(body, dtype).reshape(meta["shape"]), meta, body


@pytest.mark.parametrize("bits,level,size", [(8, 0, 8), (16, 0, 8), (8, 1, 8), (8, 0, 16)])
def test_bricks_are_slices_of_the_quantized_frame(server, bits, level, size):
    P = payload_truth("temp", 2, bits)
    if level:
        P = coarse_truth(P, level, bits)
    n = [-(-(k - 2) // size) for k in P.shape[:3]]
    seen_inside = 0
    for bz in range(n[0]):
        for by in range(n[1]):
            for bx in range(n[2]):
                a, meta, _ = get_brick(server, f"field=temp&t=2&bits={bits}&level={level}"
                                       f"&size={size}&b={bz},{by},{bx}")
                assert a.shape == (size + 2,) * 3 + (2,)
                want = cut(P, (bz, by, bx), size)
                if bits == 8:
                    np.testing.assert_array_equal(a, want)
                else:
                    np.testing.assert_allclose(a.astype(np.float64), want, atol=5e-4)
                seen_inside += int(want[..., 1].any())
    assert meta["counts"] == n and meta["size"] == size and meta["level"] == level
    assert seen_inside >= 2, "some bricks hold the model"


def test_a_brick_after_its_whole_frame_is_the_same(server):
    """The server cuts a brick from the whole frame when it has just quantized it: the
    same bytes as a brick read from the store's chunks."""
    fresh = get_brick(server, "field=pressure&t=1&bits=8&size=8&b=1,1,1")[2]
    assert request(server, "/api/frame?field=pressure&t=1&bits=8")[0] == 200
    assert get_brick(server, "field=pressure&t=1&bits=8&size=8&b=1,1,1")[2] == fresh
    # (a brick of another frame, not the one quantized: read from the chunks)
    assert get_brick(server, "field=pressure&t=3&bits=8&size=8&b=1,1,1")[2] != fresh


@pytest.mark.parametrize("query,status", [
    ("field=temp&t=0&b=3,0,0&size=8", 400),         # outside the 2 x 3 x 3 grid
    ("field=temp&t=0&b=0,0,3&size=8", 400),
    ("field=temp&t=0&b=0,0&size=8", 400),
    ("field=temp&t=0&b=0,0,0,0", 400),
    ("field=temp&t=0&b=-1,0,0", 400),
    ("field=temp&t=0&b=a,b,c", 400),
    ("field=temp&t=0&b=0,%2E%2E,0", 400),
    ("field=temp&t=0&b=1e3,0,0", 400),
    ("field=temp&t=0", 400),                        # no b
    ("field=temp&t=0&b=0,0,0&b=0,0,0", 400),
    ("field=temp&t=0&b=0,0,0&level=3", 400),
    ("field=temp&t=0&b=0,0,0&level=-1", 400),
    ("field=temp&t=0&b=0,0,0&size=12", 400),
    ("field=temp&t=0&b=0,0,0&size=128", 400),
    ("field=temp&t=0&b=0,0,0&bits=7", 400),
    ("field=temp&t=x&b=0,0,0", 400),
    ("field=temp&t=-1&b=0,0,0", 400),
    ("field=temp&t=4&b=0,0,0", 404),                # out of range, as /api/frame
    ("field=nope&t=0&b=0,0,0", 404),
    ("field=../labels&t=0&b=0,0,0", 404),
])
def test_bad_brick_requests(server, query, status):
    assert_error(server, "/api/brick?" + query, status)


def test_published_bricks_are_the_servers(server, store, tmp_path):
    out = publish(store, tmp_path / "site", frames="1:3", levels=3, bricks=8)
    m = json.load(open(tmp_path / "site" / "data" / "manifest.json"))
    assert m["bricks"] == {"size": 8, "level": 0, "counts": [2, 3, 3], "levels": [0, 1],
                           "counts_by_level": {"0": [2, 3, 3], "1": [1, 2, 2]}}
    assert m["meta"]["bricks"]["size"] == 8 and m["meta"]["bricks"]["levels"] == [0, 1]
    n_files = 0
    for level, counts in ((0, (2, 3, 3)), (1, (1, 2, 2))):
        for j, i in enumerate((1, 2)):      # the site's frames 0, 1 are the store's 1, 2
            for b in np.ndindex(*counts):
                _, meta, body = get_brick(server, f"field=temp&t={i}&bits=8&size=8"
                                          f"&level={level}&b={','.join(map(str, b))}")
                rel = m["files"]["brick"].format(k=0, bits=8, level=level, frame=j,
                                                 b="_".join(map(str, b)))
                path = tmp_path / "site" / "data" / rel
                mask = np.frombuffer(body, np.uint8).reshape(meta["shape"])[..., 1]
                if not path.exists():
                    # left out by the occupancy: nothing inside it (level 0: nor in its
                    # apron, which reaches a voxel; level 1's reaches two)
                    assert not (mask if level == 0 else mask[1:-1, 1:-1, 1:-1]).any(), rel
                    continue
                assert gzip.decompress(path.read_bytes()) == body
                n_files += 1
    assert n_files >= 8 and out["files"] > n_files


def test_bricks_left_out_by_the_occupancy_hold_nothing():
    """A brick is occupied when a labelled voxel lies in it or its one-voxel apron
    (truth: a loop over the bricks of a random labels volume)."""
    rng = np.random.default_rng(3)
    labels = np.zeros((40, 33, 50), np.uint8)
    for _ in range(6):
        z, y, x = rng.integers(0, labels.shape)
        labels[z, y, x] = 1
    B = 8
    counts = brick_counts(labels.shape, B)
    got = occupied_bricks(occupancy(labels), B, counts)
    want = np.zeros(counts, bool)
    for b in np.ndindex(*counts):
        sl = tuple(slice(max(k * B - 1, 0), k * B + B + 1) for k in b)
        want[b] = labels[sl].any()
    assert want.sum() >= 6 and (~want).sum() > 50
    # never an empty answer for a brick with a voxel; at most the block's slack over
    np.testing.assert_array_equal(got | want, got)
    assert (got & ~want).sum() <= want.sum() * 26


def test_small_grids_publish_no_bricks(store, tmp_path):
    publish(store, tmp_path / "site", frames="0:1", levels=1)
    m = json.load(open(tmp_path / "site" / "data" / "manifest.json"))
    assert "bricks" not in m and "brick" not in m["files"] and m["meta"]["bricks"] is None
    assert not (tmp_path / "site" / "data" / "brick").exists()


def test_the_widget_answers_bricks_as_the_server(server, store):
    pytest.importorskip("anywidget")
    from igavox.viewer import widget as wmod
    w = wmod.view(store, width=320, height=240)
    params = {"field": "temp", "t": "2", "bits": "8", "level": "0", "size": "8", "b": "1,2,0"}
    reply, bufs = w.handle({"kind": "igavox-request", "id": 3, "method": "GET",
                            "path": "/api/brick", "params": params})
    assert reply["ok"] and reply["meta"]["kind"] == "brick"
    assert bufs[0] == get_brick(server, "field=temp&t=2&bits=8&level=0&size=8&b=1,2,0")[2]
    reply, _ = w.handle({"kind": "igavox-request", "id": 4, "method": "GET",
                         "path": "/api/brick", "params": {**params, "b": "9,0,0"}})
    assert not reply["ok"] and "outside the brick grid" in reply["error"]
