"""The memory estimate: a run too large for the memory is refused before it starts, a
start that runs out of memory leaves no store, and the estimate bounds the peak RSS a
run really reaches (docs/reliability.md, "Memory estimate")."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import pytest

from igavox.cli import main

from _cli import igavox_command as _cmd, one_line as _one_line


def test_too_large_a_run_is_refused_by_the_estimate(tmp_path):
    """-r 2500 under ulimit -v 8 GB: refused before allocating or creating anything."""
    out = str(tmp_path / "r.zarr")

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (8_000_000_000, 8_000_000_000))

    t0 = time.perf_counter()
    r = subprocess.run(_cmd("voxelize", "demo:cube", "-r", "2500", "-o", out, "--quiet"),
                       capture_output=True, text=True, timeout=300, preexec_fn=limit)
    line = _one_line(r.stderr)
    assert r.returncode == 2, r.stderr
    assert "needs about" in line and "ulimit -v" in line and "-r " in line
    assert "nothing was created" in line and os.listdir(tmp_path) == []
    assert time.perf_counter() - t0 < 120


def test_a_one_frame_refusal_names_no_batch_setting(tmp_path):
    """One frame in batch mode: --mode sequential or --memory-limit would not help,
    so the refusal does not offer them (it still offers a smaller -r)."""
    out = str(tmp_path / "r.zarr")

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (8_000_000_000, 8_000_000_000))

    r = subprocess.run(_cmd("voxelize", "demo:cube", "-r", "2500", "--frames", "0:1",
                            "--mode", "batch", "--memory-limit", "8G", "-o", out, "--quiet"),
                       capture_output=True, text=True, timeout=300, preexec_fn=limit)
    line = _one_line(r.stderr)
    assert r.returncode == 2, r.stderr
    assert "1 frame(s) in flight" in line and "-r " in line
    assert "--mode sequential" not in line and "--memory-limit" not in line
    assert os.listdir(tmp_path) == []


def test_a_start_that_runs_out_of_memory_leaves_no_store(tmp_path, capsys, monkeypatch):
    from igavox.voxelize.voxelizer import Voxelizer

    def no_memory(self, t):
        raise MemoryError("Unable to allocate 3.1 TiB")

    monkeypatch.setattr(Voxelizer, "frame", no_memory)
    out = tmp_path / "m.zarr"
    assert main(["voxelize", "demo:cube", "-r", "8", "-o", str(out), "--quiet"]) == 2
    assert "out of memory" in _one_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == []


_MEASURE = """
import json, sys, tempfile, os
from igavox.demos import build
from igavox.voxelize.options import VoxelizeOptions
from igavox.voxelize.jobs.run import run_voxelize
demo, r, mode, xi = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
m = build(demo)
open("/proc/self/clear_refs", "w").write("5")     # reset the peak RSS (VmHWM) to now
rep = run_voxelize(m, os.path.join(tempfile.mkdtemp(), "s.zarr"),
                   options=VoxelizeOptions(resolution=r, store_xi=xi), frames=[0, 1],
                   mode=mode)
hwm = [int(x.split()[1]) * 1024 for x in open("/proc/self/status") if x.startswith("VmHWM")]
print(json.dumps({"estimate": rep.memory, "peak": hwm[0]}))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux's VmHWM")
@pytest.mark.parametrize("demo, r, mode, xi", [("cube", 128, "sequential", "0"),
                                               ("heart", 96, "batch", "1")])
def test_memory_estimate_bounds_the_measured_peak(demo, r, mode, xi):
    p = subprocess.run([sys.executable, "-c", _MEASURE, demo, str(r), mode, xi],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    est, base = d["estimate"], d["estimate"]["base"]
    measured = d["peak"] - base                   # what the run added to the process
    assert measured > 50e6                        # the grid, not start-up, dominates
    assert est["peak"] >= d["peak"]               # an upper bound ...
    # ... within a sane factor (batch mode books every frame the memory limit lets
    # in flight, which a loaded machine may never have alive at once, as it writes
    # each frame before the next is computed; kernels loaded from the warm cache add
    # little: the heart 2.1-2.8x measured here, 4.2x once under load)
    assert est["added"] <= 5.0 * measured
