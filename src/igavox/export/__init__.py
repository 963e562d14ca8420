"""Exports of a voxel store for ParaView, 3D Slicer / ITK and GPU renderers.

``export_store(store, path, format=...)`` picks the arrays and frames
(:func:`~igavox.export._common.build_job`) and hands them to one format
module.  Each format module exposes ``write(job, path, *, overwrite,
progress, **options)``; formats never import each other.  See
docs/ecosystem.md.

========  ==============================================================
format    output
========  ==============================================================
vti       ``PATH.pvd`` + ``PATH/<name>_<frame>.vti`` (vtk's XML writer)
vtkhdf    one transient VTKHDF ImageData file (h5py, VTKHDF 2 ``Steps``)
nrrd      folder of ``<array>_<frame>.nrrd`` or 4-D ``<array>.nrrd`` (pynrrd)
raw       ``<base>.<array>.raw`` flat frame arrays + ``<base>.json``
========  ==============================================================
"""

from __future__ import annotations

import importlib
import os
from typing import Callable, Sequence

from ..errors import IgavoxError
from ._common import ExportArray, ExportJob, ExportReport, build_job

__all__ = ["FORMATS", "export_store", "build_job", "ExportJob", "ExportArray", "ExportReport"]

#: format name -> module (inside this package)
FORMATS = {
    "vti": ".vti",
    "vtkhdf": ".vtkhdf",
    "nrrd": ".nrrd",
    "raw": ".raw",
}


def export_store(store, path, *, format: str, fields: Sequence[str] | None = None,
                 labels: bool | None = None, frames: str | Sequence[int] | None = None,
                 overwrite: bool = False,
                 progress: Callable[[int, int, float], None] | None = None,
                 **options) -> ExportReport:
    """Export frames of a voxel store.

    Parameters
    ----------
    store : str or VoxelStore
        The store (a path is opened read-only).
    path : str
        Output (see the table above for what each format makes of it).
    format : {"vti", "vtkhdf", "nrrd", "raw"}
    fields : sequence of str, optional
        Fields to export (default: all, with the labels).
    labels : bool, optional
        Export the labels; ``True`` alone exports only the labels.
    frames : str or sequence of int, optional
        Stored frames, ``"start:stop:step"`` or indices (default: all).
    overwrite : bool
        Replace an earlier export made with other settings.
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)`` after each frame.
    **options
        Format options (``compress`` for vti / vtkhdf; ``layout``,
        ``compression_level`` for nrrd).

    Returns
    -------
    ExportReport

    Raises
    ------
    IgavoxError
        Unknown format or option, missing field, frames not written yet, or an
        existing output made with other settings.
    """
    if format not in FORMATS:
        raise IgavoxError(f"unknown export format {format!r}; choose one of "
                          f"{', '.join(FORMATS)}")
    from ..store import VoxelStore
    from ..output import prepare_target, target_lock, write_error
    path = os.fspath(path)
    store_path = store.path if isinstance(store, VoxelStore) else os.fspath(store)
    # refused before the store is opened: an output inside it would change its input
    full = prepare_target(path, inputs=[store_path])
    if not isinstance(store, VoxelStore):
        store = VoxelStore.open(store_path)
    job = build_job(store, fields=fields, labels=labels, frames=frames)
    mod = importlib.import_module(FORMATS[format], __name__)
    try:
        with target_lock(full):
            return mod.write(job, path, overwrite=overwrite, progress=progress, **options)
    except TypeError as exc:
        if "unexpected keyword" in str(exc):
            raise IgavoxError(f"export format {format!r}: {exc}") from None
        raise
    except OSError as exc:
        raise write_error(getattr(exc, "filename", None) or path, exc) from None
