"""Benchmark: voxelize the heart and aorta demos (paper Tables 3 and 4).

Every configuration (demo x resolution x mode x intersection method x field
mode) runs in its own child process, so that its peak RSS is its own; the
parent prints one JSON document with seconds per frame per phase, peak RSS,
store bytes per frame and per inside voxel, and ratios between the two
intersection methods measured in the same run.  Per-phase figures are means
over the frames; ``phase_s_median`` and ``compute_s_median`` (everything but
the store write) are per-frame medians, robust to a noisy shared machine.

    python benchmarks/voxelize.py                       # the full matrix (slow)
    python benchmarks/voxelize.py --demos heart --resolutions 256 --frames 4

``frame_wall_s_per_frame`` is what the user waits per frame (the run's wall
time less its one-time setup); ``wall_over_compute`` compares it with the
compute alone (1.0: the store write entirely hidden behind the compute).
``--baseline SRC`` runs every configuration also with the igavox found in
``SRC`` (e.g. a ``git worktree`` of an older commit), interleaved with the
current code ``--repeats`` times, and adds ``baseline`` ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402  (what it ran on, the calibration kernel)


def _dir_bytes(path: str, sub: str | None = None) -> int:
    root = os.path.join(path, sub) if sub else path
    total = 0
    for d, _, files in os.walk(root):
        total += sum(os.path.getsize(os.path.join(d, f)) for f in files)
    return total


def one(demo, resolution, mode, method, interp, frames, dtype) -> dict:
    """Run one configuration in this process and return its figures."""
    from igavox.demos import build
    from igavox.voxelize.options import VoxelizeOptions
    from igavox.voxelize.jobs.run import run_voxelize
    t0 = time.perf_counter()
    model = build(demo)
    t_build = time.perf_counter() - t0
    fields = {"heart": ("strain:von_mises",), "aorta": ("velocity:magnitude", "pressure")}[demo]
    opts = VoxelizeOptions(resolution=resolution, intersect=method, interp=interp,
                           fields=fields)
    tmp = tempfile.mkdtemp(prefix="igavox-bench-")
    path = os.path.join(tmp, "out.zarr")
    try:
        # warm-up frame outside the timing: numba loads its compiled kernels once
        run_voxelize(model, os.path.join(tmp, "warm.zarr"), options=opts, frames=[0],
                     mode="sequential", dtype=dtype)
        ticks: list[float] = []
        t0 = time.perf_counter()
        rep = run_voxelize(model, path, options=opts, frames=list(range(frames)), mode=mode,
                           dtype=dtype, progress=lambda *a: ticks.append(time.perf_counter()))
        wall = time.perf_counter() - t0
        n = rep.frames_written
        inside = rep.stats["inside_voxels"] / n
        # per-frame records: medians are robust to the noise of a shared machine
        from igavox.store import VoxelStore
        frame_recs = [r for r in VoxelStore.open(path).attrs["frames"] if r]
        recs = [r["timings"] for r in frame_recs]
        median = {k: statistics.median(r.get(k, 0.0) for r in recs) for k in recs[0]}
        # store_levels is a part of store_write (the pyramid), not compute
        compute = [sum(v for k, v in r.items()
                       if k not in ("store_write", "store_levels", "compile"))
                   for r in recs]
        # once per run, not per frame: the grid over every frame of the animation, the
        # input checksum, the per-topology tables and the store's creation; the first
        # frame is done (computed and written) at the first progress tick
        setup = max(ticks[0] - t0 - sum(recs[0].values()), 0.0)
        field_bytes = sum(_dir_bytes(path, f"fields/{f.split(':')[0]}"
                                     + (f"_{f.split(':')[1]}" if ":" in f else ""))
                          for f in fields) / n
        return {
            "demo": demo, "resolution": resolution, "mode": mode, "intersect": method,
            "interp": interp, "dtype": dtype, "frames": n, "grid": rep.grid["shape"],
            "build_s": t_build, "wall_s_per_frame": wall / n, "run_setup_s": setup,
            "frame_wall_s_per_frame": (wall - setup) / n,
            "phase_s_per_frame": {k: v / n for k, v in rep.seconds_per_phase.items()},
            "phase_s_median": median,
            "compute_s_median": statistics.median(compute),
            "compute_s_min": min(compute),
            "compute_s_per_frame": sum(compute) / n,
            "wall_over_compute": (wall - setup) / n / max(sum(compute) / n, 1e-9),
            "newton_evaluations_per_voxel": statistics.median(
                r["frame"].get("newton_iterations_per_voxel", 0.0) for r in frame_recs),
            "inside_voxels_per_frame": inside,
            "parity_defects": rep.stats["parity_defects"],
            "inversion_failures": rep.stats["inversion_failures"],
            "store_bytes_per_frame": _dir_bytes(path) / n,
            "field_bytes_per_inside_voxel": field_bytes / max(inside, 1) / len(fields),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_KEY = ("demo", "resolution", "mode", "intersect", "interp")


def _child(d, r, mode, method, interp, args, src) -> dict:
    """One configuration in a child process (its own peak RSS); ``src``: whose igavox."""
    cmd = [sys.executable, __file__, "--one", d, str(r), mode, method, interp,
           "--frames", str(args.frames), "--dtype", args.dtype]
    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode:
        return {"demo": d, "resolution": r, "mode": mode, "intersect": method,
                "interp": interp, "error": p.stderr.strip().splitlines()[-1:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def _against(results, baseline) -> list[dict]:
    """Per configuration: medians over the repeats, current / baseline."""
    out = []
    keys = sorted({tuple(a[k] for k in _KEY) for a in results if "error" not in a})
    for key in keys:
        def med(rows, name):
            vals = [a[name] for a in rows if "error" not in a
                    and tuple(a[k] for k in _KEY) == key]
            return statistics.median(vals) if vals else None
        row = dict(zip(_KEY, key))
        for name in ("frame_wall_s_per_frame", "compute_s_per_frame", "wall_over_compute",
                     "peak_rss_mb"):
            cur, base = med(results, name), med(baseline, name)
            row[name] = {"current": cur, "baseline": base,
                         "ratio": cur / base if cur is not None and base else None}
        out.append(row)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", nargs="+", default=["heart", "aorta"])
    ap.add_argument("--resolutions", nargs="+", type=int, default=[64, 128, 256])
    ap.add_argument("--modes", nargs="+", default=["sequential", "batch"])
    ap.add_argument("--methods", nargs="+", default=["watertight", "newton"])
    ap.add_argument("--interps", nargs="+", default=["exact", "nearest"])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--dtype", default="float16")
    ap.add_argument("--baseline", metavar="SRC",
                    help="also run every configuration with the igavox package in SRC "
                         "(a folder holding igavox/), interleaved with this one")
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of each configuration (and of the baseline), interleaved")
    ap.add_argument("--one", nargs=5, metavar=("DEMO", "R", "MODE", "METHOD", "INTERP"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        d, r, mode, method, interp = args.one
        print(json.dumps(one(d, int(r), mode, method, interp, args.frames, args.dtype)))
        return 0
    results, baseline = [], []
    codes = [("current", None)] + ([("baseline", os.path.abspath(args.baseline))]
                                   if args.baseline else [])
    for d in args.demos:
        for r in args.resolutions:
            for mode in args.modes:
                for method in args.methods:
                    for interp in args.interps:
                        for _ in range(args.repeats):
                            for code, src in codes:
                                got = _child(d, r, mode, method, interp, args, src)
                                (results if code == "current" else baseline).append(got)
    ratios = []
    for a in results:
        if a.get("intersect") != "watertight" or "error" in a:
            continue
        for b in results:
            if (b.get("intersect") == "newton" and "error" not in b
                    and all(a[k] == b[k] for k in ("demo", "resolution", "mode", "interp"))):
                ratios.append({k: a[k] for k in ("demo", "resolution", "mode", "interp")}
                              | {"intersection_newton_over_watertight":
                                 b["phase_s_per_frame"]["intersection"]
                                 / a["phase_s_per_frame"]["intersection"],
                                 "parity_defects_newton": b["parity_defects"],
                                 "parity_defects_watertight": a["parity_defects"]})
    out = {"benchmark": "voxelize", **describe(), "cpus": os.cpu_count(),
           "load_average": os.getloadavg(), "results": results, "ratios": ratios}
    if args.baseline:
        out["baseline_src"] = os.path.abspath(args.baseline)
        out["baseline_results"] = baseline
        out["against_baseline"] = _against(results, baseline)
    json.dump({**out,
               # frame wall time, sequential, a quiet machine (the paper's V100 heart
               # nearest: 0.45 s per frame)
               "targets_256R": {"heart_nearest_wall_s_per_frame": 0.45,
                                "heart_exact_wall_s_per_frame": 0.8,
                                "aorta_wall_s_per_frame": 0.5,
                                "wall_over_compute": 1.15, "sequential_peak_rss_mb": 1024,
                                "float16_bytes_per_inside_voxel_and_field": 1.0}},
              sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
