"""Benchmark: sizing the grid over every frame (``model_bounds``) against the per-frame route.

    python benchmarks/bounds.py [heart,aorta]

Per demo: seconds of ``model_bounds`` over all frames (second call: kernels
loaded) and of the route it replaced in the same process (``extract_faces`` +
``faces_bounds`` per frame), their ratio, whether the boxes are identical, and
what it ran on.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402


def main(argv) -> None:
    from igavox.demos import build
    from igavox.spline.extraction import BezierMesh, faces_bounds
    from igavox.grid import model_bounds
    out = {}
    for demo in (argv[0].split(",") if argv else ["heart", "aorta"]):
        m = build(demo)
        mesh = BezierMesh(m)
        frames = range(m.n_frames)
        model_bounds(m, mesh, frames[:1])            # kernels loaded or compiled
        faces_bounds(mesh.extract_faces(m.control_points(0)))
        t0 = time.perf_counter()
        new = model_bounds(m, mesh, frames)
        t1 = time.perf_counter()
        boxes = np.stack([faces_bounds(mesh.extract_faces(m.control_points(t))) for t in frames])
        old = np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])
        t2 = time.perf_counter()
        out[demo] = {"frames": m.n_frames, "model_bounds_s": round(t1 - t0, 4),
                     "per_frame_route_s": round(t2 - t1, 4),
                     "speedup": round((t2 - t1) / max(t1 - t0, 1e-9), 1),
                     "identical": bool(np.array_equal(new, old))}
    print(json.dumps({"benchmark": "bounds", **describe(), "demos": out}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
