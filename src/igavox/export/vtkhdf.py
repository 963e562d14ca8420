"""Transient VTKHDF ImageData: every frame in one HDF5 file (vtkHDFReader, ParaView 5.12+).

Written with h5py to the published layout (VTKHDF 2.x, "ImageData" with a
``Steps`` group): ``/VTKHDF`` carries ``Version``, ``Type``, ``WholeExtent``
(point extent: voxels are cells, as in the vti export), ``Origin`` (the grid's
lower corner), ``Spacing`` and ``Direction``; ``CellData/<name>`` is
``(T, Z, Y, X)``, one HDF5 chunk per frame; ``Steps`` holds ``NSteps``, the
exact times in ``Values`` and per-array offsets (the frame index along the
first axis).  ``FieldData`` carries the units, the model frames and the times.

Resuming: the file is built as ``PATH.partial``; after each frame the
number of frames done is flushed into the ``/igavox`` group; a rerun
continues there, and the finished file is renamed to ``PATH``.
"""

from __future__ import annotations

import contextlib
import json
import os
import time

import h5py
import numpy as np

from ..errors import IgavoxError
from ._common import GHOST_NAME, HIDDEN_CELL, ExportJob, ExportReport, Ticker

__all__ = ["write", "EXTENSION", "VERSION"]

EXTENSION = ".vtkhdf"
VERSION = (2, 2)


def _ascii(group, name: str, value: str) -> None:
    group.attrs.create(name, np.bytes_(value.encode()),
                       dtype=h5py.string_dtype("ascii", max(1, len(value))))


def _strings(group, name: str, values) -> None:
    group.create_dataset(name, data=np.array([str(v).encode() for v in values], dtype=object),
                         dtype=h5py.string_dtype("ascii"))


def _create(f, job: ExportJob, key: str, compress: bool) -> None:
    T, (Z, Y, X) = len(job.frames), job.shape
    g = f.create_group("VTKHDF")
    g.attrs["Version"] = np.array(VERSION, np.int64)
    _ascii(g, "Type", "ImageData")
    g.attrs["WholeExtent"] = np.array([0, X, 0, Y, 0, Z], np.int64)
    g.attrs["Origin"] = np.array(job.origin, np.float64)
    g.attrs["Spacing"] = np.full(3, job.spacing, np.float64)
    g.attrs["Direction"] = np.eye(3).reshape(-1)
    g.create_group("PointData")
    cd = g.create_group("CellData")
    comp = {"compression": "gzip", "compression_opts": 1, "shuffle": True} if compress else {}
    for a in job.arrays:
        fill = np.nan if a.kind == "field" else 0
        cd.create_dataset(a.name, shape=(T, Z, Y, X), dtype=a.dtype, chunks=(1, Z, Y, X),
                          fillvalue=fill, **comp)
    cd.create_dataset(GHOST_NAME, shape=(T, Z, Y, X), dtype=np.uint8, chunks=(1, Z, Y, X),
                      **comp)
    fd = g.create_group("FieldData")
    fd.create_dataset("TimeValue", data=np.asarray(job.times, np.float64)[:, None])
    fd.create_dataset("FrameIndex", data=np.asarray(job.frame_indices, np.int64)[:, None])
    units = [f"{a.name}={a.units}" for a in job.arrays]
    _strings(fd, "Units", units)
    _strings(fd, "LengthUnit", [job.length_unit])
    _strings(fd, "TimeUnit", [job.time_unit])
    s = g.create_group("Steps")
    s.attrs["NSteps"] = np.int64(T)
    s.create_dataset("Values", data=np.asarray(job.times, np.float64))
    steps = np.arange(T, dtype=np.int64)
    co = s.create_group("CellDataOffsets")
    for name in [a.name for a in job.arrays] + [GHOST_NAME]:
        co.create_dataset(name, data=steps)
    s.create_group("PointDataOffsets")
    fo = s.create_group("FieldDataOffsets")
    fo.create_dataset("TimeValue", data=steps)        # one row per step
    fo.create_dataset("FrameIndex", data=steps)
    for name in ("Units", "LengthUnit", "TimeUnit"):  # the same row every step
        fo.create_dataset(name, data=np.zeros(T, np.int64))
    ig = f.create_group("igavox")
    _ascii(ig, "key", key)
    ig.attrs["done"] = np.int64(0)


def _open_partial(partial: str, key: str):
    """The (partial) file of the same export, or None (missing, other key, unreadable)."""
    if not os.path.exists(partial):
        return None
    try:
        f = h5py.File(partial, "r+")
    except OSError:        # killed while HDF5 wrote its metadata: start again
        return None
    try:
        k = f["igavox"].attrs["key"]
        if (k.decode() if isinstance(k, bytes) else str(k)) == key:
            return f
    except KeyError:
        pass
    f.close()
    return None


def write(job: ExportJob, path: str, *, overwrite: bool = False, progress=None,
          compress: bool = True) -> ExportReport:
    """Write every frame of ``job`` into one transient VTKHDF file.

    Parameters
    ----------
    job : ExportJob
    path : str
        ``.vtkhdf`` is appended when missing.
    overwrite : bool
        Replace an existing file at ``path``.
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)``.
    compress : bool
        gzip level 1 with byte shuffle per frame chunk (HDF5's built-in filter,
        which every vtkHDFReader can decode).

    Returns
    -------
    ExportReport
    """
    t0 = time.perf_counter()
    path = path if path.endswith(EXTENSION) else path + EXTENSION
    partial = path + ".partial"
    key = json.dumps(job.key("vtkhdf", compress=compress), sort_keys=True)
    if os.path.exists(path) and not overwrite:
        done = _open_partial(path, key)         # the same export, finished: nothing to do
        if done is None:
            raise IgavoxError(f"{path}: exists from another export; use a new path or "
                              "--overwrite")
        done.close()
        return ExportReport(path=path, format="vtkhdf", files=(path,), frames_written=0,
                            frames_skipped=len(job.frames), seconds=time.perf_counter() - t0)
    f = _open_partial(partial, key)
    if f is None:
        with contextlib.suppress(FileNotFoundError):
            os.remove(partial)
        try:
            f = h5py.File(partial, "w-")
        except OSError as exc:
            raise IgavoxError(f"{path}: cannot create ({exc})") from None
        _create(f, job, key, compress)
        f.flush()
    T = len(job.frames)
    try:
        done = int(f["igavox"].attrs["done"])
        tick = Ticker(progress, T, done)
        cd = f["VTKHDF/CellData"]
        for k in range(done, T):
            data = job.read(job.frames[k])
            for a in job.arrays:
                cd[a.name][k] = data[a.name]
            cd[GHOST_NAME][k] = np.where(data["outside"], HIDDEN_CELL, 0).astype(np.uint8)
            f["igavox"].attrs["done"] = np.int64(k + 1)   # frames are written in order
            f.flush()
            tick()
    finally:
        f.close()
    os.replace(partial, path)
    return ExportReport(path=path, format="vtkhdf", files=(path,), frames_written=T - done,
                        frames_skipped=done, seconds=time.perf_counter() - t0)
