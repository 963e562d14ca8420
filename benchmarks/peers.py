"""The ParaView route vs igavox's exact voxelizer, same run, same models, same grids.

    python benchmarks/peers.py [--budget 45] [--quick]

What a ParaView user does today to get a voxel frame of an IGA model, done
with VTK itself (ParaView's filter is vtkResampleToImage):

* ``bezier``: the model as VTK Bézier hexahedra (``igavox export-mesh``'s
  cells: rational, the exact geometry) resampled onto the image;
* ``linear``: every Bézier element sampled at ``(m+1)^3`` parametric points
  and split into ``m^3`` linear hexahedra (what a solver's "refined output"
  gives), resampled the same way.

The image is igavox's grid: points at igavox's voxel centres.  Each route is
timed and compared with igavox's ``exact`` mode (``igavox.voxelize``, timed
in the same run): voxels classified inside/outside differently (VTK's
``vtkValidPointMask`` vs igavox's labels), and field errors (max / mean
absolute, on voxels both call inside) of a model field and of the field
``x`` = the control points' x coordinate, whose exact value is the voxel
centre's x (an analytic truth that also checks igavox).

Bounded work: vtkResampleToImage on Bézier cells costs seconds per slice,
so a route whose full grid would exceed ``--budget`` seconds samples every
``s``-th z-slice only (a pilot of a few slices picks ``s``); the JSON says
so (``z_stride``, ``slices``) and gives the measured time and the time
scaled to the full grid (``seconds_full``).  Accuracy is counted on the
slices sampled (igavox's labels at the same slices).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

os.environ.setdefault("VTK_SMP_BACKEND_IN_USE", "STDThread")

import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GISMO = os.path.join(os.path.dirname(ROOT), "shared", "data", "gismo", "hist2014",
                     "horseshoe.xml")


def machine() -> dict:
    import numba
    import vtk
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh
                       if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "numba": numba.__version__,
            "numba_threads": numba.get_num_threads(), "vtk": vtk.vtkVersion.GetVTKVersion(),
            "vtk_smp_backend": os.environ.get("VTK_SMP_BACKEND_IN_USE"),
            "python": sys.version.split()[0], "platform": platform.platform()}


class _XFrames:
    """Frame source of the field ``x``: the control points' x coordinates."""

    def __init__(self, model):
        self.model = model

    def __len__(self):
        return self.model.n_frames

    def __getitem__(self, t):
        return np.asarray(self.model.control_points(t))[:, :1]


def with_x_field(model):
    """The model plus the control-point field ``x`` (exact value: the point's x)."""
    from igavox.model import Field, Model
    x = Field(name="x", kind="scalar", location="control_points", values=_XFrames(model))
    return Model(patches=model.patches, control_points=model.frames, times=model.times,
                 fields=list(model.fields.values()) + [x], source=model.source,
                 metadata=model.metadata, validate=False)


