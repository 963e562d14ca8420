"""The multiscale pyramid and the brick shards of a store.

Truth: slow NumPy references written here (a Python loop over the 2x2x2
blocks with ``collections.Counter`` for the labels, ``np.nanmean`` for the
fields), the OME-NGFF validator ``ome-zarr-models``, plain zarr reads, and a
store written without shards.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import zarr

from igavox.errors import IgavoxError
from igavox.grid import VoxelGrid
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.store.pyramid import (auto_levels, downsample_labels, downsample_labels_reference,
                                  downsample_mean, downsample_mean_reference, level_path,
                                  level_shape)
from igavox.store.verify import check_store

GRID = VoxelGrid(origin=(-1.0, 0.5, 2.0), spacing=0.25, shape=(21, 14, 9))   # X, Y, Z: odd


def loop_labels(a: np.ndarray) -> np.ndarray:
    """The labels rule, one block at a time."""
    out = np.zeros(level_shape(a.shape, 1), a.dtype)
    for k, j, i in np.ndindex(*out.shape):
        block = a[2 * k:2 * k + 2, 2 * j:2 * j + 2, 2 * i:2 * i + 2].ravel()
        c = collections.Counter(int(v) for v in block if v != 0)
        if c:
            top = max(c.values())
            out[k, j, i] = min(v for v, n in c.items() if n == top)
    return out


def loop_mean(a: np.ndarray) -> np.ndarray:
    out = np.full(level_shape(a.shape, 1), np.nan, np.float64)
    for k, j, i in np.ndindex(*out.shape):
        block = a[2 * k:2 * k + 2, 2 * j:2 * j + 2, 2 * i:2 * i + 2].astype(np.float64)
        if (~np.isnan(block)).any():
            out[k, j, i] = np.nanmean(block)
    return out.astype(a.dtype)


@pytest.mark.parametrize("shape", [(4, 6, 8), (5, 7, 3), (1, 1, 1), (1, 3, 2), (9, 4, 11)])
def test_labels_rule_against_the_loop(shape):
    rng = np.random.default_rng(sum(shape))
    for dtype in (np.uint16, np.uint32):
        for p0 in (0.0, 0.5, 0.9):          # how much of the grid is outside
            lab = rng.integers(1, 4, shape).astype(dtype)
            lab[rng.random(shape) < p0] = 0
            want = loop_labels(lab)
            np.testing.assert_array_equal(downsample_labels(lab), want)
            np.testing.assert_array_equal(downsample_labels_reference(lab), want)
            assert downsample_labels(lab).dtype == dtype


def test_labels_rule_cases():
    b = np.zeros((2, 2, 2), np.uint16)
    assert downsample_labels(b)[0, 0, 0] == 0                   # all outside
    b[1, 1, 1] = 7
    assert downsample_labels(b)[0, 0, 0] == 7                   # one inside is enough
    b.ravel()[:4] = [5, 5, 3, 3]
    assert downsample_labels(b)[0, 0, 0] == 3                   # a tie: the smallest
    b.ravel()[:4] = [5, 5, 5, 3]
    assert downsample_labels(b)[0, 0, 0] == 5                   # the most frequent


@pytest.mark.parametrize("shape", [(4, 6, 8), (5, 7, 3), (1, 1, 1), (3, 1, 2), (9, 4, 11)])
def test_nan_aware_mean_against_the_loop(shape):
    rng = np.random.default_rng(7 + sum(shape))
    for dtype in (np.float32, np.float16):
        v = rng.normal(3.0, 2.0, shape).astype(dtype)
        v[rng.random(shape) < 0.45] = np.nan
        want = loop_mean(v)
        np.testing.assert_array_equal(downsample_mean(v), want)
        np.testing.assert_array_equal(downsample_mean_reference(v), want)
        assert downsample_mean(v).dtype == dtype
    assert np.isnan(downsample_mean(np.full((2, 2, 2), np.nan, np.float32))).all()


def test_automatic_levels():
    assert auto_levels((64, 10, 3)) == 1
    assert auto_levels((65, 10, 3)) == 2                  # 33 on the longest side
    assert auto_levels((256, 256, 256)) == 3              # 256 -> 128 -> 64
    assert auto_levels((30, 1024, 500)) == 5              # ... 64
    for n in (65, 100, 129, 1000, 1024, 1025):
        top = level_shape((n,), auto_levels((n,)) - 1)[0]
        assert 33 <= top <= 64
    spec = make_spec(levels=None)
    assert spec.levels == 1                               # the small grid: 21 on its longest
    with pytest.raises(IgavoxError, match="levels"):
        make_spec(levels=0)
    with pytest.raises(IgavoxError, match="single voxel"):
        make_spec(levels=7)


# ------------------------------------------------------------------ stores
def make_spec(**kw) -> StoreSpec:
    base = dict(grid=GRID, frame_indices=(0, 1, 2), times=(0.0, 0.5, 1.0),
                fields=(FieldSpec(name="p", units="kPa"),
                        FieldSpec(name="q", units="1", dtype="float16")),
                store_xi=True, length_unit="mm", time_unit="s", levels=3)
    base.update(kw)
    return StoreSpec(**base)


def make_frame(i: int):
    Z, Y, X = GRID.array_shape
    z, y, x = np.meshgrid(np.arange(Z), np.arange(Y), np.arange(X), indexing="ij")
    lab = np.zeros((Z, Y, X), np.uint16)
    ball = (x - 10 - i) ** 2 + (y - 7) ** 2 + (z - 4) ** 2 < 30
    lab[ball] = 1 + (x[ball] > 10)
    lab[2, 1:13, 3] = 3                                   # a one-voxel wall
    inside = lab > 0
    p = np.where(inside, 100.0 + i + np.sin(x + 0.3 * y) * z, np.nan).astype(np.float32)
    q = np.where(inside, 0.5 * x - y + 0.1 * i, np.nan).astype(np.float32)
    xi = np.where(inside[..., None], np.float32(0.5), np.float32(np.nan)) * np.ones(3, np.float32)
    return lab, {"p": p, "q": q}, xi, np.zeros((Z, Y, X), np.uint8)


def write(store, i):
    lab, fields, xi, flags = make_frame(i)
    store.write_frame(i, lab, fields, xi=xi, flags=flags)


def build(path, **kw):
    with VoxelStore.create_or_resume(path, make_spec(**kw)) as s:
        for i in s.pending():
            write(s, i)
        s.finalize()
    return path


def test_levels_are_written_with_each_frame(tmp_path):
    path = build(str(tmp_path / "s.zarr"))
    root = zarr.open_group(path, mode="r")                 # plain zarr
    for i in range(3):
        lab, fields, _, _ = make_frame(i)
        cur = {"labels/patches/0": lab, "fields/p": fields["p"],
               "fields/q": fields["q"].astype(np.float16)}
        for lev in range(3):
            for base, a in cur.items():
                got = root[level_path(base, lev)][i]
                assert got.shape == level_shape(GRID.array_shape, lev)
                np.testing.assert_array_equal(got, a)
            # the next level from this one, by the loops (each level from the stored one)
            cur = {b: loop_labels(a) if b.startswith("labels") else loop_mean(a)
                   for b, a in cur.items()}
        # coarse voxels are labelled exactly where the fields have a value
        c_lab = root["labels/patches/2"][i]
        assert np.array_equal(c_lab > 0, ~np.isnan(root["levels/2/fields/p"][i]))
    rec = VoxelStore.open(path).attrs["frames"][1]
    assert set(rec["chunks"]) >= {"labels/patches/2", "levels/1/fields/q"}
    assert set(rec["digests"]["levels/2/fields/p"]) == {"c/1/0/0/0"}
    assert check_store(path, deep=True).problems == []


def test_ome_metadata_lists_every_level(tmp_path):
    from ome_zarr_models.v05.image import Image
    from ome_zarr_models.v05.image_label import ImageLabel
    path = build(str(tmp_path / "o.zarr"))
    Image.from_zarr(zarr.open_group(path, mode="r"))        # validates
    ImageLabel.from_zarr(zarr.open_group(f"{path}/labels/patches", mode="r"))
    root = zarr.open_group(path, mode="r")
    h, (x0, y0, z0) = GRID.spacing, GRID.origin
    for group, paths in ((root, ["fields/p", "levels/1/fields/p", "levels/2/fields/p"]),
                         (root["labels/patches"], ["0", "1", "2"])):
        ds = group.attrs["ome"]["multiscales"][0]["datasets"]
        assert [d["path"] for d in ds] == paths
        for lev, d in enumerate(ds):
            scale, trans = (t[k] for t, k in zip(d["coordinateTransformations"],
                                                  ("scale", "translation")))
            assert scale == pytest.approx([0.5] + [h * 2 ** lev] * 3)
            # translation_l = origin + h/2 + (2**l - 1) h/2: the coarse voxel's centre
            assert trans == pytest.approx([0.0] + [o + h / 2 + (2 ** lev - 1) * h / 2
                                                   for o in (z0, y0, x0)])
    # a broken level (a scale of 3 values for 4 axes) is refused by the validator
    meta = json.load(open(os.path.join(path, "zarr.json")))
    meta["attributes"]["ome"]["multiscales"][0]["datasets"][1][
        "coordinateTransformations"][0]["scale"] = [1.0, 1.0, 1.0]
    json.dump(meta, open(os.path.join(path, "zarr.json"), "w"))
    with pytest.raises(Exception):
        Image.from_zarr(zarr.open_group(path, mode="r"))


def test_a_store_without_a_pyramid(tmp_path):
    path = build(str(tmp_path / "one.zarr"), levels=1)
    assert not os.path.exists(os.path.join(path, "levels"))
    assert not os.path.exists(os.path.join(path, "labels", "patches", "1"))
    ds = zarr.open_group(path, mode="r").attrs["ome"]["multiscales"][0]["datasets"]
    assert [d["path"] for d in ds] == ["fields/p"]
    # a spec written before the levels were recorded reads as one level, old chunking
    d = make_spec().to_dict()
    for k in ("levels", "shards", "chunks"):
        d.pop(k)
    old = StoreSpec.from_dict(d)
    assert (old.levels, old.shards) == (1, "legacy") and "levels" not in old.to_dict()


def test_check_names_a_corrupted_level_chunk(tmp_path):
    path = build(str(tmp_path / "c.zarr"))
    f = os.path.join(path, "levels", "1", "fields", "p", "c", "1", "0", "0", "0")
    data = bytearray(open(f, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(f, "wb").write(bytes(data))
    rep = check_store(path)
    assert [(p.frame, p.array) for p in rep.problems] == [(1, "levels/1/fields/p")]
    with pytest.raises(IgavoxError, match="levels/1/fields/p', frame 1"):
        VoxelStore.open(path)._read("levels/1/fields/p", 1)
    # a sound level-2 chunk of frame 0 copied over frame 2's is named as such
    g = os.path.join(path, "labels", "patches", "2", "c")
    open(os.path.join(g, "2", "0", "0", "0"), "wb").write(
        open(os.path.join(g, "0", "0", "0", "0"), "rb").read())
    what = {p.array: p.what for p in check_store(path).problems}
    assert "frame 0 wrote" in what["labels/patches/2"]
    rep = check_store(path, repair=True)
    assert rep.repaired["frames"] == [1, 2]
    with VoxelStore.open(path, mode="r+") as s:           # the same writer again
        for i in s.pending():
            write(s, i)
    assert check_store(path, deep=True).problems == []


def test_deep_check_recomputes_the_levels(tmp_path):
    path = build(str(tmp_path / "d.zarr"))
    # a level rewritten with other values and its record made to match: only the
    # recomputation from the level above catches it
    with VoxelStore.open(path, mode="r+") as s:
        a = s._array("levels/2/fields/p")
        a[0] = a[0] + 1.0
        from igavox.store.digests import array_dir, chunk_digests
        rec = s._meta["frames"][0]
        rec["digests"]["levels/2/fields/p"] = chunk_digests(
            array_dir(path, "levels/2/fields/p"), rec["chunks"]["levels/2/fields/p"])
        s._save()
    assert check_store(path).problems == []
    bad = check_store(path, deep=True).problems
    assert [(p.frame, p.array) for p in bad] == [(0, "levels/2/fields/p")]
    assert "not level 1 downsampled" in bad[0].what


_CHILD = textwrap.dedent(r"""
    import os, signal, sys
    sys.path.insert(0, sys.argv[2])
    import test_pyramid as t
    from igavox.store import VoxelStore
    s = VoxelStore.create_or_resume(sys.argv[1], t.make_spec())
    t.write(s, 0)
    lab, fields, xi, flags = t.make_frame(1)
    s.write_frame_chunks(1, lab, fields, xi=xi, flags=flags)   # chunks, no commit
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_resume_after_a_kill_between_frames(tmp_path):
    path = str(tmp_path / "r.zarr")
    p = subprocess.run([sys.executable, "-c", _CHILD, path, os.path.dirname(__file__)],
                       capture_output=True, text=True)
    assert p.returncode == -signal.SIGKILL, p.stderr
    s = VoxelStore.create_or_resume(path, make_spec())
    assert s.pending() == [1, 2]
    assert check_store(path).problems == []     # the uncommitted chunks belong to no frame
    for i in s.pending():
        write(s, i)
    s.close()
    ref = build(str(tmp_path / "ref.zarr"))
    a, b = zarr.open_group(path, mode="r"), zarr.open_group(ref, mode="r")
    for name in VoxelStore.open(path)._paths():
        np.testing.assert_array_equal(a[name][:], b[name][:])
    assert check_store(path, deep=True).problems == []


