"""Offline renderer vs VTK's CPU ray caster (vtkFixedPointVolumeRayCastMapper), same run.

    igavox voxelize demo:heart -r 256 --frames 0:2 -o /tmp/heart256.zarr   # once
    python benchmarks/render.py [--store /tmp/heart256.zarr] [--frame 1] [--repeat 3]
                                [--threads N] [--sizes 1920x1080,800x600]

Both render the same volume (the default view's field of the frame), image
size, camera, sample distance (the view's step in voxels times the voxel
size) and transfer function (igavox's 256-row table given to VTK as 256
colour and opacity points, opacity unit distance = one voxel).  VTK has no
NaN: outside voxels get a value below the range whose opacity is 0.  Printed
as JSON: milliseconds per frame (median of ``--repeat``), for igavox with the
frame's preparation (occupancy blocks) and for VTK with new data each frame
(its conversion to 16 bit included) and re-rendering unchanged data; the
ratio; the mean absolute difference of the two images; what it ran on.
The renderers take turns in each repeat (igavox, VTK new data, VTK same
data), so that on a shared machine both see the same load; each time also
has the process CPU time (all threads), and ``--threads 1`` gives both
renderers one thread (CPU cost per frame, less sensitive to other jobs).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402  (what it ran on, the calibration kernel)

import numpy as np


def machine() -> dict:
    import numba
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith(
                "model name"))
    except (OSError, StopIteration):
        pass
    from numba.np.ufunc import parallel
    return {"cpu": cpu, "cores": os.cpu_count(), "numba": numba.__version__,
            "numba_threads": numba.get_num_threads(),
            "threading_layer": parallel._get_thread_layer_name() if hasattr(
                parallel, "_get_thread_layer_name") else numba.threading_layer(),
            "python": sys.version.split()[0], "platform": platform.platform()}


def vtk_setup(field, grid, spec, tf, size):
    import vtk
    from vtk.util import numpy_support as ns
    vmin, vmax = tf.vmin, tf.vmax
    below = vmin - 0.01 * (vmax - vmin)
    vol = np.where(np.isnan(field), below, field).astype(np.float32)
    img = vtk.vtkImageData()
    Z, Y, X = vol.shape
    img.SetDimensions(X, Y, Z)
    h = grid.spacing
    img.SetSpacing(h, h, h)
    img.SetOrigin(*(np.asarray(grid.origin) + h / 2))   # point data at voxel centres
    arr = ns.numpy_to_vtk(vol.ravel(), deep=True)
    img.GetPointData().SetScalars(arr)
    ctf, otf = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    otf.AddPoint(below, 0.0)
    for i in range(256):
        v = vmin + i / 255 * (vmax - vmin)
        r, g, b, a = (float(c) for c in tf.table[i])
        ctf.AddRGBPoint(v, r, g, b)
        otf.AddPoint(v, a)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetInterpolationTypeToLinear()
    prop.SetScalarOpacityUnitDistance(h)
    prop.SetShade(bool(spec.shading.enabled))
    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetSampleDistance(spec.step * h)
    mapper.SetImageSampleDistance(1.0)
    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)
    ren = vtk.vtkRenderer()
    ren.AddVolume(volume)
    ren.SetBackground(*spec.background)
    cam = ren.GetActiveCamera()
    cam.SetPosition(*spec.camera.position)
    cam.SetFocalPoint(*spec.camera.focal_point)
    cam.SetViewUp(*spec.camera.up)
    cam.SetViewAngle(spec.camera.fov)
    if spec.camera.projection == "orthographic":
        cam.ParallelProjectionOn()
        cam.SetParallelScale(spec.camera.ortho_scale)
    ren.ResetCameraClippingRange()
    rw = vtk.vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.AddRenderer(ren)
    rw.SetSize(*size)

    def grab():
        w = vtk.vtkWindowToImageFilter()
        w.SetInput(rw)
        w.ReadFrontBufferOff()
        w.Update()
        out = ns.vtk_to_numpy(w.GetOutput().GetPointData().GetScalars())
        return out.reshape(size[1], size[0], -1)[::-1, :, :3]

    return rw, img, arr, grab


def _timed(fn):
    """(wall ms, process CPU ms) of one call: CPU over all threads of this process."""
    c, t = time.process_time(), time.perf_counter()
    fn()
    return (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3


def bench_size(store, spec, frame, size, repeat):
    from igavox.render import Renderer, to_rgb8
    from igavox.render.raycast import raycast
    from igavox.view import transfer_function
    buffers = {}
    r = Renderer(store, spec, size=size)
    s = r.spec
    t = time.perf_counter()
    data = store.read_frame(frame, fields=(s.field,))
    read_ms = (time.perf_counter() - t) * 1e3
    field = data["fields"][s.field]
    grid = store.spec.grid
    out = {}

    def ours():
        out["img"] = raycast(s, grid, field=field, size=size, buffers=buffers)

    ours()                                                    # warm (compile, buffers)
    tf = transfer_function(s)
    rw, vimg, arr, grab = vtk_setup(field, grid, s, tf, size)
    rw.Render()

    def vtk_new():
        arr.Modified()
        vimg.Modified()
        rw.Render()

    # interleaved, so that both renderers see the same load on a shared machine
    mine, fresh, steady = [], [], []
    for _ in range(repeat):
        mine.append(_timed(ours))
        fresh.append(_timed(vtk_new))
        steady.append(_timed(rw.Render))
    ours_rgb = to_rgb8(out["img"], s.background)
    vtk_rgb = grab()
    diff = np.abs(ours_rgb.astype(float) - vtk_rgb.astype(float))
    med = statistics.median

    def wall(x):
        return med(w for w, _ in x)

    def cpu(x):
        return med(c for _, c in x)

    return {"size": f"{size[0]}x{size[1]}", "igavox_ms": round(wall(mine), 1),
            "igavox_ms_all": [round(w, 1) for w, _ in mine],
            "igavox_cpu_ms": round(cpu(mine), 1), "read_frame_ms": round(read_ms, 1),
            "vtk_new_data_ms": round(wall(fresh), 1),
            "vtk_new_data_ms_all": [round(w, 1) for w, _ in fresh],
            "vtk_new_data_cpu_ms": round(cpu(fresh), 1),
            "vtk_same_data_ms": round(wall(steady), 1),
            "vtk_same_data_cpu_ms": round(cpu(steady), 1),
            "speedup_vs_vtk_new_data": round(wall(fresh) / wall(mine), 2),
            "speedup_vs_vtk_same_data": round(wall(steady) / wall(mine), 2),
            "cpu_ratio_vtk_new_data": round(cpu(fresh) / cpu(mine), 2),
            "mean_abs_diff_vs_vtk_255": round(float(diff.mean()), 2),
            "pixels_within_8_255": round(float((diff.max(axis=2) <= 8).mean()), 3)}, \
        ours_rgb, vtk_rgb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="/tmp/heart256.zarr")
    ap.add_argument("--frame", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--view", default=None, help="view spec JSON (default: the default view)")
    ap.add_argument("--save", default=None, help="folder for the two images of each size")
    ap.add_argument("--threads", type=int, default=None,
                    help="threads for both renderers (default: numba's and VTK's defaults)")
    ap.add_argument("--sizes", default="1920x1080,800x600")
    args = ap.parse_args(argv)
    import vtk
    if args.threads:
        import numba
        numba.set_num_threads(args.threads)
        vtk.vtkMultiThreader.SetGlobalMaximumNumberOfThreads(args.threads)
    from igavox.store import VoxelStore
    from igavox.view import ViewSpec
    store = VoxelStore.open(args.store)
    spec = ViewSpec.from_json(args.view) if args.view else ViewSpec()
    spec = spec.replace(frame=args.frame)
    out = {"benchmark": "render", **describe(), "store": args.store, "grid": list(store.spec.grid.shape),
           "frame": args.frame, "machine": machine(), "vtk": vtk.vtkVersion.GetVTKVersion(),
           "results": []}
    sizes = [tuple(int(v) for v in x.split("x")) for x in args.sizes.split(",")]
    out["threads"] = {"numba": __import__("numba").get_num_threads(),
                      "vtk": vtk.vtkMultiThreader.GetGlobalMaximumNumberOfThreads() or
                      vtk.vtkMultiThreader.GetGlobalDefaultNumberOfThreads()}
    for size in sizes:
        res, a, b = bench_size(store, spec, args.frame, size, args.repeat)
        out["results"].append(res)
        if args.save:
            from PIL import Image
            os.makedirs(args.save, exist_ok=True)
            Image.fromarray(a).save(os.path.join(args.save, f"igavox_{res['size']}.png"))
            Image.fromarray(np.ascontiguousarray(b)).save(
                os.path.join(args.save, f"vtk_{res['size']}.png"))
    from igavox.view import resolve
    out["view"] = resolve(spec, store, size=(1920, 1080)).to_dict()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
