"""VTK XML ImageData: one ``.vti`` per frame and a ``.pvd`` collection with the times.

Voxels are VTK *cells*: the image's points are the voxel corners, its origin
the grid's lower corner, so every cell sits exactly where its voxel is and
cell ``(i, j, k)`` has its centre at ``origin + (i + 1/2, j + 1/2, k + 1/2) h``.
Outside voxels keep NaN and are marked hidden in ``vtkGhostType`` (ParaView
then neither draws nor volume-renders them).  Field data carry ``TimeValue``
(ParaView's per-file time), the model frame and the units.
"""

from __future__ import annotations

import os
import time
import xml.etree.ElementTree as ET

import numpy as np

from ..errors import IgavoxError
from ._common import (GHOST_NAME, HIDDEN_CELL, ExportJob, ExportReport, Manifest, Ticker,
                      atomic_file, check_target, check_vtk_xml, refuse_foreign,
                      require_utf8_name, vtk_write)

__all__ = ["write", "EXTENSION", "frame_image"]

EXTENSION = ".pvd"


def _vtk():
    try:
        from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkIntArray, vtkStringArray
        from vtkmodules.vtkCommonDataModel import vtkImageData
        from vtkmodules.vtkIOXML import vtkXMLImageDataWriter
        from vtkmodules.util.numpy_support import numpy_to_vtk
    except ImportError:
        raise IgavoxError("the vti export needs vtk (pip install 'igavox[export]')") from None
    return (vtkDoubleArray, vtkIntArray, vtkStringArray, vtkImageData, vtkXMLImageDataWriter,
            numpy_to_vtk)


def _strings(cls, name, values):
    a = cls()
    a.SetName(name)
    for v in values:
        a.InsertNextValue(str(v))
    return a


def frame_image(job: ExportJob, k: int, data: dict):
    """The ``vtkImageData`` of exported frame ``k`` (``data`` from :meth:`ExportJob.read`)."""
    Dbl, Int, Str, Image, _, to_vtk = _vtk()
    Z, Y, X = job.shape
    img = Image()
    img.SetDimensions(X + 1, Y + 1, Z + 1)
    img.SetOrigin(*job.origin)
    img.SetSpacing(job.spacing, job.spacing, job.spacing)
    cd = img.GetCellData()
    for a in job.arrays:
        # (Z, Y, X) C order is VTK's x-fastest cell order
        v = to_vtk(np.ascontiguousarray(data[a.name]).reshape(-1), deep=True)
        v.SetName(a.name)
        cd.AddArray(v)
    ghost = np.where(data["outside"], HIDDEN_CELL, 0).astype(np.uint8).reshape(-1)
    g = to_vtk(ghost, deep=True)
    g.SetName(GHOST_NAME)
    cd.AddArray(g)
    fd = img.GetFieldData()
    t = Dbl()
    t.SetName("TimeValue")
    t.InsertNextValue(job.times[k])
    fd.AddArray(t)
    f = Int()
    f.SetName("FrameIndex")
    f.InsertNextValue(job.frame_indices[k])
    fd.AddArray(f)
    fd.AddArray(_strings(Str, "Units", [f"{a.name}={a.units}" for a in job.arrays]))
    fd.AddArray(_strings(Str, "LengthUnit", [job.length_unit]))
    fd.AddArray(_strings(Str, "TimeUnit", [job.time_unit]))
    return img


def _write_vti(img, path: str, compress: bool) -> None:
    *_, Writer, _ = _vtk()
    w = Writer()
    w.SetInputData(img)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    if compress:
        w.SetCompressorTypeToZLib()
    else:
        w.SetCompressorTypeToNone()
    vtk_write(w, path, ".vti")


def write(job: ExportJob, path: str, *, overwrite: bool = False, progress=None,
          compress: bool = True) -> ExportReport:
    """Write ``PATH.pvd`` and one ``.vti`` per frame in the folder ``PATH/``.

    Parameters
    ----------
    job : ExportJob
    path : str
        The collection; ``.pvd`` is appended when missing.
    overwrite : bool
        Replace an earlier export with other settings.
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)``.
    compress : bool
        zlib-compress the appended data (ParaView reads both).

    Returns
    -------
    ExportReport
    """
    t0 = time.perf_counter()
    pvd = path if path.endswith(EXTENSION) else path + EXTENSION
    folder = pvd[: -len(EXTENSION)]
    base = os.path.basename(folder)
    manifest_path = os.path.join(folder, ".igavox-export.json")
    require_utf8_name(base, pvd)
    check_target(folder, overwrite, manifest_path)
    refuse_foreign([pvd], manifest_path, os.path.dirname(os.path.abspath(folder)))
    if os.path.isfile(folder):
        raise IgavoxError(f"{folder}: is a file; the vti export needs it as its frame folder")
    os.makedirs(folder, exist_ok=True)
    man = Manifest(manifest_path, job.key("vti", compress=compress), overwrite=overwrite,
                   target=pvd, root=os.path.dirname(os.path.abspath(folder)))
    names = [f"{base}_{i:05d}.vti" for i in job.frames]
    skipped = sum(man.is_done(n) and os.path.exists(os.path.join(folder, n)) for n in names)
    tick = Ticker(progress, len(names), skipped)
    written = 0
    for k, (i, name) in enumerate(zip(job.frames, names)):
        target = os.path.join(folder, name)
        if man.is_done(name) and os.path.exists(target):
            continue
        _write_vti(frame_image(job, k, job.read(i)), target, compress)
        man.mark(name, target)
        written += 1
        tick()
    root = ET.Element("VTKFile", type="Collection", version="1.0", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, name in zip(job.times, names):
        # repr keeps every digit of the time: ParaView reads it back exactly
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0",
                      file=f"{base}/{name}")
    ET.indent(root)
    with atomic_file(pvd, check=check_vtk_xml) as tmp:
        ET.ElementTree(root).write(tmp, xml_declaration=True, encoding="utf-8")
    man.own(pvd)
    man.save(complete=True)
    files = (pvd,) + tuple(os.path.join(folder, n) for n in names)
    return ExportReport(path=pvd, format="vti", files=files, frames_written=written,
                        frames_skipped=skipped, seconds=time.perf_counter() - t0)
