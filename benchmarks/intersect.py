"""Benchmark: ray/face crossings, ``watertight`` against ``newton``, on demo models.

For every demo and grid resolution (``NR`` voxels along the longest side of the
box over the measured frames), both methods run on the same frames in the same
process; the JSON printed holds seconds per frame (median over the frames, the
best of ``--repeats`` alternating runs per frame; a first call of each method
is discarded: it compiles the kernels and fills the per-mesh cache),
crossings per second, parity defects (rays where some patch's
entries and exits do not alternate), unconverged (flagged) crossings and the
ratio ``watertight / newton`` of the seconds per frame.

    python benchmarks/intersect.py                       # heart and aorta, 64R-256R
    python benchmarks/intersect.py --demos heart --resolutions 128 --frames 8
    python benchmarks/intersect.py --no-aorta-256        # skip the largest case
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


_COUNT = None


def parity_defects(c) -> int:
    """Rays where some patch's entries and exits do not alternate or stay open."""
    global _COUNT
    if _COUNT is None:
        from numba import njit

        @njit
        def _count(ptr, patch, ent, n_patches):
            inside = np.zeros(n_patches, np.bool_)
            bad = 0
            for r in range(ptr.shape[0] - 1):
                ok = True
                for i in range(ptr[r], ptr[r + 1]):
                    p = patch[i]
                    if ent[i] == inside[p]:
                        ok = False
                    inside[p] = not inside[p]
                for i in range(ptr[r], ptr[r + 1]):
                    if inside[patch[i]]:
                        ok = False
                        inside[patch[i]] = False
                bad += not ok
            return bad

        _COUNT = _count
    n = int(c.patch.max()) + 1 if c.n_crossings else 1
    return int(_COUNT(c.ray_ptr, c.patch.astype(np.int64), c.entering, n))


METHODS = ("watertight", "newton")


def run(demo: str, resolutions, n_frames: int, skip, repeats: int) -> list:
    from igavox import demos
    from igavox.spline.extraction import BezierMesh
    from igavox.spline.quadrature import face_signed_volumes
    from igavox.grid import make_grid
    from igavox.voxelize.intersect.faces import find_crossings

    t0 = time.perf_counter()
    model = demos.build(demo)
    mesh = BezierMesh(model)
    frames = np.unique(np.linspace(0, model.n_frames - 1, n_frames).round().astype(int))
    bez, orient = [], []
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for f in frames:
        fr = mesh.extract(model.control_points(int(f)))
        bez.append(fr)
        orient.append(np.where(face_signed_volumes(mesh, fr.faces, model.n_patches) < 0,
                               -1.0, 1.0))
        for H in fr.faces:
            P = H[..., :3].reshape(-1, 3) / H[..., 3].reshape(-1, 1)
            lo, hi = np.minimum(lo, P.min(0)), np.maximum(hi, P.max(0))
    t_setup = time.perf_counter() - t0
    out = []
    for res in resolutions:
        if (demo, res) in skip:
            continue
        grid = make_grid(np.array([lo, hi]), resolution=res)
        row = dict(demo=demo, resolution=res, grid=list(grid.shape), rays=grid.n_rays,
                   faces=mesh.n_faces, frames=[int(f) for f in frames],
                   setup_seconds=round(t_setup, 3))
        secs = {m: np.full((len(bez), repeats), np.inf) for m in METHODS}
        last = {}
        for method in METHODS:
            find_crossings(mesh, bez[0], grid, method=method, orientation=orient[0])
        # the methods alternate frame by frame, so that load from other processes
        # on a shared machine hits both alike; best of ``repeats`` per frame
        for rep in range(repeats):
            for i, (fr, o) in enumerate(zip(bez, orient)):
                for method in METHODS:
                    t1 = time.perf_counter()
                    c = find_crossings(mesh, fr, grid, method=method, orientation=o)
                    secs[method][i, rep] = time.perf_counter() - t1
                    last[method, i] = c
        for method in METHODS:
            cs = [last[method, i] for i in range(len(bez))]
            best = secs[method].min(axis=1)
            cross = sum(c.n_crossings for c in cs)
            row[method] = dict(
                seconds_per_frame=round(float(np.median(best)), 4),
                seconds_per_frame_max=round(float(best.max()), 4),
                crossings_per_frame=cross // len(bez),
                crossings_per_second=round(cross / float(best.sum())),
                parity_defects=sum(parity_defects(c) for c in cs),
                unconverged=sum(int(np.count_nonzero(c.flags & 1)) for c in cs),
                stages={k: round(v, 4) for k, v in cs[-1].stats["seconds"].items()})
        row["ratio_watertight_over_newton"] = round(
            row["watertight"]["seconds_per_frame"] / row["newton"]["seconds_per_frame"], 3)
        out.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--demos", default="heart,aorta")
    p.add_argument("--resolutions", default="64,128,256")
    p.add_argument("--frames", type=int, default=5, help="frames per case, spread over time")
    p.add_argument("--repeats", type=int, default=3, help="timings per frame (best kept)")
    p.add_argument("--no-aorta-256", action="store_true", help="skip the aorta at 256R")
    a = p.parse_args(argv)
    import numba
    skip = {("aorta", 256)} if a.no_aorta_256 else set()
    res = [int(r) for r in a.resolutions.split(",")]
    t0 = time.perf_counter()
    cases = []
    for demo in a.demos.split(","):
        cases += run(demo, res, a.frames, skip, a.repeats)
    print(json.dumps(dict(benchmark="intersect", python=platform.python_version(),
                          numba=numba.__version__, threads=numba.get_num_threads(),
                          threading_layer=numba.config.THREADING_LAYER,
                          cpus=os.cpu_count(), total_seconds=round(time.perf_counter() - t0, 1),
                          cases=cases), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
