"""Benchmark: load a demo, extract every frame, compute ``igavox info``.

Prints one JSON object: per-phase seconds, seconds per frame, peak RSS, and
ratios against a baseline run in the same process (SciPy's sparse product for
the extraction, NumPy for the face-flux volume) on the first frames.

    python benchmarks/load_info.py            # the aorta demo, all 161 frames
    python benchmarks/load_info.py --demo heart
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402  (what it ran on, the calibration kernel)

import numpy as np


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _baseline(model, n_frames):
    """SciPy sparse extraction + NumPy face-flux quadrature: the straightforward path."""
    import scipy.sparse as sp
    from igavox.spline.basis import bernstein, gauss_legendre
    from igavox.spline.extraction import BezierMesh
    from igavox.spline.quadrature import face_quadrature_orders
    mesh = BezierMesh(model)
    t_ext = t_vol = 0.0
    vols = []
    plan = None
    for t in range(n_frames):
        X = mesh.homogeneous_input(model.control_points(t))
        t0 = time.perf_counter()
        elements = [sp.csr_matrix((blk.operator.data, blk.operator.indices, blk.operator.indptr),
                                  shape=blk.operator.shape) @ X for blk in mesh.blocks]
        faces = [elements[fb.block][fb.rows.reshape(-1)].reshape(*fb.rows.shape, 4)
                 for fb in mesh.face_blocks]
        t1 = time.perf_counter()
        if plan is None:
            plan = face_quadrature_orders(mesh, faces, rtol=1e-12)
        v = np.zeros(model.n_patches)
        for fb, H, (q, q_rat, rational) in zip(mesh.face_blocks, faces, plan):
            for mask, order in ((rational, q_rat), (~rational, q)):
                if not mask.any():
                    continue
                g, w = gauss_legendre(order)
                Bs = bernstein(fb.degrees[0], g, derivatives=1)
                Bt = bernstein(fb.degrees[1], g, derivatives=1)
                h = H[mask]
                val = np.einsum("ia,jb,fabc->fijc", Bs[0], Bt[0], h, optimize=True)
                ds = np.einsum("ia,jb,fabc->fijc", Bs[1], Bt[0], h, optimize=True)
                dt = np.einsum("ia,jb,fabc->fijc", Bs[0], Bt[1], h, optimize=True)
                x = val[..., :3] / val[..., 3:]
                xs = (ds[..., :3] - x * ds[..., 3:]) / val[..., 3:]
                xt = (dt[..., :3] - x * dt[..., 3:]) / val[..., 3:]
                flux = np.einsum("fijc,fijc,i,j->f", x, np.cross(xs, xt), w, w)
                np.add.at(v, fb.patch[mask], flux * fb.sign[mask] / 3.0)
        t2 = time.perf_counter()
        t_ext += t1 - t0
        t_vol += t2 - t1
        vols.append(np.abs(v).sum())
    return t_ext / n_frames, t_vol / n_frames, vols


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", default="aorta")
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("--baseline-frames", type=int, default=5)
    args = ap.parse_args(argv)

    import numba

    from igavox.demos import build
    from igavox.info import summarize
    from igavox.model import Model

    t0 = time.perf_counter()
    import igavox.spline._kernels  # noqa: F401  (numba cache load, counted apart)
    t_import = time.perf_counter() - t0

    t0 = time.perf_counter()
    model = build(args.demo)
    t_build = time.perf_counter() - t0
    if args.frames:
        model = Model(patches=model.patches, control_points=model.frames[:args.frames],
                      times=model.times[:args.frames],
                      fields=[dataclasses.replace(f, values=f.values[:args.frames])
                              for f in model.fields.values()],
                      source=model.source)
    t0 = time.perf_counter()
    summary = summarize(model)
    t_info = time.perf_counter() - t0
    rss_after_info = _rss_mb()

    nb = min(args.baseline_frames, model.n_frames)
    base_ext, base_vol, base_vols = _baseline(model, nb)
    T = model.n_frames
    per = {k: v / T for k, v in summary.timings.items() if k not in ("topology", "fields")}
    out = {
        "benchmark": "load_info", **describe(),
        "demo": args.demo,
        "machine": {"cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                    "python": platform.python_version(), "numpy": np.__version__},
        "model": {"patches": model.n_patches, "control_points": model.n_control_points,
                  "elements": model.n_elements, "faces": summary.n_faces, "frames": T},
        "seconds": {"import_kernels": t_import, "build_demo": t_build, "info_total": t_info,
                    **{f"info_{k}": v for k, v in summary.timings.items()},
                    "load_extract_info": t_build + t_info},
        "seconds_per_frame": per,
        "peak_rss_mb": rss_after_info,
        "baseline_same_process": {
            "frames": nb, "scipy_extract_s_per_frame": base_ext,
            "numpy_volume_s_per_frame": base_vol,
            "ratio_extract_baseline_over_igavox": base_ext / per["extract"],
            "ratio_volume_baseline_over_igavox": base_vol / per["volume"],
            "max_volume_difference": float(np.max(np.abs(np.asarray(base_vols)
                                                         - summary.volumes[:nb]))),
        },
        "targets": {"load_extract_info_s": 10.0, "peak_rss_mb": 2048},
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
