"""The paper's flat frame array (Shah et al. 2022, Figure 7) and a JSON header.

One little-endian binary file per array, ``<base>.<array>.raw``: every frame
flattened with x fastest (C order of ``(Z, Y, X)``), the frames one after
another, so voxel ``(t, k, j, i)`` is element ``((t Z + k) Y + j) X + i``
and a GPU renderer strides by one frame per time step.  ``<base>.json``
gives the shape, dtypes, order, spacing, origin, times and units.

Resuming: frames go straight to their offsets in ``<file>.partial`` and are
recorded in ``<base>.igavox-export.json``; when all are in, the files are
renamed and the header is written (it appears last).  The record stays, so
the same export run again finds it finished.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..store import fsio
from ._common import ExportJob, ExportReport, Manifest, Ticker, refuse_foreign, write_json

__all__ = ["write", "read"]


def _paths(path: str, job: ExportJob) -> tuple[str, str, dict[str, str]]:
    base = path[:-4] if path.endswith((".raw", ".bin")) else path
    base = base[:-5] if base.endswith(".json") else base
    return base, base + ".json", {a.name: f"{base}.{a.name}.raw" for a in job.arrays}


def header(job: ExportJob, files: dict[str, str]) -> dict:
    """The JSON header describing the raw files of ``job``."""
    Z, Y, X = job.shape
    return {
        "format": "igavox-raw", "version": 1,
        "shape": [len(job.frames), Z, Y, X], "axes": ["t", "z", "y", "x"], "order": "C",
        "layout": "frames one after another, each flattened with x fastest (Shah et al. "
                  "2022, Fig. 7): voxel (t, k, j, i) is element ((t*Z + k)*Y + j)*X + i",
        "arrays": [{"name": a.name, "file": os.path.basename(files[a.name]),
                    "dtype": np.dtype(a.dtype).newbyteorder("<").str, "units": a.units,
                    "outside": "NaN" if a.kind == "field" else 0,
                    "frame_bytes": Z * Y * X * np.dtype(a.dtype).itemsize}
                   for a in job.arrays],
        "origin": list(job.origin), "first_voxel_centre": list(job.centre0),
        "spacing": [job.spacing] * 3, "length_unit": job.length_unit,
        "times": list(job.times), "time_unit": job.time_unit,
        "frame_indices": list(job.frame_indices), "store_frames": list(job.frames),
        "store": fsio.absolute(job.store.path)}


def read(path: str) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a raw export back: its header and ``name -> (T, Z, Y, X)`` memory maps."""
    with open(path if path.endswith(".json") else path + ".json") as fh:
        import json
        hdr = json.load(fh)
    d = os.path.dirname(os.path.abspath(path))
    return hdr, {a["name"]: np.memmap(os.path.join(d, a["file"]), dtype=a["dtype"], mode="r",
                                      shape=tuple(hdr["shape"])) for a in hdr["arrays"]}


def write(job: ExportJob, path: str, *, overwrite: bool = False, progress=None
          ) -> ExportReport:
    """Write ``<base>.<array>.raw`` files and ``<base>.json`` (``base``: ``path`` less
    ``.raw``).

    Parameters
    ----------
    job : ExportJob
    path : str
    overwrite : bool
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)``.

    Returns
    -------
    ExportReport
    """
    t0 = time.perf_counter()
    base, hdr_path, files = _paths(path, job)
    manifest_path = base + ".igavox-export.json"
    refuse_foreign([hdr_path, *files.values()], manifest_path,
                   os.path.dirname(os.path.abspath(manifest_path)))
    man = Manifest(manifest_path, job.key("raw"), overwrite=overwrite, target=base)
    partial = {n: p + ".partial" for n, p in files.items()}
    T = len(job.frames)
    owned = [hdr_path, *files.values(), *partial.values()]
    if (not man.fresh and len(man.done) == T and all(map(os.path.exists, files.values()))
            and os.path.exists(hdr_path)):
        return ExportReport(path=hdr_path, format="raw", files=(hdr_path, *files.values()),
                            frames_written=0, frames_skipped=T,
                            seconds=time.perf_counter() - t0)
    if man.fresh or not all(os.path.exists(p) for p in partial.values()):
        man.done = set()          # a partial file vanished: its frames are gone too
        for p in owned:           # what an export with other settings left: none of it stays
            if os.path.isfile(p):
                os.remove(p)
    man.own(*owned)
    skipped = sum(man.is_done(k) for k in range(T))
    tick = Ticker(progress, T, skipped)
    fds = {}
    try:
        for a in job.arrays:
            fds[a.name] = os.open(partial[a.name], os.O_RDWR | os.O_CREAT, 0o644)
        written = 0
        for k, i in enumerate(job.frames):
            if man.is_done(k):
                continue
            data = job.read(i)
            for a in job.arrays:
                buf = np.ascontiguousarray(data[a.name], dtype=np.dtype(a.dtype).newbyteorder("<"))
                off = k * buf.nbytes
                view = memoryview(buf).cast("B")
                while view:                      # pwrite may write less than asked
                    n = os.pwrite(fds[a.name], view, off)
                    view, off = view[n:], off + n
                os.fsync(fds[a.name])
            man.mark(k)
            written += 1
            tick()
        for a in job.arrays:       # exactly T frames: nothing after them, whatever was there
            size = T * int(np.prod(job.shape)) * np.dtype(a.dtype).itemsize
            os.ftruncate(fds[a.name], size)
            os.fsync(fds[a.name])
    finally:
        for fd in fds.values():
            os.close(fd)
    for n in files:
        os.replace(partial[n], files[n])
    write_json(hdr_path, header(job, files))
    man.save(complete=True)
    return ExportReport(path=hdr_path, format="raw", files=(hdr_path, *files.values()),
                        frames_written=written, frames_skipped=skipped,
                        seconds=time.perf_counter() - t0)
