"""The parallel cold compile (igavox.precompile): signatures, cache probe, workers, stamp."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from igavox import precompile, warmup


def test_every_recorded_signature_parses_back():
    items = precompile.planned("all", uint32=True)
    with open(warmup.SIGNATURES_FILE) as fh:
        recorded = json.load(fh)
    assert len(items) == sum(len(v) for v in recorded.values())
    for name, sig in items:
        assert str(precompile._parse(sig)) == sig, name
    # the heaviest kernel first; uint32 label twins only when asked for
    assert precompile.planned("voxelize")[0][0] == "igavox.voxelize.rays.invert.invert_rays"
    assert not any("uint32" in s for n, s in precompile.planned("voxelize")
                   if n in warmup.LABEL_KERNELS)
    # the cost table names recorded kernels (else its order silently decays)
    assert set(precompile.COSTS) <= set(recorded), set(precompile.COSTS) - set(recorded)
    vox = [n for n, _ in precompile.planned("voxelize")]
    assert all(n.startswith(precompile.GROUPS["voxelize"]) for n in vox)
    assert "igavox.voxelize.rays.infill.infill" in vox and "igavox.voxelize.intersect.newton.newton_fill" not in vox


_RUNS = """
import json, os, sys
from igavox.demos import build
from igavox.voxelize.voxelizer import VoxelizeOptions
from igavox.voxelize.jobs.run import run_voxelize
from igavox.warmup import signatures
m = build("heart", n_frames=3)
for interp in ("exact", "nearest", "shepard"):
    run_voxelize(m, os.path.join(sys.argv[1], interp + ".zarr"), frames=[0],
                 check_memory=False, options=VoxelizeOptions(resolution=12, interp=interp))
print(json.dumps(signatures()))
"""


def test_voxelize_group_holds_every_kernel_a_voxelize_run_loads(tmp_path):
    # what a run of each interp mode loads (in a fresh process) must be in the group,
    # or a cold first voxelize would still compile in-process
    r = subprocess.run([sys.executable, "-c", _RUNS, str(tmp_path)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    loaded = json.loads(r.stdout.strip().splitlines()[-1])
    planned = set(precompile.planned("voxelize"))
    assert len(loaded) > 20
    for name, sigs in loaded.items():
        if name.startswith(precompile.GROUPS["voxelize"]):
            for s in sigs:
                assert (name, s) in planned, (name, s)


_CHILD = """
import json, sys
from igavox import precompile as p
names = ("igavox.derived._von_mises", "igavox.spline._kernels.gather_rows4",
         "igavox.voxelize.intersect.order._bucket")
items = [x for x in p.planned("all") if x[0] in names]
step = sys.argv[1]
if step == "compile":
    before = p.cold(items)
    seen = []
    report = p.compile_parallel(items, jobs=2, progress=lambda d, t, r: seen.append(d))
    print(json.dumps({"before": len(before), "report": report, "after": len(p.cold(items)),
                      "progress": seen}))
else:   # a later process loads them from the cache
    hits = 0
    for name, sig in items:
        d = p._dispatcher(name)
        d.compile(p._parse(sig))
        hits += d.stats.cache_hits.get(p._parse(sig), 0)
    print(json.dumps({"items": len(items), "cache_hits": hits}))
"""


def _child(step, cache):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    r = subprocess.run([sys.executable, "-c", _CHILD, step], env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_workers_fill_an_empty_cache_that_the_next_process_loads(tmp_path):
    out = _child("compile", tmp_path)
    assert out["before"] == 3, out                       # an empty cache: all cold
    assert out["report"]["jobs"] == 2 and not out["report"]["failed"], out
    assert len(out["report"]["kernels"]) == 3 and out["after"] == 0, out
    assert out["progress"][-1] == 3, out
    loaded = _child("load", tmp_path)
    assert loaded == {"items": 3, "cache_hits": 3}, loaded


def test_warm_cache_writes_the_stamp_and_skips_the_probe(tmp_path, monkeypatch):
    # the suite runs after `igavox warmup`: nothing is cold, so no worker starts
    monkeypatch.setattr(precompile, "compile_parallel",
                        lambda *a, **k: (_ for _ in ()).throw(AssertionError("compiled")))
    from igavox.jit import cache_dir
    stamp = precompile._stamp()
    marker = os.path.join(cache_dir(), f"igavox-voxelize-{stamp}.ready")
    for group in ("voxelize", "all"):   # `igavox warmup` wrote the one of every kernel
        path = os.path.join(cache_dir(), f"igavox-{group}-{stamp}.ready")
        if os.path.exists(path):
            os.remove(path)
    assert precompile.ensure_compiled("voxelize") is None
    assert os.path.exists(marker)
    probed = []
    monkeypatch.setattr(precompile, "cold", lambda items: probed.append(1) or [])
    assert precompile.ensure_compiled("voxelize") is None and probed == []
    # a source file's time or size changes the stamp (numba's cache would be stale too)
    (tmp_path / "a.py").write_text("x = 1\n")
    first = precompile._stamp(str(tmp_path))
    assert precompile._stamp(str(tmp_path)) == first
    st = os.stat(tmp_path / "a.py")
    os.utime(tmp_path / "a.py", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert precompile._stamp(str(tmp_path)) != first
