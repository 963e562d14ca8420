"""Write the model's Bézier cells over time: ``.vtu`` per frame + ``.pvd``, or one VTKHDF.

``write_mesh(model, path, frames=...)``; the cells come from
:mod:`igavox.export.mesh`.  The VTKHDF file is a transient UnstructuredGrid
(VTKHDF 2, ``Steps``): the connectivity, types, degrees and ids are stored
once (every step reads them at offset 0), the points, weights and fields once
per frame.  Both outputs resume like the voxel exports.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import xml.etree.ElementTree as ET

import h5py
import numpy as np

from ..errors import IgavoxError
from ..output import GuardedFile, prepare_target, promote, target_lock, writing
from ._common import (ExportReport, Manifest, Ticker, atomic_file, check_target, check_vtk_xml,
                      refuse_foreign, require_utf8_name, vtk_write)
from .mesh import VTK_BEZIER_HEXAHEDRON, bezier_frame, to_vtk

__all__ = ["write_mesh"]


def _key(model, frames, fmt) -> dict:
    from ..model import model_checksum
    return {"format": fmt, "model": str(model.source), "checksum": model_checksum(model),
            "frames": list(frames)}


def _vtu(model, mesh, frames, path, overwrite, progress, units):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter
    pvd = path[:-4] + ".pvd" if path.endswith(".vtu") else path + ".pvd"
    folder = pvd[:-4]
    base = os.path.basename(folder)
    man_path = os.path.join(folder, ".igavox-export.json")
    require_utf8_name(base, pvd)
    check_target(folder, overwrite, man_path)
    refuse_foreign([pvd], man_path, os.path.dirname(os.path.abspath(folder)))
    os.makedirs(folder, exist_ok=True)
    man = Manifest(man_path, _key(model, frames, "vtu"), overwrite=overwrite, target=pvd,
                   root=os.path.dirname(os.path.abspath(folder)))
    names = [f"{base}_{t:05d}.vtu" for t in frames]
    skipped = sum(man.is_done(n) and os.path.exists(os.path.join(folder, n)) for n in names)
    tick, written, notes = Ticker(progress, len(frames), skipped), 0, ()
    for t, name in zip(frames, names):
        target = os.path.join(folder, name)
        if man.is_done(name) and os.path.exists(target):
            continue
        mf = bezier_frame(model, mesh, t)
        notes = mf.skipped
        w = vtkXMLUnstructuredGridWriter()
        w.SetInputData(to_vtk(mf, time=float(model.times[t]), units=units))
        w.SetDataModeToAppended()
        w.EncodeAppendedDataOff()
        w.SetCompressorTypeToZLib()
        vtk_write(w, target, ".vtu")
        man.mark(name, target)
        written += 1
        tick()
    root = ET.Element("VTKFile", type="Collection", version="1.0", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, name in zip(frames, names):
        ET.SubElement(coll, "DataSet", timestep=repr(float(model.times[t])), group="",
                      part="0", file=f"{base}/{name}")
    ET.indent(root)
    with atomic_file(pvd, check=check_vtk_xml) as tmp:
        ET.ElementTree(root).write(tmp, xml_declaration=True, encoding="utf-8")
    man.own(pvd)
    man.save(complete=True)
    files = (pvd,) + tuple(os.path.join(folder, n) for n in names)
    return pvd, files, written, skipped, notes


def _str_attr(group, name, value):
    group.attrs.create(name, np.bytes_(value.encode()),
                       dtype=h5py.string_dtype("ascii", max(1, len(value))))


def _hdf_create(f, mf, T, times, key, units):
    g = f.create_group("VTKHDF")
    g.attrs["Version"] = np.array((2, 2), np.int64)
    _str_attr(g, "Type", "UnstructuredGrid")
    P, E = len(mf.points), mf.n_cells
    # one part, one topology: every step reads the same part record, cells and
    # connectivity at offset 0, and its own points at PointOffsets
    g.create_dataset("NumberOfPoints", data=np.array([P], np.int64))
    g.create_dataset("NumberOfCells", data=np.array([E], np.int64))
    g.create_dataset("NumberOfConnectivityIds", data=np.array([P], np.int64))
    g.create_dataset("Types", data=np.full(E, VTK_BEZIER_HEXAHEDRON, np.uint8))
    g.create_dataset("Offsets", data=mf.offsets)
    g.create_dataset("Connectivity", data=np.arange(P, dtype=np.int64))
    g.create_dataset("Points", shape=(T * P, 3), dtype=np.float64, chunks=(P, 3))
    pd, cd = g.create_group("PointData"), g.create_group("CellData")
    pd.create_dataset("RationalWeights", shape=(T * P,), dtype=np.float64, chunks=(P,))
    for n, v in mf.point_data.items():
        shape = (T * P,) if v.shape[1] == 1 else (T * P, v.shape[1])
        pd.create_dataset(n, shape=shape, dtype=np.float64, chunks=(P,) + shape[1:])
    cd.create_dataset("HigherOrderDegrees", data=mf.degrees)
    cd.create_dataset("PatchId", data=mf.patch)
    cd.create_dataset("ElementId", data=mf.element)
    fd = g.create_group("FieldData")
    fd.create_dataset("TimeValue", data=np.asarray(times, np.float64)[:, None])
    fd.create_dataset("Units", data=np.array([f"{k}={v}".encode() for k, v in units.items()]
                                             or [b""], dtype=object),
                      dtype=h5py.string_dtype("ascii"))
    s = g.create_group("Steps")
    s.attrs["NSteps"] = np.int64(T)
    s.create_dataset("Values", data=np.asarray(times, np.float64))
    steps, zeros = np.arange(T, dtype=np.int64), np.zeros(T, np.int64)
    s.create_dataset("PartOffsets", data=zeros)
    s.create_dataset("NumberOfParts", data=np.ones(T, np.int64))
    s.create_dataset("PointOffsets", data=steps * P)
    s.create_dataset("CellOffsets", data=zeros[:, None])
    s.create_dataset("ConnectivityIdOffsets", data=zeros[:, None])
    po, co, fo = (s.create_group(k) for k in ("PointDataOffsets", "CellDataOffsets",
                                              "FieldDataOffsets"))
    for n in ["RationalWeights", *mf.point_data]:
        po.create_dataset(n, data=steps * P)
    for n in ("HigherOrderDegrees", "PatchId", "ElementId"):
        co.create_dataset(n, data=zeros)
    fo.create_dataset("TimeValue", data=steps)
    fo.create_dataset("Units", data=zeros)
    # (components, tuples) per step: vtkHDFReader reads one tuple a step without it
    fs = s.create_group("FieldDataSizes")
    for name in ("TimeValue", "Units"):
        n = len(fd[name]) if name == "Units" else 1
        fs.create_dataset(name, data=np.tile(np.array([[1, n]], np.int64), (T, 1)))
    ig = f.create_group("igavox")
    _str_attr(ig, "key", key)
    ig.attrs["done"] = np.int64(0)


def _finished(path: str, key: str, T: int) -> bool:
    """Whether ``path`` is this export, finished."""
    try:
        with h5py.File(path, "r") as f:
            k = f["igavox"].attrs["key"]
            return ((k.decode() if isinstance(k, bytes) else str(k)) == key
                    and int(f["igavox"].attrs["done"]) == T)
    except (OSError, KeyError):
        return False


def _vtkhdf(model, mesh, frames, path, overwrite, progress, units):
    path = path if path.endswith(".vtkhdf") else path + ".vtkhdf"
    partial, T = path + ".partial", len(frames)
    key = json.dumps(_key(model, frames, "vtkhdf"), sort_keys=True)
    if os.path.exists(path) and not overwrite:
        if not _finished(path, key, T):
            raise IgavoxError(f"{path}: exists from another export; use a new path or "
                              "--overwrite")
        return path, (path,), 0, T, ()
    f = guard = None
    if os.path.isfile(partial):
        with contextlib.suppress(OSError, KeyError):
            guard = GuardedFile(partial, "r+b")
            f = h5py.File(guard, "r+")
            k = f["igavox"].attrs["key"]
            if (k.decode() if isinstance(k, bytes) else str(k)) != key:
                raise KeyError(key)
        if f is None or not f.id.valid or "igavox" not in f:
            f = None
    if f is None:                      # nothing to resume: start again
        with contextlib.suppress(Exception):
            guard.close()
        with contextlib.suppress(FileNotFoundError):
            os.remove(partial)
        first = bezier_frame(model, mesh, frames[0])
        with writing(path):
            guard = GuardedFile(partial)
            f = h5py.File(guard, "w")
        _hdf_create(f, first, T, [float(model.times[t]) for t in frames], key, units)
    else:
        first = None
    notes = ()
    try:
        done = int(f["igavox"].attrs["done"])
        tick = Ticker(progress, T, done)
        g = f["VTKHDF"]
        P = int(g["NumberOfPoints"][0])
        for k in range(done, T):
            mf = first if (k == 0 and first is not None) else bezier_frame(model, mesh, frames[k])
            notes = mf.skipped
            sl = slice(k * P, (k + 1) * P)
            g["Points"][sl] = mf.points
            g["PointData/RationalWeights"][sl] = mf.weights
            for n, v in mf.point_data.items():
                g[f"PointData/{n}"][sl] = v if v.shape[1] > 1 else v[:, 0]
            f["igavox"].attrs["done"] = np.int64(k + 1)
            f.flush()
            if guard.error is not None:     # a failed write: stop here
                break
            tick()
    finally:
        f.close()                      # cannot fail: the guard swallows write errors
        guard.close()
    guard.discard_on_error(partial, path)
    with writing(path):
        with h5py.File(partial, "r") as check:     # HDF5 can read back what it wrote
            if int(check["igavox"].attrs["done"]) != T:
                raise OSError(5, "the file does not hold every frame")
    promote(partial, path)
    return path, (path,), T - done, done, notes


def write_mesh(model, path: str, *, frames=None, overwrite: bool = False, progress=None,
               inputs=()) -> ExportReport:
    """Write the model's Bézier cells for ``frames`` (default all) to ``.vtu``+``.pvd`` or
    ``.vtkhdf`` (chosen by the extension of ``path``).

    Parameters
    ----------
    model : igavox.Model
    path : str
        ``out.vtu`` (writes ``out.pvd`` and ``out/out_<frame>.vtu``) or ``out.vtkhdf``.
    frames : sequence of int, optional
        Model frames.
    overwrite : bool
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)``.
    inputs : sequence of str
        The files the model was read from: an output that is, or lies inside,
        one of them is refused.

    Returns
    -------
    ExportReport
        ``files``; fields that cannot be exact on the cells are named in the
        attribute ``notes`` of the report's ``format`` string (``"vtu"``...).
    """
    from ..spline.extraction import BezierMesh
    t0 = time.perf_counter()
    frames = list(range(model.n_frames)) if frames is None else [int(t) for t in frames]
    if not frames or min(frames) < 0 or max(frames) >= model.n_frames:
        raise IgavoxError(f"{model.source}: frames {frames[:5]} outside 0..{model.n_frames - 1}")
    try:
        import vtkmodules  # noqa: F401
    except ImportError:
        raise IgavoxError("export-mesh needs vtk (pip install 'igavox[export]')") from None
    units = {n: f.units for n, f in model.fields.items()}
    units["length"] = str(model.metadata.get("length_unit", ""))
    mesh = BezierMesh(model)
    fmt = "vtkhdf" if path.endswith(".vtkhdf") else "vtu"
    if fmt == "vtu" and not path.endswith((".vtu", ".pvd")):
        raise IgavoxError(f"{path}: export-mesh writes .vtu (with a .pvd) or .vtkhdf")
    full = prepare_target(path, inputs=inputs)
    with target_lock(full), writing(path):
        out, files, written, skipped, notes = (_vtkhdf if fmt == "vtkhdf" else _vtu)(
            model, mesh, frames, path, overwrite, progress, units)
    rep = ExportReport(path=out, format=fmt, files=files, frames_written=written,
                       frames_skipped=skipped, seconds=time.perf_counter() - t0)
    object.__setattr__(rep, "notes", tuple(notes))
    return rep