# ------------------------------------------------------------------ VTK routes
def linear_mesh(model, mesh, t, m, fields):
    """Each Bézier element sampled at (m+1)^3 points, split into m^3 VTK_HEXAHEDRON."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkUnstructuredGrid
    cols = [np.asarray(model.fields[f].frame(t), np.float64) for f in fields]
    fr = mesh.extract(model.control_points(t), np.hstack(cols))
    s = np.linspace(0.0, 1.0, m + 1)
    pts, vals = [], []
    for b, blk in enumerate(mesh.blocks):
        H = fr.elements[b]                         # (E, p+1, q+1, r+1, 4 + C) homogeneous
        B = [np.array([[math.comb(p, a) * x ** a * (1 - x) ** (p - a) for a in range(p + 1)]
                       for x in s]) for p in blk.degrees]
        S = np.einsum("ia,jb,kc,eabcx->eijkx", *B, H, optimize=True)
        S = S[..., [0, 1, 2] + list(range(4, S.shape[-1]))] / S[..., 3:4]
        pts.append(S[..., :3].reshape(-1, 3))
        vals.append(S[..., 3:].reshape(-1, S.shape[-1] - 3))
    pts, vals = np.concatenate(pts), np.concatenate(vals)
    n = m + 1
    E = len(pts) // n ** 3
    i, j, k = np.meshgrid(np.arange(m), np.arange(m), np.arange(m), indexing="ij")
    corner = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1),
              (0, 1, 1)]                           # VTK_HEXAHEDRON order in (u, v, w)
    local = np.stack([((i + a) * n + (j + b)) * n + (k + c) for a, b, c in corner], -1)
    conn = (np.arange(E)[:, None, None] * n ** 3 + local.reshape(1, -1, 8)).reshape(-1)
    ug = vtkUnstructuredGrid()
    vp = vtkPoints()
    vp.SetData(numpy_to_vtk(np.ascontiguousarray(pts), deep=True))
    ug.SetPoints(vp)
    cells = vtkCellArray()
    n_cells = len(conn) // 8
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 8 * n_cells + 1, 8, dtype=np.int64),
                                          deep=True),
                  numpy_to_vtkIdTypeArray(conn.astype(np.int64), deep=True))
    ug.SetCells(numpy_to_vtk(np.full(n_cells, 12, np.uint8), deep=True), cells)
    for c, name in enumerate(fields):
        a = numpy_to_vtk(np.ascontiguousarray(vals[:, c]), deep=True)
        a.SetName(name)
        ug.GetPointData().AddArray(a)
    return ug


def bezier_mesh(model, mesh, t):
    from igavox.export.mesh import bezier_frame, to_vtk
    return to_vtk(bezier_frame(model, mesh, t))


def resample(ug, grid, stride, fields, start=0, count=None):
    """vtkResampleToImage at igavox's voxel centres of z-slices ``start::stride``
    (``count`` of them, default all)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkFiltersCore import vtkResampleToImage
    X, Y, Z = grid.shape
    h = grid.spacing
    c0 = np.asarray(grid.origin) + 0.5 * h
    nz = len(range(start, Z, stride)) if count is None else count
    r = vtkResampleToImage()
    r.SetInputDataObject(ug)
    r.SetUseInputBounds(False)
    r.SetSamplingBounds(c0[0], c0[0] + (X - 1) * h, c0[1], c0[1] + (Y - 1) * h,
                        c0[2] + start * h, c0[2] + (start + (nz - 1) * stride) * h)
    r.SetSamplingDimensions(X, Y, nz)
    t0 = time.perf_counter()
    r.Update()
    seconds = time.perf_counter() - t0
    pd = r.GetOutput().GetPointData()
    mask = vtk_to_numpy(pd.GetArray("vtkValidPointMask")).reshape(nz, Y, X) > 0
    vals = {f: vtk_to_numpy(pd.GetArray(f)).reshape(nz, Y, X) for f in fields}
    return seconds, mask, vals


def compare(mask, vals, vf, grid, stride, field_map):
    """Misclassified voxels and field errors of a VTK route vs igavox's exact frame."""
    lab = vf.labels[::stride] > 0
    out = {"voxels": int(lab.size), "igavox_inside": int(lab.sum()),
           "vtk_inside": int(mask.sum()),
           "false_inside": int((mask & ~lab).sum()), "false_outside": int((~mask & lab).sum())}
    out["misclassified"] = out["false_inside"] + out["false_outside"]
    out["misclassified_of_inside"] = out["misclassified"] / max(out["igavox_inside"], 1)
    both = mask & lab
    out["both_inside"] = int(both.sum())
    X, Y, Z = grid.shape
    xc = (np.asarray(grid.origin)[0] + (np.arange(X) + 0.5) * grid.spacing)[None, None, :]
    errs = {}
    for vtk_name, iga_name in field_map.items():
        ref = vf.fields[iga_name][::stride].astype(np.float64)
        e = np.abs(vals[vtk_name] - ref)[both]
        rng = float(np.nanmax(ref) - np.nanmin(ref)) if np.isfinite(ref).any() else 0.0
        errs[vtk_name] = {"max_abs": float(e.max()) if e.size else None,
                          "mean_abs": float(e.mean()) if e.size else None,
                          "igavox_range": rng}
        if vtk_name == "x":   # against the analytic value too
            xx = np.broadcast_to(xc, ref.shape)
            errs["x"]["vtk_vs_analytic_max"] = float(np.abs(vals["x"] - xx)[both].max()) \
                if both.any() else None
            errs["x"]["igavox_vs_analytic_max"] = float(np.nanmax(np.abs(ref - xx)[lab]))
    out["fields"] = errs
    return out


