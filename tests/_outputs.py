"""Reading back every kind of file igavox writes: complete (decodes) and what it holds.

:func:`contents` maps each final file of an output folder to a digest of what
it decodes to (the arrays, not the bytes: a resumed HDF5 file lays out its
blocks differently from a fresh one).  A file that does not decode raises
:class:`Broken`.  Temporaries (hidden ``.name.tmp-<pid>``), resumable
``.partial`` files and locks are not final files and are listed apart.
"""

from __future__ import annotations

import hashlib
import json
import os
import xml.etree.ElementTree as ET

import numpy as np


class Broken(AssertionError):
    """A file under a final name that is not complete."""


def _h(*arrays) -> str:
    d = hashlib.sha256()
    for a in arrays:
        a = np.asarray(a)
        if a.dtype == object:           # variable-length strings: their text, not pointers
            a = np.array([x.decode() if isinstance(x, bytes) else str(x)
                          for x in a.reshape(-1)], dtype="U")
        a = np.ascontiguousarray(a)
        d.update(str((a.dtype.str, a.shape)).encode())
        d.update(a.tobytes())
    return d.hexdigest()[:16]


def _vtk_xml(path: str) -> str:
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader, vtkXMLUnstructuredGridReader
    with open(path, "rb") as fh:
        fh.seek(max(0, os.path.getsize(path) - 64))
        if not fh.read().rstrip().endswith(b"</VTKFile>"):
            raise Broken(f"{path}: no </VTKFile> at its end")
    r = (vtkXMLImageDataReader if path.endswith(".vti") else vtkXMLUnstructuredGridReader)()
    errors = []
    r.AddObserver("ErrorEvent", lambda *a: errors.append(a))
    r.SetFileName(path)
    r.Update()
    out = r.GetOutput()
    if errors or out is None or out.GetNumberOfCells() == 0:
        raise Broken(f"{path}: VTK cannot read it")
    cd = out.GetCellData()
    arrays = [vtk_to_numpy(cd.GetArray(i)) for i in range(cd.GetNumberOfArrays())]
    pd = out.GetPointData()
    arrays += [vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())]
    return _h(*arrays)


def _pvd(path: str) -> str:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise Broken(f"{path}: {exc}") from None
    files = [d.get("file") for d in root.iter("DataSet")]
    for f in files:
        if not os.path.isfile(os.path.join(os.path.dirname(path), f)):
            raise Broken(f"{path}: names {f}, which is missing")
    return _h(np.array([d.get("timestep") for d in root.iter("DataSet")], dtype="U32"))


def _hdf(path: str) -> str:
    import h5py
    try:
        with h5py.File(path, "r") as f:
            if int(f["igavox"].attrs["done"]) != int(f["VTKHDF/Steps"].attrs["NSteps"]):
                raise Broken(f"{path}: not every step is written")
            arrays = []
            f["VTKHDF"].visititems(lambda n, o: arrays.append(o[...]) if isinstance(
                o, h5py.Dataset) else None)
    except (OSError, KeyError) as exc:
        raise Broken(f"{path}: h5py cannot read it ({exc})") from None
    return _h(*arrays)


def _nrrd(path: str) -> str:
    import nrrd
    try:
        data, _ = nrrd.read(path)
    except Exception as exc:
        raise Broken(f"{path}: pynrrd cannot read it ({exc})") from None
    return _h(data)


def _raw_header(path: str) -> str:
    try:
        with open(path) as fh:
            hdr = json.load(fh)
    except ValueError as exc:
        raise Broken(f"{path}: {exc}") from None
    d, out = os.path.dirname(path), []
    for a in hdr["arrays"]:
        p = os.path.join(d, a["file"])
        want = a["frame_bytes"] * hdr["shape"][0]
        if not os.path.isfile(p) or os.path.getsize(p) != want:
            raise Broken(f"{path}: {a['file']} does not hold {want} bytes")
        out.append(np.fromfile(p, dtype=a["dtype"]))
    return _h(*out)


def _image(path: str) -> str:
    from PIL import Image
    try:
        with Image.open(path) as im:
            frames = []
            for k in range(getattr(im, "n_frames", 1)):
                im.seek(k)
                frames.append(np.asarray(im.convert("RGB")))
    except Exception as exc:
        raise Broken(f"{path}: Pillow cannot read it ({exc})") from None
    return _h(*frames)


def _mp4(path: str) -> str:
    import imageio.v2 as iio
    try:
        r = iio.get_reader(path, format="FFMPEG")
        frames = [f.shape for f in r]
        r.close()
    except Exception as exc:
        raise Broken(f"{path}: ffmpeg cannot read it ({exc})") from None
    if not frames:
        raise Broken(f"{path}: no frame")
    return f"{len(frames)} frames {frames[0]}"       # lossy: the count and size


def _igv(path: str) -> str:
    from igavox.io import load
    try:
        m = load(path)
    except Exception as exc:
        raise Broken(f"{path}: igavox cannot read it ({exc})") from None
    return _h(*[m.control_points(t) for t in range(m.n_frames)], np.asarray(m.times))


def _json(path: str) -> str:
    try:
        with open(path) as fh:
            return _h(np.frombuffer(json.dumps(json.load(fh), sort_keys=True).encode(),
                                    np.uint8))
    except ValueError as exc:
        raise Broken(f"{path}: {exc}") from None


DECODERS = {".vti": _vtk_xml, ".vtu": _vtk_xml, ".pvd": _pvd, ".vtkhdf": _hdf,
            ".nrrd": _nrrd, ".png": _image, ".gif": _image, ".mp4": _mp4, ".igv": _igv}


def is_temporary(name: str) -> bool:
    return name.startswith(".") or name.endswith(".partial")


def contents(folder: str) -> dict[str, str]:
    """``relative path -> digest`` of every final file under ``folder`` (see module doc)."""
    out = {}
    for d, dirs, files in os.walk(folder):
        dirs[:] = [x for x in dirs if not x.startswith(".")]
        for name in files:
            if is_temporary(name):
                continue
            p = os.path.join(d, name)
            rel = os.path.relpath(p, folder)
            ext = os.path.splitext(name)[1]
            if name.endswith(".json") and "igavox-export" not in name and name != "view.json":
                out[rel] = _raw_header(p) if os.path.exists(p[:-5] + ".igavox-export.json") \
                    else _json(p)
            elif ext in DECODERS:
                out[rel] = DECODERS[ext](p)
            elif ext == ".raw":
                out[rel] = "raw"              # checked through its header
            else:
                out[rel] = _json(p) if name.endswith(".json") else "?"
    return out


def temporaries(folder: str) -> list[str]:
    """Hidden temporaries and locks left under ``folder`` (``.partial`` files excluded)."""
    return sorted(os.path.relpath(os.path.join(d, n), folder)
                  for d, _, files in os.walk(folder) for n in files
                  if n.startswith(".") and (".tmp-" in n or n.endswith(".lock")))
