"""Frames in slabs of whole rays: the same store as whole frames, bit for bit.

A slabbed run (``slab_rows``) against an unslabbed one of the same model and
layout: every array of every level, the chunk files as stored and the frame
records; the store's slab writer against its whole-frame write on synthetic
frames (empty arrays, float16, odd sizes); a kill -9 between two slabs of a
frame; and how the slabs are planned from the memory budget.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from igavox.demos import build
from igavox.errors import IgavoxError
from igavox.grid import VoxelGrid
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.store.slabs import SlabWriter, slab_unit
from igavox.voxelize.jobs.run import run_voxelize
from igavox.voxelize.options import VoxelizeOptions

from _cli import igavox_command as _cmd
from _stores import store_arrays

RES = 48


@pytest.fixture(scope="module")
def heart():
    return build("heart")


def _files(path) -> dict[str, str]:
    """Chunk file -> sha256 of its bytes, for every chunk file of a store."""
    out = {}
    for root, _, files in os.walk(path):
        for f in files:
            rel = os.path.relpath(os.path.join(root, f), path).replace(os.sep, "/")
            if "/c/" in "/" + rel:
                with open(os.path.join(root, f), "rb") as fh:
                    out[rel] = hashlib.sha256(fh.read()).hexdigest()
    return out


def assert_same_bytes(a, b) -> None:
    """Every array of every level equal byte for byte (NaNs included), every chunk file
    the same bytes, the frame records the same but for their timings."""
    xa, ma = store_arrays(a)
    xb, mb = store_arrays(b)
    assert sorted(xa) == sorted(xb)
    for name in xa:
        assert xa[name].dtype == xb[name].dtype and xa[name].shape == xb[name].shape, name
        assert xa[name].tobytes() == xb[name].tobytes(), name
    assert _files(a) == _files(b)
    ra = [{k: v for k, v in r.items() if k != "timings"} for r in ma["frames"]]
    rb = [{k: v for k, v in r.items() if k != "timings"} for r in mb["frames"]]
    assert ra == rb
    assert ma["field_stats"] == mb["field_stats"]


LAYOUTS = {
    # sharded bricks of 8: slabs of whole chunks, computed in thinner ones, with xi; the
    # writes beside the compute (the memory allows two slabs)
    "sharded": (dict(shards="frame", chunks=8, levels=3), True, "float32", 3, "z", None),
    # one chunk a frame: slabs of the pyramid's 4 rows, chunks rewritten in part; batch
    # mode with 1 MB of --memory-limit: one slab at a time
    "one-chunk": (dict(shards="auto", chunks=128, levels=3), False, "float16", 4, "z", 1e6),
    # rays along x: slabs cut the array's first axis (z)
    "rays-along-x": (dict(shards="frame", chunks=16, levels=2), False, "float32", 5, "x",
                     1e6),
}


@pytest.mark.parametrize("case", sorted(LAYOUTS))
def test_slabbed_run_is_bit_identical_to_whole_frames(tmp_path, heart, case):
    from igavox.voxelize.slabs import slab_axis
    layout, xi, dtype, rows, ray_axis, limit = LAYOUTS[case]
    opt = VoxelizeOptions(resolution=RES, store_xi=xi, ray_axis=ray_axis)
    mode = dict(mode="sequential") if limit is None else dict(mode="batch",
                                                              memory_limit=limit)
    paths = {}
    for name, slab in (("whole", 0), ("slabs", rows)):
        paths[name] = str(tmp_path / f"{name}.zarr")
        r = run_voxelize(heart, paths[name], options=opt, frames=[0, 3], dtype=dtype,
                         store_layout=layout, slab_rows=slab, **mode)
        assert r.frames_written == 2
        assert (r.memory["slab_rows"] is None) == (slab == 0)
        if slab:
            assert r.memory["slab_overlap"] == (limit is None) == r.overlapped
    g = VoxelStore.open(paths["whole"]).spec.grid
    n = g.array_shape[slab_axis(g)]
    assert slab_axis(g) == (1 if ray_axis == "z" else 0)
    written, computed = run_voxelize(heart, str(tmp_path / "again.zarr"), options=opt,
                                     frames=[0], dtype=dtype, store_layout=layout,
                                     slab_rows=rows).memory["slab_rows"]
    assert written < n and computed <= written      # more than one slab, really
    assert_same_bytes(paths["whole"], paths["slabs"])
    with VoxelStore.open(paths["slabs"]) as s:
        assert s.complete and s.frame_identity(1) == VoxelStore.open(
            paths["whole"]).frame_identity(1)


def _overlapping_cubes():
    """Three trilinear boxes that overlap pairwise (two frames), three times as long
    along y as across: the slabs cut the grid's longest axis."""
    import igavox
    k = np.array([0, 0, 1, 1.0])
    g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 2)], indexing="ij"), -1) * [1, 3, 1]
    cps = [np.stack([g, 1.1 * g]), np.stack([g + 0.4, 1.1 * g + 0.5]),
           np.stack([0.8 * g + [0.1, 0.7, 0.1], 0.8 * g + [0.1, 0.8, 0.2]])]
    return igavox.from_arrays(
        patches=[{"degrees": (1, 1, 1), "knots": (k, k, k)}] * 3, control_points=cps,
        fields={"t": {"values": [c[..., 0] for c in cps], "kind": "scalar"}})


