"""One process vs ``--dask local:N``: the same ``igavox voxelize`` command, side by side.

    python benchmarks/dask.py [--resolutions 64 256] [--frames 12] [--workers 2]
                              [--repeats 2] [--demo heart]

Each run is the user's command in a child process (``python -m igavox
voxelize demo:DEMO -r R --frames 0:F --quiet``, a fresh store), timed from
start to exit: what the user waits for, interpreter start, cluster start and
worker setup included.  One process and Dask alternate, ``--repeats`` times,
so that a busy machine slows both alike.  The JSON gives per run the command's
wall seconds, the frames' wall seconds and the phase sums from igavox's own
table, and per resolution the median ratio Dask / one process.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402


def _table(stdout: str) -> dict:
    """igavox voxelize's timing table: row -> total seconds."""
    rows = {}
    for line in stdout.splitlines():
        m = re.match(r"^([a-z ()]+?)\s{2,}([0-9.]+)\s+([0-9.]+)$", line)
        if m:
            rows[m.group(1).strip()] = float(m.group(2))
    return rows


def _setup(stdout: str) -> list[float]:
    m = re.search(r"setup once per worker ([0-9.]+)-([0-9.]+) s", stdout)
    return [float(m.group(1)), float(m.group(2))] if m else []


def run_one(demo, r, frames, dask, tmp) -> dict:
    out = os.path.join(tmp, f"{demo}-{r}-{'dask' if dask else 'one'}.zarr")
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "igavox", "voxelize", f"demo:{demo}", "-r", str(r),
           "--frames", f"0:{frames}", "--quiet", "-o", out]
    if dask:
        cmd += ["--dask", dask]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        return {"dask": dask, "error": p.stderr.strip().splitlines()[-1:]}
    table = _table(p.stdout)
    return {"dask": dask, "command_wall_s": wall, "frames_wall_s": table.get("wall"),
            "phase_sum_s": table.get("total"), "store_write_s": table.get("store write"),
            "worker_setup_s": _setup(p.stdout),
            "command_wall_s_per_frame": wall / frames}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", default="heart")
    ap.add_argument("--resolutions", nargs="+", type=int, default=[64, 256])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    dask = f"local:{args.workers}"
    tmp = tempfile.mkdtemp(prefix="igavox-dask-bench-")
    results, summary = [], []
    try:
        # one untimed run: a first run on this machine compiles the kernels
        run_one(args.demo, 16, 2, None, tmp)
        for r in args.resolutions:
            rows = []
            for _ in range(args.repeats):
                for d in (None, dask):
                    rows.append({"resolution": r, **run_one(args.demo, r, args.frames, d,
                                                            tmp)})
            results += rows
            ok = [x for x in rows if "error" not in x]

            def med(d, key):
                vals = [x[key] for x in ok if x["dask"] == d and x.get(key) is not None]
                return statistics.median(vals) if vals else None
            one, many = med(None, "command_wall_s"), med(dask, "command_wall_s")
            summary.append({"resolution": r, "frames": args.frames,
                            "one_process_s": one, "dask_s": many,
                            "dask_over_one_process": many / one if one and many else None,
                            "frames_wall_one_process_s": med(None, "frames_wall_s"),
                            "frames_wall_dask_s": med(dask, "frames_wall_s")})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    json.dump({"benchmark": "dask", **describe(), "load_average": os.getloadavg(),
               "demo": args.demo, "dask": dask, "summary": summary, "results": results,
               "target": {"dask_over_one_process_256R": 1.10}}, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
