"""Benchmark: CPU seconds per voxelized frame on one thread (robust on a shared machine).

    NUMBA_NUM_THREADS=1 python benchmarks/frame_cpu.py heart 256 exact,nearest

For interleaved A/B runs of two checkouts (``PYTHONPATH=OTHER/src`` with its
own ``NUMBA_CACHE_DIR``): a busy machine moves wall times by 2-4x, the process
CPU time of a single-threaded run far less.  Prints JSON: per mode the median
over frames 1-3 of ``time.process_time()`` per frame (frame 0 loads the
kernels) and the phase medians, plus what it ran on.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402


def main(argv) -> None:
    from igavox.demos import build
    from igavox.voxelize.voxelizer import Voxelizer
    from igavox.voxelize.options import VoxelizeOptions
    demo = argv[0] if argv else "heart"
    res = int(argv[1]) if len(argv) > 1 else 256
    interps = argv[2].split(",") if len(argv) > 2 else ["exact", "nearest"]
    model = build(demo)
    fields = {"heart": ("strain:von_mises",), "aorta": ("velocity:magnitude", "pressure")}
    out = {}
    for interp in interps:
        vz = Voxelizer(model, VoxelizeOptions(resolution=res, interp=interp,
                                              fields=fields.get(demo)))
        vz.frame(0)
        cpu, phases = [], {}
        for t in (1, 2, 3):
            c0 = time.process_time()
            vf = vz.frame(t)
            cpu.append(time.process_time() - c0)
            for k, v in vf.timings.items():
                phases.setdefault(k, []).append(v)
        out[interp] = {"cpu_s_median": round(statistics.median(cpu), 3),
                       "wall_phase_median": {k: round(statistics.median(v), 3)
                                             for k, v in phases.items()}}
    print(json.dumps({"benchmark": "frame_cpu", "demo": demo, "resolution": res,
                      "threads": os.environ.get("NUMBA_NUM_THREADS"), **describe(),
                      "modes": out}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
