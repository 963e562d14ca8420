"""Helper of tests/test_cuda.py, run under ``NUMBA_ENABLE_CUDASIM=1``.

    python tests/_cuda_sim.py frames [SIGS.pkl] | stores DIR

``frames``: the CPU and CUDA backends on a cube, the twisted bar and the heart
at 16R, every interp mode, --store-xi: labels, flags and statistics must be
identical, fields and xi equal within float tolerance, NaN in the same voxels; with ``SIGS.pkl`` the argument types of every
kernel launch are saved for ``tests/_cuda_ptx.py compile``.
``stores DIR``: the heart at 12R over 4 frames, ``run_voxelize`` with the CUDA backend in sequential and batch
mode (frames in flight through the output slots), a store resumed across
backends, each compared with a CPU store.  Prints one JSON line of what was
compared; any mismatch raises (exit code 1).
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

assert os.environ.get("NUMBA_ENABLE_CUDASIM") == "1"

SHARED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data")
CASES = [("cube", 8, "exact"), ("twisted_bar", 12, "exact"), ("heart", 16, "exact"),
         ("heart", 16, "nearest"), ("heart", 16, "shepard"),
         # rational, and folded: the fold check's subdivision of doubtful elements
         # fetches their nets from the device
         ("folded_cube", 10, "exact")]
if os.path.isdir(SHARED):      # a real folded NURBS volume, where the data are present
    CASES.append(("gismo:hist2014/tensorBSpline.xml", 10, "exact"))


def folded_cube():
    """A rational triquadratic cube whose centre control point lies past the face
    x = 1: det J changes sign inside the patch (patch 0 folds)."""
    import igavox
    k = np.array([0, 0, 0, 1, 1, 1.0])
    g = np.stack(np.meshgrid([0, .5, 1.], [0, .5, 1.], [0, .5, 1.], indexing="ij"), -1)
    g = g.reshape(-1, 3).copy()
    g[13] = [3.0, 0.5, 0.5]
    w = np.ones((3, 3, 3))
    w[1, 1, 1] = 1.5
    return igavox.Model(patches=[igavox.Patch(degrees=(2, 2, 2), knots=(k, k, k), weights=w)],
                        control_points=g[None], source="folded cube")


def _model(name):
    from igavox.demos import build
    if name == "folded_cube":
        return folded_cube()
    if not name.startswith("gismo:"):
        return build(name)
    from igavox.io import gismo
    return gismo.read(os.path.join(SHARED, "gismo", name.split(":", 1)[1]))


def compare_geometry(cpu, gpu, what):
    """The device's element nets and fold-check bounds against the CPU's, per element."""
    from igavox.spline.folds import element_bounds
    geo = gpu.rays.geometry
    nets, _ = cpu.elements.flat_nets(cpu.rays.bez)
    assert np.array_equal(geo.nets.copy_to_host(), nets), f"{what}: extracted nets differ"
    ref = np.stack(element_bounds(cpu.mesh, cpu.rays.bez))
    assert np.allclose(geo.h_bounds, ref, rtol=1e-12, atol=0), f"{what}: fold bounds differ"


def compare_frames(a, b, what):
    assert np.array_equal(a.labels, b.labels), f"{what}: labels differ"
    assert np.array_equal(a.flags, b.flags), f"{what}: flags differ"
    worst = 0.0
    for k in a.fields:
        x, y = a.fields[k], b.fields[k]
        assert np.array_equal(np.isnan(x), np.isnan(y)), f"{what}: NaN of {k} differ"
        m = ~np.isnan(x)
        scale = max(1.0, float(np.abs(x[m]).max(initial=0.0)))
        err = float(np.abs(x[m] - y[m]).max(initial=0.0)) / scale
        assert err <= 1e-6, f"{what}: {k} differs by {err:.3g} (relative)"
        worst = max(worst, err)
    if a.xi is not None:
        assert np.array_equal(np.isnan(a.xi), np.isnan(b.xi)), f"{what}: NaN of xi differ"
        worst = max(worst, float(np.nanmax(np.abs(a.xi - b.xi), initial=0.0)))
    sa = {k: v for k, v in a.stats.items() if k not in ("backend", "intersect")}
    sb = {k: v for k, v in b.stats.items() if k not in ("backend", "intersect")}
    assert sa == sb, f"{what}: statistics differ: {sa} vs {sb}"
    assert b.stats["backend"].startswith("cuda"), b.stats["backend"]
    return worst


def frames(sigs_path=None):
    sigs = None
    if sigs_path:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _cuda_ptx import install_recorder, save
        sigs = install_recorder()
    from igavox.voxelize.voxelizer import Voxelizer
    from igavox.voxelize.options import VoxelizeOptions
    out = []
    folded = []
    for demo, res, interp in CASES:
        m = _model(demo)
        o = VoxelizeOptions(resolution=res, interp=interp, store_xi=interp == "exact")
        cpu, gpu = Voxelizer(m, o), Voxelizer(m, o, backend="cuda")
        for t in (sorted({0, m.n_frames // 2}) if interp == "exact" else (m.n_frames // 3,)):
            a, b = cpu.frame(t), gpu.frame(t)
            err = compare_frames(a, b, f"{demo} {res}R {interp} frame {t}")
            compare_geometry(cpu, gpu, f"{demo} {res}R {interp} frame {t}")
            folded += b.stats["folded_patches"]
            out.append({"case": f"{demo}:{res}:{interp}:{t}", "inside": int(a.stats[
                "inside_voxels"]), "max_abs_diff": err})
    assert sum(c["inside"] for c in out) > 0
    # the folded cube's patch 0 folds, and tensorBSpline.xml's (tests/test_folds.py)
    assert folded == [0] * sum(c[0] in ("folded_cube", "gismo:hist2014/tensorBSpline.xml")
                               for c in CASES), folded
    n_sigs = save(sigs, sigs_path) if sigs is not None else 0
    print(json.dumps({"frames": out, "signatures": n_sigs}))


def stores(tmp):
    from igavox.demos import build
    from igavox.store import VoxelStore
    from igavox.voxelize.options import VoxelizeOptions
    from igavox.voxelize.jobs.run import run_voxelize
    m = build("heart", n_frames=4)
    o = VoxelizeOptions(resolution=12)
    frames = list(range(4))
    ref = os.path.join(tmp, "cpu.zarr")
    run_voxelize(m, ref, options=o, frames=frames)
    made = {}
    for mode in ("sequential", "batch"):
        p = os.path.join(tmp, f"cuda-{mode}.zarr")
        # batch: 100 kB of frames in flight -> a queue of 1 and 3 output slots, reused
        rep = run_voxelize(m, p, options=o, frames=frames, mode=mode, backend="cuda",
                           memory_limit=1e5)
        assert rep.backend.startswith("cuda") and rep.frames_written == 4, rep
        made[mode] = p
    # resumed across backends: interrupted after 2 frames on the CPU, finished on the GPU
    mixed = os.path.join(tmp, "mixed.zarr")
    try:
        run_voxelize(m, mixed, options=o, frames=frames, progress=_stop_after(2))
    except _Stop:
        pass
    rep = run_voxelize(m, mixed, options=o, frames=frames, backend="cuda")
    assert rep.frames_resumed == 2 and rep.frames_written == 2, rep
    made["resumed"] = mixed
    a = VoxelStore.open(ref)
    for what, p in made.items():
        b = VoxelStore.open(p)
        assert b.spec.parameters["backend"].startswith("cuda" if what != "resumed" else "cpu")
        for i in frames:
            fa, fb = a.read_frame(i), b.read_frame(i)
            assert np.array_equal(fa["labels"], fb["labels"]), f"{what}: labels of frame {i}"
            for name, x in fa["fields"].items():
                y = fb["fields"][name]
                assert np.array_equal(np.isnan(x), np.isnan(y)), f"{what} {name} {i}: NaN"
                assert np.allclose(x, y, equal_nan=True, rtol=1e-6, atol=1e-6), (what, name, i)
            ra, rb = a.attrs["frames"][i]["frame"], b.attrs["frames"][i]["frame"]
            assert ra["inside_voxels"] == rb["inside_voxels"] > 0, (what, i)
        backends = {b.attrs["frames"][i]["frame"]["backend"].split(":")[0] for i in frames}
        assert backends == ({"cpu", "cuda"} if what == "resumed" else {"cuda"}), backends
    print(json.dumps({"stores": sorted(made), "frames": len(frames)}))


class _Stop(Exception):
    pass


def _stop_after(n):
    """A progress callback that interrupts the run after ``n`` frames (as Ctrl-C would)."""
    def progress(done, total, per_frame):
        if done >= n:
            raise _Stop
    return progress


if __name__ == "__main__":
    if sys.argv[1] == "frames":
        frames(sys.argv[2] if len(sys.argv) > 2 else None)
    else:
        stores(sys.argv[2])