def test_overlapping_patches_are_counted_across_slabs_as_in_one_frame(tmp_path):
    m = _overlapping_cubes()
    opt = VoxelizeOptions(resolution=24)
    layout = dict(shards="frame", chunks=8, levels=2)
    a, b = str(tmp_path / "whole.zarr"), str(tmp_path / "slabs.zarr")
    run_voxelize(m, a, options=opt, frames=[0, 1], store_layout=layout, slab_rows=0)
    r = run_voxelize(m, b, options=opt, frames=[0, 1], store_layout=layout, slab_rows=3)
    assert r.memory["slab_rows"] == [8, 3]
    g = r.grid["shape"]
    assert g[1] >= 2 * max(g[0], g[2])
    assert_same_bytes(a, b)
    pairs = VoxelStore.open(b).attrs["frames"][0]["frame"]["overlapping_patches"]
    assert len(pairs) == 3 and all(n > 0 for _, _, n in pairs)   # every pair, summed


def test_slabs_across_the_longest_axis_are_bit_identical(tmp_path):
    """The twisted bar, long along z, rays along x: the slabs cut the grid's longest side
    and the bar's curved patch (two frames of its twist)."""
    m = build("twisted_bar")
    opt = VoxelizeOptions(resolution=32, ray_axis="x")
    layout = dict(shards="frame", chunks=8, levels=2)
    a, b = str(tmp_path / "whole.zarr"), str(tmp_path / "slabs.zarr")
    run_voxelize(m, a, options=opt, frames=[0, 5], store_layout=layout, slab_rows=0)
    r = run_voxelize(m, b, options=opt, frames=[0, 5], store_layout=layout, slab_rows=3)
    g = r.grid["shape"]
    assert g[2] > max(g[0], g[1]) and r.memory["slab_rows"] == [8, 3]
    assert_same_bytes(a, b)


def test_a_slab_takes_the_whole_grid_ray_origins_not_a_shifted_grid_s():
    from igavox.voxelize.slabs import _SlabGrid
    g = VoxelGrid(origin=(0.1, -0.7, 0.3), spacing=0.1, shape=(7, 40, 5))
    full = g.ray_origins()
    for r0 in (8, 16, 24):
        rows = full[r0 * 7:(r0 + 8) * 7]
        sg = _SlabGrid(g, r0, r0 + 8, full)
        assert sg.ray_origins().tobytes() == rows.tobytes()
        # a grid of the slab's own, origin shifted by r0 voxels, rounds otherwise
        assert (sg.sub.ray_origins() != rows).any()
        assert sg.n_rays == 8 * 7 and sg.array_shape == (5, 8, 7)


# ------------------------------------------------------------ the store's slab writer
GRID = VoxelGrid(origin=(-1.0, 2.0, 0.5), spacing=0.25, shape=(11, 21, 13))   # (X, Y, Z)