def run_route(route, model, mesh, t, vox, vf, *, m, budget, fields, field_map):
    t0 = time.perf_counter()
    ug = bezier_mesh(model, mesh, t) if route == "bezier" else \
        linear_mesh(model, mesh, t, m, fields)
    prep = time.perf_counter() - t0
    Z = vox.grid.shape[2]
    res = {"route": route, "cells": ug.GetNumberOfCells(), "points": ug.GetNumberOfPoints(),
           "mesh_seconds": prep}
    if route == "linear":
        res["subdivisions"] = m
    # pilot: two slices through the middle of the model, to choose the stride
    tp, _, _ = resample(ug, vox.grid, 1, fields, start=Z // 2, count=2)
    per_slice = tp / 2
    stride = max(1, math.ceil(per_slice * Z / budget))
    seconds, mask, vals = resample(ug, vox.grid, stride, fields)
    n = len(range(0, Z, stride))
    res.update(z_stride=stride, slices=n, of_slices=Z, seconds=seconds,
               seconds_full=seconds * Z / n, pilot_seconds=tp,
               reduced=(f"every {stride}th z-slice ({n} of {Z}); seconds_full scales the "
                        "measured time by the slice count" if stride > 1 else "none"))
    res.update(compare(mask, vals, vf, vox.grid, stride, field_map))
    return res


def igavox_frame(model, t, resolution, fields, repeat):
    from igavox.voxelize.voxelizer import Voxelizer
    from igavox.voxelize.options import VoxelizeOptions
    t0 = time.perf_counter()
    vox = Voxelizer(model, VoxelizeOptions(resolution=resolution, fields=fields),
                    frames=[t])
    setup = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        vf = vox.frame(t)
        times.append(time.perf_counter() - t0)
    return vox, vf, {"setup_seconds": setup, "frame_seconds": min(times),
                     "frame_seconds_all": times, "grid": list(vox.grid.shape),
            "spacing": vox.grid.spacing,
                     "inside_voxels": int((vf.labels > 0).sum()),
                     "parity_defects": vf.stats["parity_defects"]}


def case(name, model, t, resolution, routes, *, field, budget, repeat):
    from igavox.spline.extraction import BezierMesh
    model = with_x_field(model)
    fields = list(dict.fromkeys([field, "x"]))   # a model without fields: x only
    vox, vf, iga = igavox_frame(model, t, resolution, tuple(fields), repeat)
    field_map = {f: p.name for f, p in zip(fields, vox.plans)}
    mesh = BezierMesh(model)
    out = {"model": name, "frame": t, "resolution": resolution, "elements": model.n_elements,
           "field": field, "igavox": iga, "routes": []}
    for route, m in routes:
        r = run_route(route, model, mesh, t, vox, vf, m=m, budget=budget,
                      fields=fields, field_map=field_map)
        r["time_ratio_vs_igavox_frame"] = r["seconds_full"] / iga["frame_seconds"]
        r["time_ratio_vs_igavox_setup_and_frame"] = r["seconds_full"] / (
            iga["frame_seconds"] + iga["setup_seconds"])
        out["routes"].append(r)
        print(f"# {name} {resolution}R {route}{'' if m is None else f' m={m}'}: "
              f"{r['seconds_full']:.1f} s ({r['reduced']}), misclassified "
              f"{r['misclassified']} of {r['igavox_inside']} inside, {field} max err "
              f"{r['fields'][field]['max_abs']}", file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=float, default=45.0,
                    help="seconds per VTK resample before z-slices are skipped")
    ap.add_argument("--repeat", type=int, default=2, help="igavox frame repeats (min)")
    ap.add_argument("--quick", action="store_true", help="heart at 64R only (a smoke run)")
    args = ap.parse_args(argv)
    import igavox
    from igavox.demos import build
    t_all = time.perf_counter()
    heart = build("heart")
    B, L = ("bezier", None), ("linear", 8)
    if args.quick:
        cases = [("demo:heart", heart, 50, 64, [B, ("linear", 4)], "transmural")]
    else:
        aorta = build("aorta")
        cases = [
            ("demo:heart", heart, 50, 128, [B, ("linear", 4), L], "transmural"),
            ("demo:heart", heart, 50, 256, [L], "transmural"),
            ("demo:aorta", aorta, 0, 128, [B, ("linear", 2)], "pressure"),
            ("gismo:hist2014/horseshoe.xml", igavox.load(GISMO), 0, 128,
             [B, ("linear", 4), L], "x"),
        ]
    results = []
    for name, model, t, res, routes, field in cases:
        results.append(case(name, model, t, res, routes, field=field, budget=args.budget,
                            repeat=args.repeat))
    print(json.dumps({"benchmark": "peers", "command": "python benchmarks/peers.py"
                      + (" --quick" if args.quick else ""), "budget_seconds": args.budget,
                      "machine": machine(), "cases": results,
                      "total_seconds": time.perf_counter() - t_all}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
