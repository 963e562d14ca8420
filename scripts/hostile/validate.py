"""Independent readers of every output, compared with the store read by plain zarr.

Each validator returns None when the output is right, else one line saying
what is wrong.  The store is read with zarr itself (not igavox), pictures
with Pillow, movies with imageio-ffmpeg, VTK files with vtk, VTKHDF with
h5py, NRRD with pynrrd, raw with NumPy.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

LABELS = "labels/patches/0"


def _quiet_vtk():
    """VTK readers print their errors to stderr; the validators report them instead."""
    import vtk
    vtk.vtkObject.GlobalWarningDisplayOff()
    return vtk


def read_store(path) -> dict:
    """spec, times, done frames and every array (T, Z, Y, X) of a store, by zarr."""
    import zarr
    g = zarr.open_group(str(path), mode="r")
    meta = dict(g.attrs)["igavox"]
    spec = meta["spec"]
    arrays = {"labels": np.asarray(g[LABELS][...])}
    # fields added later by `fields add` are listed beside the spec's
    for f in list(spec["fields"]) + list(meta.get("added_fields") or []):
        arrays[f["name"]] = np.asarray(g["fields/" + f["name"]][...]).astype(np.float32)
    return {"spec": spec, "times": spec["times"], "arrays": arrays,
            "done": [r is not None for r in meta["frames"]],
            "shape": arrays["labels"].shape}


def selected(spec_text: str | None, n: int) -> list[int]:
    """The frames a --frames text selects, with Python's slice meaning."""
    if not spec_text:
        return list(range(n))
    parts = [int(p) if p.strip() else None for p in spec_text.split(":")]
    if len(parts) == 1:
        i = parts[0]
        return [list(range(n))[i]]
    return list(range(n))[slice(*parts)]


def same(a: np.ndarray, b: np.ndarray, what: str) -> str | None:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return f"{what}: shape {list(a.shape)}, the store has {list(b.shape)}"
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        na, nb = np.isnan(a.astype(np.float64)), np.isnan(b.astype(np.float64))
        if not np.array_equal(na, nb):
            return f"{what}: NaN pattern differs from the store ({int((na != nb).sum())} voxels)"
        if not np.array_equal(a[~na].astype(np.float32), b[~nb].astype(np.float32)):
            d = np.abs(a[~na].astype(np.float64) - b[~nb].astype(np.float64)).max()
            return f"{what}: values differ from the store (max |diff| {d:.3g})"
        return None
    if not np.array_equal(a, b):
        return f"{what}: {int((a != b).sum())} voxels differ from the store"
    return None


def _names(store, fields, labels):
    if not fields and not labels:
        return list(store["arrays"])
    return list(fields) + (["labels"] if labels else [])


# -- pictures and movies

def png(path, size=None) -> str | None:
    from PIL import Image
    p = Path(path)
    if not p.is_file():
        return f"{p.name} missing"
    with Image.open(p) as im:
        im.verify()
    with Image.open(p) as im:
        im.load()
        if size and tuple(im.size) != tuple(size):
            return f"{p.name}: {im.size[0]}x{im.size[1]}, asked {size[0]}x{size[1]}"
        a = np.asarray(im.convert("RGB"))
    return None if a.size else f"{p.name}: empty picture"


def gif(path, n, size=None) -> str | None:
    from PIL import Image
    p = Path(path)
    if not p.is_file():
        return f"{p.name} missing"
    with Image.open(p) as im:
        frames = getattr(im, "n_frames", 1)
        if size and tuple(im.size) != tuple(size):
            return f"{p.name}: {im.size[0]}x{im.size[1]}, asked {size[0]}x{size[1]}"
        for i in range(frames):
            im.seek(i)
            im.load()
    return None if frames == n else f"{p.name}: {frames} frames, expected {n}"