def test_fields_add_writes_the_levels(tmp_path):
    path = build(str(tmp_path / "f.zarr"))
    with VoxelStore.open(path, mode="r+") as s:
        s.add_field(FieldSpec(name="u", dtype="float16"),
                    lambda i, fr: np.where(fr["labels"] > 0, fr["xi"][..., 0] + i, np.nan))
    root = zarr.open_group(path, mode="r")
    for i in range(3):
        cur = root["fields/u"][i]
        for lev in (1, 2):
            cur = loop_mean(cur)
            np.testing.assert_array_equal(root[f"levels/{lev}/fields/u"][i], cur)
    assert "levels/2/fields/u" in VoxelStore.open(path).attrs["frames"][2]["chunks"]
    assert check_store(path, deep=True).problems == []


def test_sharded_equals_unsharded(tmp_path):
    plain = build(str(tmp_path / "plain.zarr"), shards="none")
    sharded = build(str(tmp_path / "sharded.zarr"), shards="frame", chunks=8)
    meta = json.load(open(os.path.join(sharded, "fields", "p", "zarr.json")))
    Z, Y, X = GRID.array_shape                                   # (9, 14, 21)
    assert meta["chunk_grid"]["configuration"]["chunk_shape"] == [1, 16, 16, 24]
    shard = meta["codecs"][0]
    assert shard["name"] == "sharding_indexed"
    assert shard["configuration"]["chunk_shape"] == [1, 8, 8, 8]
    xi = json.load(open(os.path.join(sharded, "xi", "zarr.json")))
    assert xi["codecs"][0]["configuration"]["chunk_shape"] == [1, 8, 8, 8, 3]
    a, b = zarr.open_group(plain, mode="r"), zarr.open_group(sharded, mode="r")
    names = VoxelStore.open(plain)._paths()
    assert names == VoxelStore.open(sharded)._paths()
    for name in names:
        np.testing.assert_array_equal(a[name][:], b[name][:])
    s = VoxelStore.open(sharded)
    for i in range(3):                                           # one shard file per frame
        assert all(len(s.chunk_keys(n, i)) == 1 for n in names if n != "flags")  # (all 0)
        assert s.read_frame(i)["fields"]["q"].dtype == np.float16
    assert check_store(sharded, deep=True).problems == []
    f = os.path.join(sharded, "fields", "q", "c", "2", "0", "0", "0")
    data = bytearray(open(f, "rb").read())
    data[100] ^= 0x01
    open(f, "wb").write(bytes(data))
    assert [(p.frame, p.array) for p in check_store(sharded).problems] == [(2, "fields/q")]