def _spec(**kw):
    base = dict(grid=GRID, frame_indices=(0, 1, 2), times=(0.0, 0.1, 0.2),
                fields=(FieldSpec(name="p", units="kPa", source_field="p"),
                        FieldSpec(name="e", units="1", dtype="float16", source_field="e"),
                        FieldSpec(name="none", units="1", source_field="n")),
                labels_dtype="uint16", store_xi=True, store_flags=True,
                parameters={}, input_checksum="sha256:0", levels=3, shards="frame",
                chunks=8)
    base.update(kw)
    return StoreSpec(**base)


def _frame(i, shape):
    rng = np.random.default_rng(i)
    labels = rng.integers(0, 5, shape).astype(np.uint16)
    labels[:, :3] = 0
    if i == 2:
        labels[:] = 0                     # a frame with nothing inside
    inside = labels > 0
    fields = {"p": np.where(inside, rng.normal(10, 3, shape), np.nan).astype(np.float32),
              "e": np.where(inside, rng.random(shape), np.nan).astype(np.float32),
              "none": np.full(shape, np.nan, np.float32)}       # a field with no value
    xi = np.where(inside[..., None], rng.random(shape + (3,)), np.nan).astype(np.float32)
    flags = np.where(inside & (rng.random(shape) < 0.1), 4, 0).astype(np.uint8)
    return labels, fields, xi, flags


def test_slab_writer_stores_what_the_whole_frame_write_stores(tmp_path):
    spec = _spec()
    unit, aligned = slab_unit(spec, 1)
    assert (unit, aligned) == (8, True)            # lcm(chunks 8, 2**(3 - 1))
    shape = GRID.array_shape
    a = VoxelStore.create_or_resume(str(tmp_path / "a.zarr"), spec)
    b = VoxelStore.create_or_resume(str(tmp_path / "b.zarr"), spec)
    for i in range(3):
        labels, fields, xi, flags = _frame(i, shape)
        a.write_frame(i, labels, fields, xi=xi, flags=flags, stats={"n": i})
        w = SlabWriter(b, i, 1)
        for r0, r1 in ((0, 8), (8, 16), (16, 21)):
            w.write(r0, r1, labels[:, r0:r1], {n: v[:, r0:r1] for n, v in fields.items()},
                    xi=xi[:, r0:r1], flags=flags[:, r0:r1])
        w.commit(stats={"n": i})
    a.close()
    b.close()
    assert_same_bytes(str(tmp_path / "a.zarr"), str(tmp_path / "b.zarr"))
    # the empty field and the empty frame store no chunk, as the whole write
    assert not any("/none/" in k for k in _files(str(tmp_path / "b.zarr")))
    assert not any("/c/2/" in k for k in _files(str(tmp_path / "b.zarr")))


def test_slab_writer_refuses_slabs_out_of_order_and_commits_only_when_whole(tmp_path):
    spec = _spec()
    s = VoxelStore.create_or_resume(str(tmp_path / "s.zarr"), spec)
    labels, fields, xi, flags = _frame(0, GRID.array_shape)

    def part(r0, r1):
        return (labels[:, r0:r1], {n: v[:, r0:r1] for n, v in fields.items()})
    w = SlabWriter(s, 0, 1)
    with pytest.raises(IgavoxError, match="out of order or not multiples of 4"):
        w.write(0, 6, *part(0, 6), xi=xi[:, :6], flags=flags[:, :6])
    w.write(0, 8, *part(0, 8), xi=xi[:, :8], flags=flags[:, :8])
    with pytest.raises(IgavoxError, match="out of order"):
        w.write(16, 21, *part(16, 21), xi=xi[:, 16:], flags=flags[:, 16:])
    with pytest.raises(IgavoxError, match="only rows 0:8 of 21"):
        w.commit()
    assert s.pending() == [0, 1, 2]


# ------------------------------------------------------------ kill -9 between slabs
_STALL_SECOND_SLAB = """
import os, sys
import zarr.storage._local as local
from igavox.cli import main
real = local._put
seen = []
def put(path, value, exclusive=False):
    p = str(path).replace(os.sep, "/")
    if "labels/patches/0/c/1/" in p:           # frame 1's level-0 labels shard
        seen.append(p)
        if len(seen) == 2:                     # its second slab: the first is on disk
            open(sys.argv[1], "w").close()
            import time; time.sleep(120)       # killed here
    return real(path, value, exclusive)
local._put = put
sys.exit(main(sys.argv[2:]))
"""
KILL_ARGS = ["demo:heart", "-r", "40", "--frames", "0:3", "--quiet", "--shards", "frame",
             "--chunks", "8", "--levels", "2"]


