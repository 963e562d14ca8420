"""The voxel store (igavox.store, docs/store.md): layout, attributes, resume, size."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import zarr

import igavox
from igavox.store import layout as store_layout
from igavox.errors import IgavoxError
from igavox.store import FieldSpec, StoreSpec, VoxelStore, labels_dtype_for
from igavox.grid import VoxelGrid

GRID = VoxelGrid(origin=(-1.0, 2.0, 0.5), spacing=0.25, shape=(12, 10, 8))   # (X, Y, Z)
TIMES = (0.0, 0.1, 0.2, 0.3)


def make_spec(**kw) -> StoreSpec:
    base = dict(grid=GRID, frame_indices=(0, 2, 4, 6), times=TIMES,
                fields=(FieldSpec(name="pressure", units="kPa", source_field="p"),
                        FieldSpec(name="strain", units="1", dtype="float16",
                                  source_field="E", quantity="von_mises")),
                labels_dtype="uint16", store_xi=True,
                parameters={"resolution": 12, "interp": "exact", "fields": ["p", "E"]},
                input_checksum="sha256:0123abcd", length_unit="mm", time_unit="s")
    base.update(kw)
    return StoreSpec(**base)


def make_frame(i: int, shape=GRID.array_shape, seed: int = 0):
    """Random labels (some frames empty) with fields and xi NaN outside."""
    rng = np.random.default_rng(1000 * seed + i)
    labels = rng.integers(0, 4, shape).astype(np.uint16)
    if i == 3:
        labels[:] = 0                        # a frame with nothing inside
    inside = labels > 0
    p = np.where(inside, rng.normal(100.0, 20.0, shape), np.nan)
    e = np.where(inside, rng.random(shape), np.nan)
    xi = np.where(inside[..., None], rng.random(shape + (3,)), np.nan).astype(np.float32)
    return labels, {"pressure": p, "strain": e}, xi


def make_flags(labels):
    """Inversion status: some inside voxels flagged 3 (outside), the rest 0."""
    every7 = (np.arange(labels.size).reshape(labels.shape) % 7) == 0
    return np.where((labels > 0) & every7, 3, 0).astype(np.uint8)


def write(store, i, seed=0, timings=None):
    labels, fields, xi = make_frame(i, seed=seed)
    store.write_frame(i, labels, fields, xi=xi, flags=make_flags(labels),
                      timings=timings or {"intersection": 0.5 + i, "infill": 0.25})


def assert_frame(store, i, seed=0):
    labels, fields, xi = make_frame(i, seed=seed)
    got = store.read_frame(i)
    assert got["labels"].dtype == np.uint16
    np.testing.assert_array_equal(got["labels"], labels)
    assert got["fields"]["pressure"].dtype == np.float32
    np.testing.assert_array_equal(got["fields"]["pressure"], fields["pressure"].astype(np.float32))
    assert got["fields"]["strain"].dtype == np.float16
    np.testing.assert_array_equal(got["fields"]["strain"], fields["strain"].astype(np.float16))
    np.testing.assert_array_equal(got["xi"], xi)
    np.testing.assert_array_equal(got["flags"], make_flags(labels))
    for a in (got["fields"]["pressure"], got["fields"]["strain"], got["xi"][..., 0]):
        np.testing.assert_array_equal(np.isnan(a), labels == 0)      # NaN exactly outside
    assert got["time"] == TIMES[i] and got["frame_index"] == 2 * i


def zjson(path, *parts):
    with open(os.path.join(path, *parts, "zarr.json")) as fh:
        return json.load(fh)


# ------------------------------------------------------------------ round trip
def test_round_trip_all_frames(tmp_path):
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    assert s.pending() == [0, 1, 2, 3] and not s.done_frames().any()
    for i in range(4):
        write(s, i)
    s.finalize()
    back = VoxelStore.open(path)
    assert back.complete and back.pending() == [] and back.done_frames().all()
    for i in range(4):
        assert_frame(back, i)
    empty = back.read_frame(3)
    assert np.isnan(empty["fields"]["pressure"]).all() and not empty["labels"].any()
    assert back.frame_nbytes(3)["fields/pressure"] == 0       # all-fill chunk not stored
    with pytest.raises(IgavoxError, match="read-only"):
        write(back, 0)


def test_spec_dict_round_trip_and_validation():
    spec = make_spec()
    again = StoreSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec and again.differences(spec) == []
    assert spec.igavox_version == igavox.__version__
    assert labels_dtype_for(65534) == "uint16" and labels_dtype_for(65535) == "uint32"
    for bad in ("", "a/b", "..", "__x"):
        with pytest.raises(IgavoxError, match="Zarr array"):
            FieldSpec(name=bad)
    with pytest.raises(IgavoxError, match="dtype"):
        FieldSpec(name="f", dtype="float64")
    with pytest.raises(IgavoxError, match="3 times for 4 frames"):
        make_spec(times=(0.0, 1.0, 2.0))
    with pytest.raises(IgavoxError, match="JSON"):
        make_spec(parameters={"tolerance": float("nan")})


# ------------------------------------------------------------------ layout
def test_one_frame_per_chunk_and_zstd_shuffle(tmp_path):
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    write(s, 0)
    Z, Y, X = GRID.array_shape
    expect = {"labels/patches/0": ("uint16", 0, [4, Z, Y, X], ["t", "z", "y", "x"]),
              "fields/pressure": ("float32", "NaN", [4, Z, Y, X], ["t", "z", "y", "x"]),
              "fields/strain": ("float16", "NaN", [4, Z, Y, X], ["t", "z", "y", "x"]),
              "xi": ("float32", "NaN", [4, Z, Y, X, 3], ["t", "z", "y", "x", "c"])}
    for name, (dtype, fill, shape, dims) in expect.items():
        meta = zjson(path, name)
        assert meta["node_type"] == "array" and meta["zarr_format"] == 3
        assert (meta["data_type"], meta["fill_value"], meta["shape"]) == (dtype, fill, shape)
        assert meta["dimension_names"] == dims
        assert meta["chunk_grid"]["configuration"]["chunk_shape"] == [1] + shape[1:]
        codecs = [c["name"] for c in meta["codecs"]]
        assert codecs == ["bytes", "blosc", "crc32c"], name     # a checksum on every chunk
        blosc = meta["codecs"][1]["configuration"]
        assert (blosc["cname"], blosc["clevel"], blosc["shuffle"]) == ("zstd", 2, "shuffle")
        assert blosc["typesize"] == np.dtype(dtype).itemsize
        assert zarr.open_array(os.path.join(path, name), mode="r").nchunks_initialized == 1
    assert sorted(os.listdir(os.path.join(path, "fields", "pressure", "c"))) == ["0"]


def test_large_frames_become_one_shard(tmp_path, monkeypatch):
    # stores written before the spec recorded its sharding: z-slab shards over a size
    monkeypatch.setattr(store_layout, "_MAX_CHUNK_BYTES", 1000)
    monkeypatch.setattr(store_layout, "_INNER_CHUNK_BYTES", 12 * 10 * 4 * 3)
    path = str(tmp_path / "big.zarr")
    s = VoxelStore.create_or_resume(path, make_spec(shards="legacy"))
    for i in range(4):
        write(s, i)
    Z, Y, X = GRID.array_shape
    meta = zjson(path, "fields", "pressure")
    assert meta["chunk_grid"]["configuration"]["chunk_shape"] == [1, Z, Y, X]   # the shard
    shard = meta["codecs"][0]
    assert shard["name"] == "sharding_indexed"
    inner = shard["configuration"]["chunk_shape"]
    assert inner[:2] == [1, 2] and Z % inner[1] == 0 and inner[2:] == [Y, X]
    assert [c["name"] for c in shard["configuration"]["codecs"]] == ["bytes", "blosc", "crc32c"]
    assert [c["name"] for c in shard["configuration"]["index_codecs"]][-1] == "crc32c"
    assert zjson(path, "xi")["codecs"][0]["configuration"]["chunk_shape"] == [1, 1, Y, X, 3]
    for i in range(4):
        assert_frame(VoxelStore.open(path), i)


# --------------------------------------------------------------- attributes
def test_attributes_complete(tmp_path):
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    for i in range(4):
        write(s, i)
    s.finalize()
    root = zarr.open_group(path, mode="r")                    # plain zarr, no igavox
    attrs = root.attrs.asdict()
    records = root["igavox"].attrs.asdict()                  # the frame records' node
    meta = {**attrs["igavox"], **records}
    assert meta["layout_version"] == 3 and meta["complete"] is True
    assert set(records) == {"frames", "field_stats", "timings", "complete", "added_fields",
                            "adding"}
    assert meta["records"]["frames_done"] == 4
    spec = meta["spec"]
    assert spec["grid"]["origin"] == [-1.0, 2.0, 0.5] and spec["grid"]["spacing"] == 0.25
    assert spec["grid"]["shape"] == [12, 10, 8] and spec["grid"]["axis_order"] == ["z", "y", "x"]
    assert spec["times"] == list(TIMES) and spec["frame_indices"] == [0, 2, 4, 6]
    assert spec["input_checksum"] == "sha256:0123abcd"
    assert spec["parameters"] == {"resolution": 12, "interp": "exact", "fields": ["p", "E"]}
    assert spec["igavox_version"] == igavox.__version__
    frames = [make_frame(i) for i in range(4)]
    for name, dtype, units in (("pressure", np.float32, "kPa"), ("strain", np.float16, "1")):
        stored = np.stack([f[1][name].astype(dtype) for f in frames])
        st = meta["field_stats"][name]
        assert st["units"] == units and st["dtype"] == np.dtype(dtype).name
        assert st["min"] == float(np.nanmin(stored)) and st["max"] == float(np.nanmax(stored))
        assert st["inside_voxels"] == int((~np.isnan(stored)).sum())
    timings = dict(meta["timings"])
    # the store books its own write time per frame (it used to record 0.0)
    per_frame = [r["timings"]["store_write"] for r in meta["frames"]]
    assert all(t > 0 for t in per_frame)
    assert timings.pop("store_write") == pytest.approx(sum(per_frame))
    assert timings == pytest.approx({"intersection": 0.5 + 1.5 + 2.5 + 3.5, "infill": 1.0})
    assert zjson(path, "fields", "pressure")["attributes"]["units"] == "kPa"
    # OME-NGFF 0.5
    ome = attrs["ome"]
    assert ome["version"] == "0.5"
    (ms,) = ome["multiscales"]
    assert [(a["name"], a["type"], a.get("unit")) for a in ms["axes"]] == [
        ("t", "time", "second"), ("z", "space", "millimeter"), ("y", "space", "millimeter"),
        ("x", "space", "millimeter")]
    (ds,) = ms["datasets"]
    assert ds["path"] == "fields/pressure"
    scale, trans = ds["coordinateTransformations"]
    assert scale["type"] == "scale" and trans["type"] == "translation"
    assert scale["scale"] == pytest.approx([0.1, 0.25, 0.25, 0.25])
    assert trans["translation"] == pytest.approx([0.0, 0.5 + 0.125, 2.0 + 0.125, -1.0 + 0.125])
    arr = zarr.open_group(path, mode="r")[ds["path"]]
    assert isinstance(arr, zarr.Array) and arr.metadata.dimension_names == ("t", "z", "y", "x")
    # world centre of voxel (t, k, j, i) = index * scale + translation = grid's centre
    idx = np.array([2, 3, 4, 5])
    world = idx * np.array(scale["scale"]) + np.array(trans["translation"])
    assert world[1:][::-1] == pytest.approx(np.array(GRID.origin) + (idx[1:][::-1] + 0.5) * 0.25)
    labels = zarr.open_group(path, mode="r")["labels"]
    assert labels.attrs["ome"]["labels"] == ["patches"]
    patches = zarr.open_group(path, mode="r")["labels/patches"].attrs["ome"]
    assert patches["multiscales"][0]["datasets"][0]["path"] == "0" and "image-label" in patches


# ------------------------------------------------------------------ resume
_CRASH = textwrap.dedent("""
    import json, os, signal, sys
    import numpy as np
    from igavox.store import StoreSpec, VoxelStore
    path, spec = sys.argv[1], StoreSpec.from_dict(json.loads(sys.argv[2]))
    s = VoxelStore.create_or_resume(path, spec)
    assert s.pending() == [1, 3], s.pending()
    VoxelStore._save = lambda self: os.kill(os.getpid(), signal.SIGKILL)  # the done mark
    Z, Y, X = spec.grid.array_shape
    lab = np.ones((Z, Y, X), np.uint16)
    s.write_frame(1, lab, {"pressure": np.full((Z, Y, X), 7.0), "strain": np.ones((Z, Y, X))},
                  xi=np.zeros((Z, Y, X, 3), np.float32), flags=np.zeros((Z, Y, X), np.uint8))
    print("not killed")