def test_automatic_sharding_by_size(tmp_path, monkeypatch):
    from igavox.store import layout
    assert "shards" not in layout.codec_args((3, 64, 64, 64), "float32", "auto")
    big = layout.codec_args((3, 300, 300, 300), "float32", "auto", 128)  # 103 MiB a frame
    assert big["shards"] == (1, 384, 384, 384) and big["chunks"] == (1, 128, 128, 128)
    assert "shards" not in layout.codec_args((3, 300, 300, 300), "float32", "none")
    huge = layout.codec_args((2, 1024, 1024, 1024), "float32", "none", 128)   # 4 GiB
    assert huge["chunks"] == (1, 128, 128, 128)


def test_voxelize_levels_option(tmp_path):
    from igavox.cli import main
    out = str(tmp_path / "v.zarr")
    assert main(["voxelize", "demo:cube", "-r", "20", "--frames", "0:1", "--quiet",
                 "--levels", "2", "--shards", "frame", "--chunks", "8", "-o", out]) == 0
    s = VoxelStore.open(out)
    assert (s.spec.levels, s.spec.shards, s.spec.chunks) == (2, "frame", 8)
    assert "labels/patches/1" in s._paths()
    assert check_store(out, deep=True).problems == []
    assert main(["voxelize", "demo:cube", "-r", "20", "--quiet", "--levels", "0",
                 "-o", str(tmp_path / "w.zarr")]) != 0


def test_repair_rebuilds_a_lost_level_array_json(tmp_path):
    path = build(str(tmp_path / "j.zarr"))
    f = os.path.join(path, "levels", "1", "fields", "q", "zarr.json")
    original = open(f, "rb").read()
    os.remove(f)
    (p,) = check_store(path).problems
    assert p.key == "levels/1/fields/q/zarr.json" and "missing" in p.what
    rep = check_store(path, repair=True)
    assert rep.problems and open(f, "rb").read() == original
    assert check_store(path, deep=True).problems == []