def mp4(path, n, size=None) -> str | None:
    import imageio_ffmpeg
    p = Path(path)
    if not p.is_file():
        return f"{p.name} missing"
    gen = imageio_ffmpeg.read_frames(str(p))
    meta = next(gen)
    count = sum(1 for _ in gen)
    if size and tuple(meta["size"]) != tuple(size):
        # codecs round sizes to even numbers: that is said, not silent
        even = tuple(s + (s % 2) for s in size)
        if tuple(meta["size"]) not in (even, tuple(s - (s % 2) for s in size)):
            return f"{p.name}: {meta['size']}, asked {size}"
    return None if count == n else f"{p.name}: {count} frames decoded, expected {n}"


def folder(path, n, size=None) -> str | None:
    p = Path(path)
    pngs = sorted(f for f in p.glob("*.png") if not f.name.startswith("."))
    if len(pngs) != n:
        return f"{p.name}/: {len(pngs)} PNGs, expected {n}"
    for f in pngs:
        bad = png(f, size)
        if bad:
            return bad
    return None


# -- exports

def _check_frames(store, frames, times, what):
    want = [store["times"][i] for i in frames]
    if len(times) != len(want) or not np.allclose(times, want, rtol=0, atol=1e-12):
        return f"{what}: times {list(times)[:5]}, expected those of frames {frames[:5]}"
    return None


def vti(base, store, frames, fields=(), labels=False) -> str | None:
    vtk = _quiet_vtk()
    from vtk.util.numpy_support import vtk_to_numpy
    pvd = Path(str(base) + ".pvd")
    if not pvd.is_file():
        return f"{pvd.name} missing"
    sets = ET.parse(pvd).getroot().iter("DataSet")
    items = [(float(d.get("timestep")), pvd.parent / d.get("file")) for d in sets]
    bad = _check_frames(store, frames, [t for t, _ in items], pvd.name)
    if bad:
        return bad
    Z, Y, X = store["shape"][1:]
    for fr, (_, f) in zip(frames, items):
        r = vtk.vtkXMLImageDataReader()
        r.SetFileName(str(f))
        r.Update()
        img = r.GetOutput()
        if img.GetNumberOfCells() != X * Y * Z:
            return f"{f.name}: {img.GetNumberOfCells()} cells, expected {X * Y * Z}"
        if not np.allclose(img.GetSpacing(), [store["spec"]["grid"]["spacing"]] * 3):
            return f"{f.name}: spacing {img.GetSpacing()}"
        cd = img.GetCellData()
        for name in _names(store, fields, labels):
            arr = cd.GetArray(name)
            if arr is None:
                return f"{f.name}: no array {name}"
            bad = same(vtk_to_numpy(arr).reshape(Z, Y, X), store["arrays"][name][fr],
                       f"{f.name} {name}")
            if bad:
                return bad
    return None


def vtkhdf(path, store, frames, fields=(), labels=False) -> str | None:
    import h5py
    p = Path(path)
    if not p.is_file():
        return f"{p.name} missing"
    with h5py.File(p, "r") as h:
        root = h["VTKHDF"]
        bad = _check_frames(store, frames, root["Steps/Values"][()], p.name)
        if bad:
            return bad
        for name in _names(store, fields, labels):
            if name not in root["CellData"]:
                return f"{p.name}: no CellData/{name}"
            bad = same(root["CellData"][name][()], store["arrays"][name][frames],
                       f"{p.name} {name}")
            if bad:
                return bad
        ghost = root["CellData/vtkGhostType"][()]
        inside = store["arrays"]["labels"][frames] > 0
        if not np.array_equal(ghost == 0, inside):
            return f"{p.name}: vtkGhostType does not hide exactly the outside voxels"
    vtk = _quiet_vtk()
    r = vtk.vtkHDFReader()
    r.SetFileName(str(p))
    r.Update()
    if r.GetOutput().GetNumberOfCells() != int(np.prod(store["shape"][1:])):
        return f"{p.name}: vtkHDFReader reads {r.GetOutput().GetNumberOfCells()} cells"
    return None


