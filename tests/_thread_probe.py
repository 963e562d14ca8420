"""Helper of tests/test_thread_invariance.py, run in a subprocess under given thread settings.

    python tests/_thread_probe.py demos NAME...      one line per demo: NAME sha256
    python tests/_thread_probe.py voxelize STORE MODEL R FRAMES INTERP

``demos`` hashes every array a demo model holds (control points of every frame,
weights, times, every field of every frame, Gauss point positions).
``voxelize`` writes a store with ``run_voxelize`` (xi and flags stored) and
prints the thread counts it ran with, so that the caller can tell that the
settings took effect.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys

import numpy as np


def _model(name: str):
    from igavox.demos import build
    if name.startswith("gismo:"):
        from igavox.io import gismo
        return gismo.read(name.split(":", 1)[1])
    if name == "cap":
        return build("cap", path=os.environ["PROBE_CAP"])
    return build(name)


def model_digest(m) -> str:
    h = hashlib.sha256()

    def add(a):
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    for t in range(m.n_frames):
        add(m.control_points(t))
    add(m.weights_flat())
    add(m.times)
    for f in m.fields.values():
        for g in f.gauss_points or ():
            add(g)
        for t in range(m.n_frames):
            add(f.frame(t))
    return h.hexdigest()


def threads() -> dict:
    import numba
    from threadpoolctl import threadpool_info
    blas = sorted({int(i["num_threads"]) for i in threadpool_info()
                   if i.get("user_api") == "blas"})
    return {"numba": numba.get_num_threads(), "blas": blas}


def main(argv):
    if argv[0] == "demos":
        for name in argv[1:]:
            print(name, model_digest(_model(name)))
        print(json.dumps(threads()))
        return 0
    if argv[0] == "voxelize":
        from igavox.voxelize.options import VoxelizeOptions
        from igavox.voxelize.jobs.run import run_voxelize
        store, name, res, frames, interp = argv[1:6]
        a, b = (int(x) for x in frames.split(":"))
        run_voxelize(_model(name), store, frames=list(range(a, b)),
                     options=VoxelizeOptions(resolution=int(res), store_xi=True,
                                             interp=interp))
        print(json.dumps(threads()))
        return 0
    raise SystemExit(f"unknown command {argv[0]!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
