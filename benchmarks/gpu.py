"""Benchmark: voxelize on the CPU and on the GPU in the same process.

    python benchmarks/gpu.py [--out DIR] [--sizes 64,128,256,512] [--demos heart,aorta]
                             [--frames 3] [--all-frames 512] [--budget 420]

For every demo, resolution, interp mode (exact, nearest) and mode (sequential,
batch): seconds per frame of ``Voxelizer.frame`` (the store write excluded:
it is CPU compression, the same on both backends), CPU (all cores) and GPU,
with the per-phase times, host peak RSS and GPU memory; one frame of each
configuration is compared voxel for voxel (labels and flags identical, fields
within float rounding).  ``--all-frames R``: every heart frame at R in batch
mode on the GPU (the paper could not fit 200 frames at 512R).  Stops adding
configurations when ``--budget`` seconds are spent, so that it fits one call of
a GPU machine.  Writes ``gpu.json`` and ``gpu.md`` to ``--out`` and prints the
JSON.  Under ``NUMBA_ENABLE_CUDASIM=1`` it runs end to end on tiny sizes.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402

FIELDS = {"heart": ("strain:von_mises",), "aorta": ("velocity:magnitude", "pressure")}


def _gpu_memory() -> dict:
    from numba import cuda
    try:
        free, total = cuda.current_context().get_memory_info()
        return {"gpu_used_bytes": int(total - free), "gpu_total_bytes": int(total)}
    except Exception:  # noqa: BLE001 - the simulator has no memory info
        return {}


def _compare(a, b) -> dict:
    labels = float(np.mean(a.labels == b.labels))
    flags = float(np.mean(a.flags == b.flags))
    worst = 0.0
    for k in a.fields:
        x, y = a.fields[k], b.fields[k]
        m = ~(np.isnan(x) | np.isnan(y))
        scale = max(1e-30, float(np.abs(x[m]).max(initial=0.0)))
        worst = max(worst, float(np.abs(x[m] - y[m]).max(initial=0.0)) / scale)
    return {"labels_equal_fraction": labels, "flags_equal_fraction": flags,
            "fields_max_rel_diff": worst}


def _time_frames(vox, frames, batch) -> tuple[list[float], dict]:
    """Seconds per frame (batch: the wall of all frames / count, every copy done)."""
    phases: dict[str, list] = {}
    if batch:
        t0 = time.perf_counter()
        out = [vox.frame(t) for t in frames]
        for fr in out:
            fr.ready()
        per = [(time.perf_counter() - t0) / len(frames)]
    else:
        per, out = [], []
        for t in frames:
            t0 = time.perf_counter()
            fr = vox.frame(t)
            per.append(time.perf_counter() - t0)
            out.append(fr)
    for fr in out:
        for k, v in fr.timings.items():
            phases.setdefault(k, []).append(v)
    return per, {k: round(statistics.median(v), 4) for k, v in phases.items()}


def run_config(model, demo, res, interp, mode, n_frames) -> dict:
    from igavox.voxelize.voxelizer import Voxelizer
    from igavox.voxelize.options import VoxelizeOptions
    o = VoxelizeOptions(resolution=res, interp=interp, fields=FIELDS.get(demo))
    frames = [1 + (k * 7) % (model.n_frames - 1) for k in range(n_frames)]
    batch = mode == "batch"
    row = {"demo": demo, "resolution": res, "interp": interp, "mode": mode,
           "frames_timed": len(frames)}
    res_frames = {}
    for backend in ("cpu", "cuda"):
        vox = Voxelizer(model, o, backend=backend, defer=batch, in_flight=3 if batch else 1,
                        reuse_outputs=not batch)
        t0 = time.perf_counter()
        first = vox.frame(0).ready()   # loads (or compiles) the kernels, uploads topology
        row[f"{backend}_first_frame_s"] = round(time.perf_counter() - t0, 3)
        per, phases = _time_frames(vox, frames, batch)
        row[f"{backend}_s_per_frame"] = round(statistics.median(per), 4)
        row[f"{backend}_phases"] = phases
        row["grid"] = list(vox.grid.shape)
        row["inside_voxels"] = int(first.stats["inside_voxels"])
        if backend == "cuda":
            row["backend"] = vox.backend_name
            row.update(_gpu_memory())
        res_frames[backend] = Voxelizer(model, o, backend=backend).frame(frames[0])
    row["speedup"] = round(row["cpu_s_per_frame"] / max(row["cuda_s_per_frame"], 1e-9), 2)
    row.update(_compare(res_frames["cpu"], res_frames["cuda"]))
    row["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return row


def all_frames(model, res, deadline) -> dict:
    """Every frame of ``model`` at ``res`` in GPU batch mode (stops at ``deadline``)."""
    from igavox.voxelize.voxelizer import Voxelizer
    from igavox.voxelize.options import VoxelizeOptions
    vox = Voxelizer(model, VoxelizeOptions(resolution=res, fields=FIELDS["heart"]),
                    backend="cuda", defer=True, in_flight=4)
    vox.frame(0).ready()
    t0 = time.perf_counter()
    pending, done = [], 0
    for t in range(model.n_frames):
        if time.perf_counter() > deadline:
            break
        pending.append(vox.frame(t))
        if len(pending) > 2:
            pending.pop(0).ready()
            done += 1
    for fr in pending:
        fr.ready()
        done += 1
    wall = time.perf_counter() - t0
    return {"demo": "heart", "resolution": res, "frames": done, "of": model.n_frames,
            "wall_s": round(wall, 2), "s_per_frame": round(wall / max(done, 1), 4),
            "grid": list(vox.grid.shape), **_gpu_memory()}


def table(rows) -> str:
    head = ("| demo | R | interp | mode | CPU s/frame | GPU s/frame | speedup | GPU run's phases "
            "(extraction, intersection, inversion, fields, transfer) | labels equal |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        p = r["cuda_phases"]
        lines.append(f"| {r['demo']} | {r['resolution']} | {r['interp']} | {r['mode']} | "
                     f"{r['cpu_s_per_frame']:.4f} | {r['cuda_s_per_frame']:.4f} | "
                     f"{r['speedup']:.1f}x | {p.get('extraction', 0):.4f}, "
                     f"{p.get('intersection', 0):.4f}, {p.get('inversion', 0):.4f}, "
                     f"{p.get('fields', 0):.4f}, {p.get('transfer', 0):.4f} | "
                     f"{r['labels_equal_fraction']:.6f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="gpu-bench")
    ap.add_argument("--sizes", default="64,128,256,512")
    ap.add_argument("--demos", default="heart,aorta")
    ap.add_argument("--interps", default="exact,nearest")
    ap.add_argument("--modes", default="sequential,batch")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--all-frames", type=int, default=512, help="0: skip")
    ap.add_argument("--budget", type=float, default=420.0)
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    deadline = t_start + a.budget
    from igavox.demos import build
    from igavox.voxelize.cuda import resolve_backend
    backend, what = resolve_backend("cuda")   # no GPU: the one-line error, exit 1
    os.makedirs(a.out, exist_ok=True)
    rows, skipped = [], []
    sizes = [int(s) for s in a.sizes.split(",")]
    for demo in a.demos.split(","):
        model = build(demo)
        for res in sizes:
            for interp in a.interps.split(","):
                for mode in a.modes.split(","):
                    if time.perf_counter() > deadline:
                        skipped.append(f"{demo}:{res}:{interp}:{mode}")
                        continue
                    rows.append(run_config(model, demo, res, interp, mode, a.frames))
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    full = None
    if a.all_frames:
        full = all_frames(build("heart"), a.all_frames,
                          max(deadline, time.perf_counter() + 60))
    out = {"benchmark": "gpu", "gpu": what, **describe(), "rows": rows,
           "all_frames_batch": full, "skipped_for_time": skipped,
           "wall_s": round(time.perf_counter() - t_start, 1)}
    with open(os.path.join(a.out, "gpu.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    md = table(rows)
    if full:
        md += (f"\n\nAll {full['of']} heart frames at {full['resolution']}R, GPU batch: "
               f"{full['frames']} frames in {full['wall_s']} s ({full['s_per_frame']} s/frame)")
    with open(os.path.join(a.out, "gpu.md"), "w") as fh:
        fh.write(md + "\n")
    print(json.dumps(out, indent=1))
    print(md)


if __name__ == "__main__":
    main()