def test_kill9_between_two_slabs_leaves_the_frame_undone_and_resumes(tmp_path):
    ref = str(tmp_path / "ref.zarr")
    r = subprocess.run(_cmd("voxelize", *KILL_ARGS, "-o", ref, "--slab-rows", "0"),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out, marker = str(tmp_path / "k.zarr"), str(tmp_path / "stalled")
    p = subprocess.Popen([sys.executable, "-c", _STALL_SECOND_SLAB, marker, "voxelize",
                          *KILL_ARGS, "-o", out, "--slab-rows", "8"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.time() + 300
    while not os.path.exists(marker) and p.poll() is None and time.time() < t_end:
        time.sleep(0.02)
    assert os.path.exists(marker), p.communicate()[1]
    p.kill()
    p.communicate(timeout=60)
    with VoxelStore.open(out) as s:
        assert list(np.flatnonzero(s.done_frames())) == [0]   # frame 1 had one slab
    chk = subprocess.run(_cmd("check", out), capture_output=True, text=True, timeout=300)
    assert chk.returncode == 0, chk.stdout + chk.stderr
    r = subprocess.run(_cmd("voxelize", *KILL_ARGS, "-o", out, "--slab-rows", "8"),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert_same_bytes(ref, out)
    chk = subprocess.run(_cmd("check", out), capture_output=True, text=True, timeout=300)
    assert chk.returncode == 0, chk.stdout + chk.stderr


# ------------------------------------------------------------ no compile mid-run
_SLAB_PATHS = """
import json, sys, tempfile
from igavox.cli import main
from igavox.warmup import signatures
tmp = tempfile.mkdtemp()
for i, (model, extra) in enumerate([
        ("demo:heart", ["--store-xi", "--dtype", "float16", "--shards", "frame",
                        "--chunks", "8", "--levels", "2"]),
        ("demo:twisted_bar", ["--ray-axis", "x"]),
        ("demo:cube", ["--field", "height", "--levels", "3"])]):
    assert main(["voxelize", model, "-r", "20", "--frames", "0:2", "--quiet", "-o",
                 f"{tmp}/s{i}.zarr", "--slab-rows", "3", *extra]) == 0
json.dump(signatures(), sys.stdout)
"""


def test_the_slab_path_compiles_no_unlisted_signature():
    import json
    from igavox.warmup import SIGNATURES_FILE
    with open(SIGNATURES_FILE) as fh:
        listed = json.load(fh)
    out = subprocess.run([sys.executable, "-c", _SLAB_PATHS], capture_output=True, text=True,
                         timeout=1200)
    assert out.returncode == 0, out.stderr[-3000:]
    held = json.loads(out.stdout.strip().splitlines()[-1])
    assert "igavox.voxelize.rays.invert.invert_rays" in held
    extra = {k: sorted(set(v) - set(listed.get(k, []))) for k, v in held.items()}
    assert not {k: v for k, v in extra.items() if v}


# ------------------------------------------------------------ planning
def _plan(heart, avail, *, limit=8e9, mode="batch", slab_rows=None, interp="exact"):
    from igavox.store import labels_dtype_for
    from igavox.voxelize.jobs.memory import estimate_run_memory
    from igavox.voxelize.jobs.slabbed import plan_slabs
    from igavox.voxelize.voxelizer import Voxelizer
    vox = Voxelizer(heart, VoxelizeOptions(resolution=RES, interp=interp))
    spec = StoreSpec(grid=vox.grid, frame_indices=(0,), times=(0.0,),
                     fields=tuple(FieldSpec(name=p.name, units=p.units, source_field=p.source,
                                            quantity=p.quantity) for p in vox.plans),
                     labels_dtype=labels_dtype_for(heart.n_patches), store_xi=False,
                     store_flags=True, parameters={}, input_checksum="x", levels=3,
                     shards="frame", chunks=8)
    whole = estimate_run_memory(vox, frames=[0], mode=mode, memory_limit=limit,
                                dtype="float32", store_xi=False)
    rows, est = plan_slabs(vox, spec, frames=[0], mode=mode, memory_limit=limit,
                           dtype="float32", avail=avail, whole=whole, slab_rows=slab_rows,
                           dask=None)
    return rows, est, whole


def test_slabs_only_where_a_whole_frame_does_not_fit(heart):
    rows, est, whole = _plan(heart, avail=10**12)
    assert rows is None and est is whole
    assert _plan(heart, avail=10, slab_rows=0)[0] is None
    rows, est, whole = _plan(heart, avail=whole.added - 1, limit=0.5 * whole.added)
    written, computed, overlap = rows
    assert written % 8 == 0 and computed <= written
    assert est.added < whole.added and est.frames_in_flight == (2 if overlap else 1)
    assert est.frames_in_flight * est.frame + est.voxels + est.write <= 0.5 * whole.added
    # the budget is --memory-limit in batch mode: a lower one, thinner slabs (and the
    # writes beside the compute only where two slabs fit)
    thin, thin_est, _ = _plan(heart, avail=whole.added - 1, limit=0.05 * whole.added)
    assert thin.rows * thin.compute <= written * computed
    assert thin_est.added <= est.added and (overlap or not thin.overlap)
    # plenty of room: two slabs, the writes beside the compute
    assert _plan(heart, avail=10**12, slab_rows=8)[0].overlap
    assert not _plan(heart, avail=10**12, limit=1e6, slab_rows=8)[0].overlap


def test_batch_mode_slabs_a_frame_over_the_memory_limit(heart):
    _, _, one = _plan(heart, avail=10**12, mode="sequential")
    grid = one.frame + one.voxels + one.write
    # plenty available, but one frame's buffers over --memory-limit: slabs within it
    rows, est, _ = _plan(heart, avail=10**12, limit=0.5 * grid)
    assert rows is not None and est.frame + est.voxels + est.write <= 0.5 * grid
    assert _plan(heart, avail=10**12, limit=1.01 * grid)[0] is None
    # --memory-limit is batch mode's: a sequential run fits what is available
    assert _plan(heart, avail=10**12, limit=0.5 * grid, mode="sequential")[0] is None


def test_slabs_refused_where_a_slab_would_round_differently(heart):
    with pytest.raises(IgavoxError, match="--interp shepard computes voxel centres"):
        _plan(heart, avail=10**12, slab_rows=8, interp="shepard")
    # not forced: the whole-frame estimate stands (and the run refuses on it)
    rows, est, whole = _plan(heart, avail=10, interp="shepard")
    assert rows is None and est is whole


# ------------------------------------------------------------ the estimate, measured
_MEASURE = """
import json, sys, tempfile, os
from igavox.demos import build
from igavox.voxelize.options import VoxelizeOptions
from igavox.voxelize.jobs.run import run_voxelize
m = build("heart")
open("/proc/self/clear_refs", "w").write("5")     # reset the peak RSS (VmHWM) to now
rep = run_voxelize(m, os.path.join(tempfile.mkdtemp(), "s.zarr"),
                   options=VoxelizeOptions(resolution=128), frames=[0, 1],
                   store_layout={"shards": "frame", "chunks": 32}, slab_rows=int(sys.argv[1]))
hwm = [int(x.split()[1]) * 1024 for x in open("/proc/self/status") if x.startswith("VmHWM")]
print(json.dumps({"estimate": rep.memory, "peak": hwm[0]}))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux's VmHWM")
def test_the_slab_estimate_bounds_the_measured_peak():
    runs = {}
    for rows in (0, 16):
        p = subprocess.run([sys.executable, "-c", _MEASURE, str(rows)], capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, p.stderr
        runs[rows] = json.loads(p.stdout)
    whole, slab = runs[0], runs[16]
    assert slab["estimate"]["slab_rows"] == [32, 16]
    est = slab["estimate"]
    measured = slab["peak"] - est["base"]
    assert est["peak"] >= slab["peak"]               # an upper bound ...
    assert est["added"] <= 4.0 * measured            # ... within a sane factor
    # slabs hold less than whole frames, by the estimate and by the measure
    assert est["added"] < whole["estimate"]["added"]
    assert slab["peak"] < whole["peak"]