def nrrd(folder_, store, frames, fields=(), labels=False, layout="frames") -> str | None:
    import nrrd as pynrrd
    d = Path(folder_)
    if not d.is_dir():
        return f"{d.name}/ missing"
    for name in _names(store, fields, labels):
        if layout == "4d":
            f = d / f"{name}.nrrd"
            if not f.is_file():
                return f"{f.name} missing"
            data, head = pynrrd.read(str(f))
            bad = _check_frames(store, frames, json.loads(head["igavox_times"]), f.name)
            bad = bad or same(np.transpose(data, (3, 2, 1, 0)), store["arrays"][name][frames],
                              f"{f.name}")
            if bad:
                return bad
            continue
        files = sorted(d.glob(f"{name}_*.nrrd"))
        if len(files) != len(frames):
            return f"{d.name}/: {len(files)} {name} files, expected {len(frames)}"
        for fr, f in zip(frames, files):
            data, head = pynrrd.read(str(f))
            if abs(float(head["igavox_time"]) - store["times"][fr]) > 1e-12:
                return f"{f.name}: time {head['igavox_time']}, frame {fr} is {store['times'][fr]}"
            bad = same(np.transpose(data, (2, 1, 0)), store["arrays"][name][fr], f.name)
            if bad:
                return bad
    return None


def raw(base, store, frames, fields=(), labels=False) -> str | None:
    j = Path(str(base) + ".json")
    if not j.is_file():
        return f"{j.name} missing"
    head = json.loads(j.read_text())
    bad = _check_frames(store, frames, head["times"], j.name)
    if bad:
        return bad
    names = {a["name"]: a for a in head["arrays"]}
    for name in _names(store, fields, labels):
        if name not in names:
            return f"{j.name}: no array {name}"
        a = names[name]
        f = j.parent / a["file"]
        data = np.fromfile(f, dtype=a["dtype"])
        want = store["arrays"][name][frames]
        if data.size != want.size:
            return f"{f.name}: {data.size} values, expected {want.size}"
        bad = same(data.reshape(want.shape), want, f.name)
        if bad:
            return bad
    return None


def mesh(path, n_frames) -> str | None:
    """An export-mesh output read back by vtk: cells, finite points, frames."""
    vtk = _quiet_vtk()
    p = Path(path)
    if p.suffix == ".vtkhdf":
        if not p.is_file():
            return f"{p.name} missing"
        r = vtk.vtkHDFReader()
        r.SetFileName(str(p))
        r.Update()
        steps = r.GetNumberOfSteps()
        if steps != n_frames:
            return f"{p.name}: {steps} steps, expected {n_frames}"
        out = r.GetOutput()
        files = []
    else:
        pvd = p.with_suffix(".pvd")
        if not pvd.is_file():
            return f"{pvd.name} missing"
        files = [pvd.parent / d.get("file") for d in ET.parse(pvd).getroot().iter("DataSet")]
        if len(files) != n_frames:
            return f"{pvd.name}: {len(files)} frames, expected {n_frames}"
        r = vtk.vtkXMLUnstructuredGridReader()
        r.SetFileName(str(files[-1]))
        r.Update()
        out = r.GetOutput()
    if out.GetNumberOfCells() == 0:
        return f"{p.name}: no cells"
    from vtk.util.numpy_support import vtk_to_numpy
    pts = vtk_to_numpy(out.GetPoints().GetData())
    if not np.isfinite(pts).all():
        return f"{p.name}: non-finite points"
    return None


def igv(path, n_frames=None) -> str | None:
    """A native model written by convert/demo, read back with h5py."""
    import h5py
    p = Path(path)
    if not p.is_file():
        return f"{p.name} missing"
    with h5py.File(p, "r") as h:
        if h.attrs.get("igavox_format") != "igavox-model":
            return f"{p.name}: not an igavox model"
        cp = h["control_points"][()]
        if not np.isfinite(cp).all():
            return f"{p.name}: non-finite control points"
        if n_frames is not None and cp.shape[0] != n_frames:
            return f"{p.name}: {cp.shape[0]} frames, expected {n_frames}"
    return None


def no_partial(folder_) -> str | None:
    """Temporaries left behind (``*.partial``, ``*.tmp*``) in a folder."""
    left = [f for f in os.listdir(folder_) if ".partial" in f or ".tmp" in f]
    return f"left temporaries {left[:3]}" if left else None
