"""NRRD (pynrrd): one 3-D file per array and frame, or one 4-D file per array.

Samples are voxel centres (``centerings: cell``): ``space origin`` is the
centre of voxel (0, 0, 0) (NRRD's convention, so 3D Slicer and ITK place the
volume where igavox's grid is), ``space directions`` the voxel size along x,
y, z and ``space units`` the model's length unit.  The file axes run x
fastest (x, y, z[, t]).  A 4-D file is 3D Slicer's volume sequence layout:
``kinds: domain domain domain list``, the frame axis last with ``none`` as its
direction, its label ``time``, its unit the time unit and the times as
``axis 3 index values``; ITK and SimpleITK read it as a 3-D image whose pixel
has one component per frame.  Key/value pairs record the field's units, the
times, model frames and the time unit (``igavox_units``, ``igavox_times``...).
NaN outside is kept; the labels (0 outside) are the mask.
"""

from __future__ import annotations

import io
import json
import os
import time

import numpy as np

from ..errors import IgavoxError
from ._common import ExportJob, ExportReport, Manifest, Ticker, atomic_file, check_target

__all__ = ["write", "LAYOUTS"]

LAYOUTS = ("frames", "4d")
_TYPES = {"float32": "float", "uint16": "unsigned short", "uint32": "unsigned int"}


def _nrrd():
    try:
        import nrrd
    except ImportError:
        raise IgavoxError("the nrrd export needs pynrrd (pip install 'igavox[export]')") from None
    return nrrd


def _header(job: ExportJob, a, frames: list[int]) -> dict:
    h, u = job.spacing, job.length_unit
    four = len(frames) != 1 or job.options.get("layout") == "4d"
    times = [job.times[k] for k in frames]
    hdr = {"type": _TYPES[a.dtype], "encoding": "gzip", "space dimension": 3,
           "space origin": np.array(job.centre0, np.float64),
           "space directions": np.diag([h, h, h]).astype(np.float64),
           "kinds": ["space"] * 3, "centerings": ["cell"] * 3,
           "igavox_array": a.name, "igavox_units": a.units,
           "igavox_time_unit": job.time_unit,
           "igavox_times": json.dumps(times),
           "igavox_frame_indices": json.dumps([job.frame_indices[k] for k in frames])}
    if u:
        hdr["space units"] = [u] * 3
    if four:
        # 3D Slicer's volume sequence (.seq.nrrd) layout: three domain axes and a list
        # axis of frames (``none`` direction), its times as the list's index values.
        # ITK (SimpleITK) reads the list axis as the pixel's components: a domain
        # "time" axis it refuses (4 domain axes in a 3-D space)
        hdr["space directions"] = np.vstack([hdr["space directions"], np.full(3, np.nan)])
        hdr["kinds"] = ["domain"] * 3 + ["list"]
        hdr["centerings"] = hdr["centerings"] + ["???"]
        hdr["labels"] = ["", "", "", "time"]
        hdr["units"] = ["", "", "", job.time_unit]
        hdr["axis 3 index type"] = "numeric"
        hdr["axis 3 index values"] = " ".join(repr(float(t)) for t in times)
        hdr["DataNodeClassName"] = ("vtkMRMLLabelMapVolumeNode" if a.kind != "field"
                                    else "vtkMRMLScalarVolumeNode")
    else:
        hdr["igavox_time"] = repr(float(times[0]))
    return hdr


class _WithoutTimestamp(io.BufferedWriter):
    """A file that leaves out the header line ``# on <UTC time>(GMT).`` which pynrrd
    writes (in one call) into every file: a file's bytes then depend on its data and
    header only, so a resumed export equals a fresh one byte for byte."""

    _skipped = False

    def write(self, b):
        if not self._skipped and bytes(b[:5]) == b"# on " and bytes(b[-7:]) == b"(GMT).\n":
            self._skipped = True
            return len(b)
        return super().write(b)


def _save(path: str, data: np.ndarray, header: dict, level: int) -> None:
    nrrd = _nrrd()
    with atomic_file(path, ".nrrd") as tmp:
        with _WithoutTimestamp(io.FileIO(tmp, "wb")) as fh:
            # (.., Z, Y, X) in C order is the file's x-fastest order
            nrrd.write(fh, np.ascontiguousarray(data), header, index_order="C",
                       compression_level=level)


def write(job: ExportJob, path: str, *, overwrite: bool = False, progress=None,
          layout: str = "frames", compression_level: int = 1) -> ExportReport:
    """Write NRRD files into the folder ``path``.

    Parameters
    ----------
    job : ExportJob
    path : str
        Output folder: ``<array>_<frame:05d>.nrrd`` (``layout="frames"``) or
        ``<array>.nrrd`` 4-D (``layout="4d"``; needs every selected frame of
        one array in memory at once).
    overwrite : bool
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)``.
    layout : {"frames", "4d"}
    compression_level : int
        gzip level (1 is about 5x faster than pynrrd's default 9).

    Returns
    -------
    ExportReport
    """
    if layout not in LAYOUTS:
        raise IgavoxError(f"nrrd layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
    t0 = time.perf_counter()
    path = path[:-5] if path.endswith(".nrrd") else path
    manifest_path = os.path.join(path, ".igavox-export.json")
    check_target(path, overwrite, manifest_path)
    if os.path.isfile(path):
        raise IgavoxError(f"{path}: is a file; the nrrd export writes a folder")
    os.makedirs(path, exist_ok=True)
    job = type(job)(**{**job.__dict__, "options": {**job.options, "layout": layout}})
    man = Manifest(manifest_path, job.key("nrrd", level=compression_level),
                   overwrite=overwrite, target=path)
    files, written, skipped = [], 0, 0
    T = len(job.frames)
    if layout == "frames":
        names = {k: [f"{a.name}_{i:05d}.nrrd" for a in job.arrays]
                 for k, i in enumerate(job.frames)}
        done = {k for k, n in names.items()
                if all(man.is_done(x) and os.path.exists(os.path.join(path, x)) for x in n)}
        skipped = len(done)
        tick = Ticker(progress, T, skipped)
        for k, i in enumerate(job.frames):
            files += [os.path.join(path, n) for n in names[k]]
            if k in done:
                continue
            data = job.read(i)
            for a, n in zip(job.arrays, names[k]):
                _save(os.path.join(path, n), data[a.name], _header(job, a, [k]),
                      compression_level)
                man.mark(n, os.path.join(path, n))
            written += 1
            tick()
    else:
        names = [f"{a.name}.nrrd" for a in job.arrays]
        todo = [(a, n) for a, n in zip(job.arrays, names)
                if not (man.is_done(n) and os.path.exists(os.path.join(path, n)))]
        files = [os.path.join(path, n) for n in names]
        skipped = T if not todo else 0
        tick = Ticker(progress, T, skipped)
        if todo:
            stacks = {a.name: np.empty((T, *job.shape), a.dtype) for a, _ in todo}
            for k, i in enumerate(job.frames):
                data = job.read(i)
                for a, _ in todo:
                    stacks[a.name][k] = data[a.name]
                written += 1
                tick()
            for a, n in todo:
                _save(os.path.join(path, n), stacks.pop(a.name),
                      _header(job, a, list(range(T))), compression_level)
                man.mark(n, os.path.join(path, n))
    man.save(complete=True)
    return ExportReport(path=path, format="nrrd", files=tuple(files), frames_written=written,
                        frames_skipped=skipped, seconds=time.perf_counter() - t0)