""")


def test_resume_after_sigkill_between_data_and_done_mark(tmp_path):
    path = str(tmp_path / "out.zarr")
    spec = make_spec()
    s = VoxelStore.create_or_resume(path, spec)
    write(s, 0)
    write(s, 2)
    before = s.attrs
    s.close()                                 # the writer lock: one writer at a time
    run = subprocess.run([sys.executable, "-c", _CRASH, path, json.dumps(spec.to_dict())],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr
    stray = os.path.join(path, "fields", "pressure", "c", "1", "0", "0", "0.1234.partial")
    with open(stray, "wb") as fh:             # what a kill inside zarr's own write leaves
        fh.write(b"half")
    again = VoxelStore.create_or_resume(path, make_spec())
    assert again.pending() == [1, 3] and not os.path.exists(stray)
    assert again.attrs == before                              # totals untouched
    assert again.frame_nbytes(1)["fields/pressure"] > 0       # frame 1's data did land
    with pytest.raises(IgavoxError, match="frame 1: not written yet"):
        again.read_frame(1)
    with pytest.raises(IgavoxError, match=r"frames 1, 3 are not written"):
        again.finalize()
    for i in again.pending():
        write(again, i)
    again.finalize()
    done = VoxelStore.open(path)
    assert done.complete
    for i in range(4):
        assert_frame(done, i)
    assert not [p for p in os.listdir(tmp_path) if p != "out.zarr"]


def test_interrupted_rewrite_of_a_done_frame_leaves_it_not_done(tmp_path, monkeypatch):
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    write(s, 0)
    real = VoxelStore._array

    def failing(self, name, *args, **kwargs):
        if name == "fields/strain":
            raise KeyboardInterrupt
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(VoxelStore, "_array", failing)
    with pytest.raises(KeyboardInterrupt):
        write(s, 0, seed=1)                  # labels and pressure overwritten, then stop
    monkeypatch.undo()
    s.close()
    s = VoxelStore.create_or_resume(path, make_spec())
    assert s.pending() == [0, 1, 2, 3]
    assert s.attrs["field_stats"]["pressure"]["frames"] == 0
    write(s, 0)
    assert_frame(s, 0)


def test_different_spec_names_the_difference(tmp_path):
    path = str(tmp_path / "out.zarr")
    write(VoxelStore.create_or_resume(path, make_spec()), 0)
    grid = VoxelGrid(origin=GRID.origin, spacing=GRID.spacing, shape=(24, 20, 16))
    cases = [({"grid": grid}, r"grid \(shape: stored \[12, 10, 8\], requested \[24, 20, 16\]\)"),
             ({"parameters": {"resolution": 24, "interp": "exact", "fields": ["p", "E"]}},
              r"parameters \(resolution: stored 12, requested 24\)"),
             ({"frame_indices": (0, 1, 2, 3)}, r"frames \(stored 0, 2, 4, 6, requested 0-3\)"),
             ({"input_checksum": "sha256:ffff"}, r"input \(checksum"),
             ({"fields": (FieldSpec(name="pressure", units="kPa", source_field="p",
                                    dtype="float16"),
                          make_spec().fields[1])}, r"fields \(pressure dtype: stored 'float32'"),
             ({"store_xi": False}, "xi setting")]
    for change, pattern in cases:
        with pytest.raises(IgavoxError) as info:
            VoxelStore.create_or_resume(path, make_spec(**change))
        msg = str(info.value)
        assert msg.startswith(f"{path}: exists with ") and msg.endswith(
            "; use a new path or --overwrite"), msg
        assert re.search(pattern, msg), msg
    assert VoxelStore.open(path).done_frames().tolist() == [True, False, False, False]
    fresh = VoxelStore.create_or_resume(path, make_spec(grid=grid), overwrite=True)
    assert fresh.spec.grid == grid and fresh.pending() == [0, 1, 2, 3]
    assert os.listdir(tmp_path) == ["out.zarr"]


def test_refuses_foreign_paths_and_bad_stores(tmp_path):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "keep.jpg").write_bytes(b"x")
    for overwrite in (False, True):
        with pytest.raises(IgavoxError, match=f"{other}: not a Zarr v3 group.*new path"):
            VoxelStore.create_or_resume(other, make_spec(), overwrite=overwrite)
    assert (other / "keep.jpg").exists()
    plain = str(tmp_path / "plain.zarr")
    zarr.open_group(plain, mode="w")
    with pytest.raises(IgavoxError, match=f"{plain}: a Zarr group but not an igavox"):
        VoxelStore.open(plain)
    with pytest.raises(IgavoxError, match=f"{tmp_path / 'none.zarr'}: no such voxel store"):
        VoxelStore.open(tmp_path / "none.zarr")
    newer = str(tmp_path / "newer.zarr")
    VoxelStore.create_or_resume(newer, make_spec())
    g = zarr.open_group(newer, mode="r+")
    g.update_attributes({"igavox": {**g.attrs["igavox"], "layout_version": 99}})
    with pytest.raises(IgavoxError, match=f"{newer}: store layout version 99"):
        VoxelStore.open(newer)
    broken = str(tmp_path / "broken.zarr")
    VoxelStore.create_or_resume(broken, make_spec())
    os.remove(os.path.join(broken, "fields", "strain", "zarr.json"))
    with pytest.raises(IgavoxError, match=f"{broken}: array 'fields/strain' is missing"):
        VoxelStore.open(broken)


def test_half_created_store_leaves_nothing(tmp_path, monkeypatch):
    path = str(tmp_path / "out.zarr")

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(store_layout, "_multiscale", boom)
    with pytest.raises(KeyboardInterrupt):
        VoxelStore.create_or_resume(path, make_spec())
    assert os.listdir(tmp_path) == []
    monkeypatch.undo()
    # a kill just before the rename leaves only the temporary skeleton
    code = ("import os, signal, sys, json\nfrom igavox.store import StoreSpec, VoxelStore\n"
            "os.rename = lambda *a: os.kill(os.getpid(), signal.SIGKILL)\n"
            "VoxelStore.create_or_resume(sys.argv[1], StoreSpec.from_dict(json.loads("
            "sys.argv[2])))\n")
    run = subprocess.run([sys.executable, "-c", code, path,
                          json.dumps(make_spec().to_dict())], capture_output=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr
    left = os.listdir(tmp_path)
    assert "out.zarr" not in left and len(left) == 1 and left[0].startswith("out.zarr.tmp-")
    s = VoxelStore.create_or_resume(path, make_spec())     # cleans the dead one's skeleton
    assert s.pending() == [0, 1, 2, 3] and os.listdir(tmp_path) == ["out.zarr"]


# ----------------------------------------------------------------- bad input
def test_bad_frames_give_clear_errors(tmp_path):
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    labels, fields, xi = make_frame(0)
    cases = [
        (dict(labels=labels[:-1]), "frame 0: labels are uint16"),
        (dict(labels=labels.astype(np.int64) + 70000), r"labels outside 0\.\.65535"),
        (dict(fields={"pressure": fields["pressure"]}), "got fields"),
        (dict(fields={**fields, "strain": fields["strain"] * 1e5}), "overflows float16"),
        (dict(fields={**fields, "pressure": np.full(labels.shape, np.inf)}), "contains inf"),
        (dict(fields={**fields, "pressure": fields["pressure"][0]}), "'pressure' is float64"),
        (dict(xi=None), "xi is none"),
        (dict(xi=xi[..., :2]), r"xi is float32 \(8, 10, 12, 2\)"),
        (dict(flags=None), "flags are none"),
        (dict(flags=make_flags(labels).astype(np.int64)), r"flags are int64 \(8, 10, 12\)"),
    ]
    for change, pattern in cases:
        args = dict(labels=labels, fields=fields, xi=xi, flags=make_flags(labels)) | change
        with pytest.raises(IgavoxError, match=pattern) as info:
            s.write_frame(0, args["labels"], args["fields"], xi=args["xi"], flags=args["flags"])
        assert str(info.value).startswith(f"{path}: frame 0: ")
    with pytest.raises(IgavoxError, match=f"{path}: frame 4 out of range"):
        s.write_frame(4, labels, fields, xi=xi, flags=make_flags(labels))
    assert s.pending() == [0, 1, 2, 3]
    nox = VoxelStore.create_or_resume(tmp_path / "b.zarr", make_spec(store_xi=False))
    with pytest.raises(IgavoxError, match="keeps no xi"):
        nox.write_frame(0, labels, fields, xi=xi)


# ---------------------------------------------------------------- add field
def test_add_field_later_and_resume_it(tmp_path):
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    new = FieldSpec(name="u_sum", units="1", source_field="xi", quantity="sum")
    with pytest.raises(IgavoxError, match="frames 0-3 are not voxelized yet"):
        s.add_field(new, lambda i, f: None)
    for i in range(4):
        write(s, i)
    calls = []

    def values(i, frame):
        calls.append(i)
        if i == 2 and len(calls) == 3:
            raise KeyboardInterrupt            # Ctrl-C during frame 2
        assert set(frame["fields"]) == set()
        return frame["xi"].sum(axis=-1)

    with pytest.raises(KeyboardInterrupt):
        s.add_field(new, values)
    s.close()
    s = VoxelStore.open(path, mode="r+")
    assert [f.name for f in s.fields] == ["pressure", "strain"]
    assert s.add_field(new, values)            # resumes at frame 2
    assert calls == [0, 1, 2, 2, 3]
    s.close()
    back = VoxelStore.open(path)
    assert [f.name for f in back.fields] == ["pressure", "strain", "u_sum"]
    for i in range(4):
        np.testing.assert_array_equal(back.read_frame(i, fields=["u_sum"])["fields"]["u_sum"],
                                      make_frame(i)[2].sum(axis=-1))
    st = back.field_stats["u_sum"]
    assert st["frames"] == 4 and st["min"] >= 0.0 and st["max"] <= 3.0
    with VoxelStore.open(path, mode="r+") as again:   # the same field again: nothing to do
        assert again.add_field(new, values) is False and calls == [0, 1, 2, 2, 3]
    other = FieldSpec(name="u_sum", units="mm", source_field="xi", quantity="sum")
    with pytest.raises(IgavoxError, match="'u_sum': exists with other settings "
                       r"\(units: stored '1', requested 'mm'\); use --overwrite"), \
            VoxelStore.open(path, mode="r+") as again:
        again.add_field(other, values)
    with pytest.raises(IgavoxError, match="voxelized with the store"), \
            VoxelStore.open(path, mode="r+") as again:
        again.add_field(FieldSpec(name="pressure"), values)
    VoxelStore.open(path, mode="r+").add_field(new, lambda i, f: np.zeros(GRID.array_shape),
                                               overwrite=True)
    assert VoxelStore.open(path).field_stats["u_sum"]["max"] == 0.0
    assert VoxelStore.create_or_resume(path, make_spec()).pending() == []   # voxelize rerun


# ------------------------------------------------------------------- size
def test_float16_smooth_field_under_one_byte_per_inside_voxel(tmp_path):
    n = 128
    c = (np.arange(n) + 0.5) / n * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    R = (0.12 * 3 / (4 * math.pi)) ** (1 / 3) * 2                  # 12 % of the box
    r = np.sqrt(x * x + y * y + z * z)
    inside = r < R
    assert abs(inside.mean() - 0.12) < 0.002
    grid = VoxelGrid(origin=(-1.0, -1.0, -1.0), spacing=2 / n, shape=(n, n, n))
    spec = StoreSpec(grid=grid, frame_indices=(0, 1), times=(0.0, 0.5),
                     fields=(FieldSpec(name="f16", dtype="float16"),
                             FieldSpec(name="f32", dtype="float32")))
    s = VoxelStore.create_or_resume(tmp_path / "ball.zarr", spec)
    for t in range(2):
        w = 1.0 + 0.3 * t
        f = (np.sin(math.pi * w * x / R) * np.sin(math.pi * y / R)
             * np.cos(math.pi * z / (2 * R)) + (r / R) ** 2)
        f = np.where(inside, f, np.nan)
        s.write_frame(t, inside.astype(np.uint16), {"f16": f, "f32": f})
        got = s.read_frame(t)["fields"]["f16"]
        np.testing.assert_array_equal(got, f.astype(np.float16))
        nbytes = s.frame_nbytes(t)
        per_voxel = nbytes["fields/f16"] / inside.sum()
        assert 0.01 < per_voxel <= 1.0, per_voxel
        assert nbytes["fields/f32"] > nbytes["fields/f16"]
        assert nbytes["labels/patches/0"] < 0.1 * inside.sum()


def test_rewriting_a_frame_as_empty_removes_its_chunks(tmp_path):
    """Empty frames store no chunk, also when they replace a non-empty one."""
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec(store_xi=False))
    labels, fields, _ = make_frame(0)
    s.write_frame(0, labels, fields)
    assert s.frame_nbytes(0)["labels/patches/0"] > 0 and s.frame_nbytes(0)["fields/strain"] > 0
    shape = GRID.array_shape
    s.write_frame(0, np.zeros(shape, np.uint16),
                  {"pressure": np.full(shape, np.nan), "strain": np.full(shape, np.nan)})
    nb = s.frame_nbytes(0)
    assert nb["labels/patches/0"] == 0 and nb["fields/strain"] == 0 and nb["fields/pressure"] == 0
    back = VoxelStore.open(path).read_frame(0)
    assert not back["labels"].any() and np.isnan(back["fields"]["pressure"]).all()


def test_ome_ngff_models_validate_the_store(tmp_path):
    """An independent OME-Zarr 0.5 validator (ome-zarr-models) reads image, labels, label image."""
    import zarr
    from ome_zarr_models import open_ome_zarr
    from ome_zarr_models.v05.image import Image
    from ome_zarr_models.v05.image_label import ImageLabel
    from ome_zarr_models.v05.labels import Labels
    path = str(tmp_path / "out.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    for i in range(4):
        write(s, i)
    assert isinstance(open_ome_zarr(path, version="0.5"), Image)
    assert isinstance(open_ome_zarr(zarr.open_group(f"{path}/labels", mode="r"), version="0.5"),
                      Labels)
    label = open_ome_zarr(zarr.open_group(f"{path}/labels/patches", mode="r"), version="0.5")
    assert isinstance(label, ImageLabel)
    # a broken multiscale (a missing scale of the 4 axes) is refused by the validator
    meta = zjson(path)
    meta["attributes"]["ome"]["multiscales"][0]["datasets"][0][
        "coordinateTransformations"][0]["scale"] = [1.0, 1.0, 1.0]
    with open(os.path.join(path, "zarr.json"), "w") as fh:
        json.dump(meta, fh)
    with pytest.raises(Exception):
        open_ome_zarr(path, version="0.5")


# ------------------------------------------------------- layout 1 and the lock
def test_layout_1_store_still_opens_resumes_and_checks(tmp_path, monkeypatch):
    """A store as written before checksums (no crc32c, no chunk keys, layout 1)."""
    from zarr.codecs import BloscCodec
    from igavox.store.integrity import verify
    from igavox.store import create as store_create
    real = store_layout.codec_args

    def old_codecs(shape, dtype, *layout):
        args = real(shape, dtype, *layout)
        args["compressors"] = [c for c in args["compressors"] if isinstance(c, BloscCodec)]
        return args

    monkeypatch.setattr(store_create, "codec_args", old_codecs)
    path = str(tmp_path / "old.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    write(s, 0)
    write(s, 1)
    meta = s.attrs
    meta["layout_version"] = 1
    meta.pop("spec_digests")           # nor digests of the spec and the chunks
    for r in meta["frames"]:
        if r:
            for key in ("chunks", "digests", "spec_digest"):
                r.pop(key)
    s._group.update_attributes({"igavox": meta})
    s.close()
    monkeypatch.undo()
    assert [c["name"] for c in zjson(path, "fields", "pressure")["codecs"]] == ["bytes", "blosc"]
    s = VoxelStore.create_or_resume(path, make_spec())      # resumes
    assert s.layout_version == 1 and s.pending() == [2, 3]
    write(s, 2)
    write(s, 3)
    s.finalize()
    s.close()
    for i in range(4):
        assert_frame(VoxelStore.open(path), i)
    assert verify(VoxelStore.open(path)) == []
    # without checksums, a lost chunk still shows: its values disagree with the record
    os.remove(os.path.join(path, "fields", "pressure", "c", "1", "0", "0", "0"))
    (p,) = verify(VoxelStore.open(path))
    assert (p.frame, p.array) == (1, "fields/pressure") and "values inside" in p.what


def test_writer_lock_is_exclusive_and_released(tmp_path):
    path = str(tmp_path / "l.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    with pytest.raises(IgavoxError, match=rf"is being written by pid {os.getpid()}"):
        VoxelStore.open(path, mode="r+")
    with pytest.raises(IgavoxError, match="being written by pid"):
        VoxelStore.create_or_resume(path, make_spec())
    assert VoxelStore.open(path).pending() == [0, 1, 2, 3]  # readers take no lock
    with pytest.raises(IgavoxError, match=r"waited 0.2 s"):
        VoxelStore.open(path, mode="r+", wait=0.2)
    s.close()
    with VoxelStore.open(path, mode="r+") as again:
        write(again, 0)
    # a foreign directory gets no lock file
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("x")
    with pytest.raises(IgavoxError):
        VoxelStore.open(str(foreign), mode="r+")
    assert os.listdir(foreign) == ["notes.txt"]
