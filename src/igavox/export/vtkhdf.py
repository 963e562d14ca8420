"""Transient VTKHDF ImageData: every frame in one HDF5 file (vtkHDFReader, ParaView 5.12+).

Written with h5py to the published layout (VTKHDF 2.x, "ImageData" with a
``Steps`` group): ``/VTKHDF`` carries ``Version``, ``Type``, ``WholeExtent``
(point extent: voxels are cells, as in the vti export), ``Origin`` (the grid's
lower corner), ``Spacing`` and ``Direction``; ``CellData/<name>`` is
``(T, Z, Y, X)``, one HDF5 chunk per frame; ``Steps`` holds ``NSteps``, the
exact times in ``Values`` and per-array offsets (the frame index along the
first axis).  ``FieldData`` carries the units (one ``name=unit`` string per
array, every one read back by vtkHDFReader through ``Steps/FieldDataSizes``),
the model frames and the times.

Resuming: the file is built as ``PATH.partial``; after each frame the
number of frames done is flushed into the ``/igavox`` group; a rerun
continues there, and the finished file is renamed to ``PATH``.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import zlib

import h5py
import numpy as np

from ..errors import IgavoxError
from ..output import GuardedFile, promote, writing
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
    for name in ("Units", "LengthUnit", "TimeUnit"):  # the same rows every step
        fo.create_dataset(name, data=np.zeros(T, np.int64))
    # (components, tuples) of each field data array per step: without it vtkHDFReader
    # reads one tuple a step, so only the first of the units
    fs = s.create_group("FieldDataSizes")
    for name, n in (("TimeValue", 1), ("FrameIndex", 1), ("Units", len(units)),
                    ("LengthUnit", 1), ("TimeUnit", 1)):
        fs.create_dataset(name, data=np.tile(np.array([[1, n]], np.int64), (T, 1)))
    ig = f.create_group("igavox")
    _ascii(ig, "key", key)
    ig.attrs["done"] = np.int64(0)


def _open_partial(partial: str, key: str):
    """The (partial) file of the same export as ``(h5py.File, GuardedFile)``, or None
    (missing, another key, unreadable)."""
    if not os.path.isfile(partial):
        return None
    guard = None
    try:
        guard = GuardedFile(partial, "r+b")
        f = h5py.File(guard, "r+")
    except OSError:        # killed while HDF5 wrote its metadata: start again
        if guard is not None:
            guard.close()
        return None
    try:
        k = f["igavox"].attrs["key"]
        if (k.decode() if isinstance(k, bytes) else str(k)) == key:
            return f, guard
    except KeyError:
        pass
    f.close()
    guard.close()
    return None


def _digest(a: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(a).view(np.uint8).reshape(-1))


def _frame_arrays(job: ExportJob, k: int) -> dict[str, np.ndarray]:
    data = job.read(job.frames[k])
    out = {a.name: np.asarray(data[a.name], dtype=a.dtype) for a in job.arrays}
    out[GHOST_NAME] = np.where(data["outside"], HIDDEN_CELL, 0).astype(np.uint8)
    return out


def _is_export(path: str) -> bool:
    """Whether ``path`` is a VTKHDF file an igavox export made (its ``/igavox`` key)."""
    try:
        with h5py.File(path, "r") as f:
            return "key" in f["igavox"].attrs
    except (OSError, KeyError):
        return False


def _finished(path: str, key: str, T: int) -> bool:
    """Whether ``path`` is this export, finished (every frame recorded)."""
    got = _open_partial(path, key)
    if got is None:
        return False
    f, guard = got
    try:
        return int(f["igavox"].attrs["done"]) == T
    finally:
        f.close()
        guard.close()


def _verify(tmp: str, path: str, names: list[str], T: int) -> None:
    """Read every frame back and compare its crc32 with the one taken when it was written.

    HDF5 caches chunks and metadata: a write that failed (a full disk) may
    surface only at the flush or not at all; this catches a file that does not
    hold what was written before it gets the final name.
    """
    try:
        with h5py.File(tmp, "r") as f:
            sums = f["igavox/crc32"][...]
            cd = f["VTKHDF/CellData"]
            for k in range(T):
                for j, n in enumerate(names):
                    if _digest(cd[n][k]) != int(sums[k, j]):
                        raise IgavoxError(f"{path}: frame {k} of '{n}' does not read back "
                                          "as written (a failing disk?); nothing was left "
                                          "at that name, run the same command again")
    except (OSError, KeyError) as exc:
        raise IgavoxError(f"{path}: the written file cannot be read back ({exc}); nothing "
                          "was left at that name, run the same command again") from None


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
    path = os.path.abspath(path if path.endswith(EXTENSION) else path + EXTENSION)
    partial = path + ".partial"
    key = json.dumps(job.key("vtkhdf", compress=compress), sort_keys=True)
    T = len(job.frames)
    names = [a.name for a in job.arrays] + [GHOST_NAME]
    if os.path.lexists(path) and not _is_export(path):
        raise IgavoxError(f"{path}: exists and is not an igavox export; igavox will not "
                          "replace it (remove it yourself or choose another path)")
    if os.path.exists(path) and not overwrite:
        if not _finished(path, key, T):
            raise IgavoxError(f"{path}: exists from another export; use a new path or "
                              "--overwrite")
        return ExportReport(path=path, format="vtkhdf", files=(path,), frames_written=0,
                            frames_skipped=T, seconds=time.perf_counter() - t0)
    got = _open_partial(partial, key)
    if got is None:
        with contextlib.suppress(FileNotFoundError):
            os.remove(partial)
        with writing(path):
            guard = GuardedFile(partial)
            f = h5py.File(guard, "w")
        _create(f, job, key, compress)
        f["igavox"].create_dataset("crc32", shape=(T, len(names)), dtype=np.int64,
                                   fillvalue=-1)
    else:
        f, guard = got
    try:
        done = int(f["igavox"].attrs["done"])
        tick = Ticker(progress, T, done)
        cd = f["VTKHDF/CellData"]
        for k in range(done, T):
            arrays = _frame_arrays(job, k)
            for j, n in enumerate(names):
                cd[n][k] = arrays[n]
                f["igavox/crc32"][k, j] = _digest(arrays[n])
            f["igavox"].attrs["done"] = np.int64(k + 1)   # frames are written in order
            f.flush()
            if guard.error is not None:     # a failed write: stop here
                break
            tick()
    finally:
        f.close()                      # cannot fail: the guard swallows write errors
        guard.close()
    guard.discard_on_error(partial, path)
    try:
        _verify(partial, path, names, T)
    except IgavoxError:
        with contextlib.suppress(OSError):
            os.remove(partial)
        raise
    promote(partial, path)
    return ExportReport(path=path, format="vtkhdf", files=(path,), frames_written=T - done,
                        frames_skipped=done, seconds=time.perf_counter() - t0)
