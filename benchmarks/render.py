"""Offline renderer vs VTK's CPU ray caster (vtkFixedPointVolumeRayCastMapper), same run.

    igavox voxelize demo:heart -r 256 --frames 0:2 -o /tmp/heart256.zarr   # once
    python benchmarks/render.py [--store /tmp/heart256.zarr] [--frame 1] [--repeat 3]

Both render the same volume (the default view's field of the frame), image
size, camera, sample distance (the view's step in voxels times the voxel
size) and transfer function (igavox's 256-row table given to VTK as 256
colour and opacity points, opacity unit distance = one voxel).  VTK has no
NaN: outside voxels get a value below the range whose opacity is 0.  Printed
as JSON: milliseconds per frame (median of ``--repeat``), for igavox with the
frame's preparation (occupancy blocks) and for VTK with new data each frame
(its conversion to 16 bit included) and re-rendering unchanged data; the
ratio; the mean absolute difference of the two images; what it ran on.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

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


def bench_size(store, spec, frame, size, repeat):
    from igavox.render import Renderer, to_rgb8
    buffers = {}
    from igavox.view import transfer_function
    r = Renderer(store, spec, size=size)
    s = r.spec
    t = time.perf_counter()
    data = store.read_frame(frame, fields=(s.field,))
    read_ms = (time.perf_counter() - t) * 1e3
    field = data["fields"][s.field]
    from igavox.render.raycast import raycast
    raycast(s, store.spec.grid, field=field, size=size, buffers=buffers)          # warm (compile)
    ours = []
    for _ in range(repeat):
        t = time.perf_counter()
        img = raycast(s, store.spec.grid, field=field, size=size, buffers=buffers)
        ours.append((time.perf_counter() - t) * 1e3)
    ours_rgb = to_rgb8(img, s.background)
    tf = transfer_function(s)
    rw, vimg, arr, grab = vtk_setup(field, store.spec.grid, s, tf, size)
    rw.Render()
    fresh, steady = [], []
    for _ in range(repeat):
        arr.Modified()
        vimg.Modified()
        t = time.perf_counter()
        rw.Render()
        fresh.append((time.perf_counter() - t) * 1e3)
    for _ in range(repeat):
        t = time.perf_counter()
        rw.Render()
        steady.append((time.perf_counter() - t) * 1e3)
    vtk_rgb = grab()
    diff = np.abs(ours_rgb.astype(float) - vtk_rgb.astype(float))
    med = statistics.median
    return {"size": f"{size[0]}x{size[1]}", "igavox_ms": round(med(ours), 1),
            "igavox_ms_all": [round(x, 1) for x in ours], "read_frame_ms": round(read_ms, 1),
            "vtk_new_data_ms": round(med(fresh), 1),
            "vtk_new_data_ms_all": [round(x, 1) for x in fresh],
            "vtk_same_data_ms": round(med(steady), 1),
            "speedup_vs_vtk_new_data": round(med(fresh) / med(ours), 2),
            "speedup_vs_vtk_same_data": round(med(steady) / med(ours), 2),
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
    args = ap.parse_args(argv)
    import vtk
    from igavox.store import VoxelStore
    from igavox.view import ViewSpec
    store = VoxelStore.open(args.store)
    spec = ViewSpec.from_json(args.view) if args.view else ViewSpec()
    spec = spec.replace(frame=args.frame)
    out = {"benchmark": "render", "store": args.store, "grid": list(store.spec.grid.shape),
           "frame": args.frame, "machine": machine(), "vtk": vtk.vtkVersion.GetVTKVersion(),
           "results": []}
    for size in ((1920, 1080), (800, 600)):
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
