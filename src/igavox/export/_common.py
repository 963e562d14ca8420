"""What every export format shares: the job (arrays, frames, grid), atomic files, resuming.

Formats never import each other; each reads its frames through
:class:`ExportJob` and records finished work in a :class:`Manifest`, so an
interrupted export run again skips what it finished.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import time
from dataclasses import dataclass, field as dc_field
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..errors import IgavoxError
from ..output import atomic_output, remove_stale
from ..store import fsio

__all__ = ["ExportArray", "ExportJob", "ExportReport", "Manifest", "atomic_file",
           "build_job", "GHOST_NAME", "HIDDEN_CELL"]

#: VTK's ghost array and its "hidden cell" bit (vtkDataSetAttributes::HIDDENCELL):
#: ParaView does not draw, pick or volume-render hidden cells.
GHOST_NAME = "vtkGhostType"
HIDDEN_CELL = 32


@dataclass(frozen=True, kw_only=True)
class ExportArray:
    """One exported array: a store field (float32, NaN outside) or the labels.

    Attributes
    ----------
    name : str
        Name in the exported files (the field name, or ``"labels"``).
    path : str
        Array path inside the store.
    dtype : str
        Exported dtype (``"float32"`` for fields: VTK and NRRD have no float16).
    units : str
    kind : {"field", "labels"}
    """

    name: str
    path: str
    dtype: str
    units: str = ""
    kind: str = "field"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "path": self.path, "dtype": self.dtype,
                "units": self.units, "kind": self.kind}


@dataclass(frozen=True, kw_only=True)
class ExportReport:
    """What an export did: the files it made, frames written now and before."""

    path: str
    format: str
    files: tuple[str, ...]
    frames_written: int
    frames_skipped: int
    seconds: float


@dataclass(frozen=True, kw_only=True, eq=False)
class ExportJob:
    """Frames and arrays of one store to export, with the grid they live on.

    Attributes
    ----------
    store : igavox.store.VoxelStore
    arrays : tuple of ExportArray
    frames : tuple of int
        Stored frame indices to export, in order.
    times : tuple of float
        Time of each exported frame.
    frame_indices : tuple of int
        Model frame of each exported frame.
    origin : (3,) float
        Lower corner (x, y, z) of the grid (not a voxel centre).
    spacing : float
    shape : (Z, Y, X) int
    length_unit, time_unit : str
    """

    store: Any
    arrays: tuple[ExportArray, ...]
    frames: tuple[int, ...]
    times: tuple[float, ...]
    frame_indices: tuple[int, ...]
    origin: tuple[float, float, float]
    spacing: float
    shape: tuple[int, int, int]
    length_unit: str = ""
    time_unit: str = ""
    options: dict = dc_field(default_factory=dict)

    @property
    def centre0(self) -> tuple[float, float, float]:
        """World (x, y, z) of the centre of voxel (0, 0, 0)."""
        return tuple(o + 0.5 * self.spacing for o in self.origin)

    def key(self, fmt: str, **extra) -> dict[str, Any]:
        """What fixes the export's content: compared when an export resumes."""
        s = self.store
        # the frames' content, not their records' timings: a frame that `check --repair`
        # had rewritten with the same bytes resumes its export
        frames = [s.frame_identity(i) for i in self.frames]
        digest = hashlib.sha256(json.dumps([s.spec.to_dict(), frames], sort_keys=True,
                                           default=str).encode()).hexdigest()
        return {"format": fmt, "store": fsio.absolute(s.path), "store_digest": digest,
                "arrays": [a.to_dict() for a in self.arrays], "frames": list(self.frames),
                **self.options, **extra}

    def read(self, i: int) -> dict[str, np.ndarray]:
        """Stored frame ``i``: every exported array (Z, Y, X) and ``outside`` (bool)."""
        names = [a.name for a in self.arrays if a.kind == "field"]
        fr = self.store.read_frame(i, fields=names, xi=False)
        out = {a.name: (fr["labels"].astype(a.dtype, copy=False) if a.kind == "labels"
                        else np.asarray(fr["fields"][a.name], dtype=np.float32))
               for a in self.arrays}
        out["outside"] = fr["labels"] == 0
        return out


def build_job(store, *, fields: Sequence[str] | None = None, labels: bool | None = None,
              frames: str | Sequence[int] | None = None, options: dict | None = None
              ) -> ExportJob:
    """Choose arrays and frames of ``store`` (a :class:`~igavox.store.VoxelStore`).

    With neither ``fields`` nor ``labels`` given, every field and the labels are
    exported; ``fields`` exports those fields (and the labels with ``labels=True``);
    ``labels=True`` alone exports only the labels.
    """
    from ..store import LABELS_PATH
    have = {f.name: f for f in store.fields}
    if fields is None and labels is None:      # everything
        names, labels = list(have), True
    elif fields is None:                       # labels=True: only them; False: fields only
        names = [] if labels else list(have)
    else:
        names = list(fields)
        labels = bool(labels)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise IgavoxError(f"--field {twice[0]!r} is given twice; give each field once")
    for n in names:
        if n not in have:
            raise IgavoxError(f"{store.path}: no field {n!r}; the store has "
                              f"{list(have) or 'no fields'}")
    arrays = [ExportArray(name=n, path=f"fields/{n}", dtype="float32", units=have[n].units)
              for n in names]
    if labels:
        arrays.append(ExportArray(name="labels", path=LABELS_PATH,
                                  dtype=store.spec.labels_dtype, units="", kind="labels"))
    if not arrays:
        raise IgavoxError(f"{store.path}: nothing to export (no fields; add --labels)")
    if len({a.name for a in arrays}) != len(arrays):
        raise IgavoxError(f"{store.path}: a field is named 'labels'; export it without "
                          "--labels")
    T = store.n_frames
    if frames is None or isinstance(frames, str):
        from ..selection import parse_frames
        sel = parse_frames(frames, T, of="store")
    else:
        sel = [int(i) for i in frames]
        if not sel or min(sel) < 0 or max(sel) >= T:
            raise IgavoxError(f"{store.path}: frames {sel} outside the store's 0..{T - 1}")
    done = store.done_frames()
    missing = [i for i in sel if not done[i]]
    if missing:
        from ..store.spec import _ranges
        raise IgavoxError(f"{store.path}: frames {_ranges(missing)} are not written yet "
                          "(finish voxelizing first: run the same voxelize command again)")
    s = store.spec
    return ExportJob(store=store, arrays=tuple(arrays), frames=tuple(sel),
                     times=tuple(s.times[i] for i in sel),
                     frame_indices=tuple(s.frame_indices[i] for i in sel),
                     origin=tuple(float(o) for o in s.grid.origin),
                     spacing=float(s.grid.spacing), shape=tuple(s.grid.array_shape),
                     length_unit=s.length_unit, time_unit=s.time_unit,
                     options=dict(options or {}))


@contextlib.contextmanager
def atomic_file(final: str, suffix: str = "", check=None) -> Iterator[str]:
    """:func:`igavox.output.atomic_output` (a checked temporary beside ``final``)."""
    with atomic_output(final, suffix=suffix, check=check) as tmp:
        yield tmp


def require_utf8_name(name: str, target: str) -> None:
    """A ``.pvd`` names its frame files in XML, which holds Unicode only: a file name that
    is not valid UTF-8 (its bytes arrive as surrogate escapes) cannot be written there."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        safe = name.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        raise IgavoxError(f"{safe}: not a UTF-8 name; the .pvd names its frame files in "
                          "XML, which cannot hold it: choose a UTF-8 name") from None


def _xml_complete(tail: bytes) -> bool:
    return tail.rstrip().endswith(b"</VTKFile>")


def check_vtk_xml(tmp: str) -> None:
    """Raise unless ``tmp`` ends like a complete VTK XML file (``</VTKFile>``)."""
    with open(tmp, "rb") as fh:
        fh.seek(max(0, os.path.getsize(tmp) - 64))
        if not _xml_complete(fh.read()):
            raise OSError(errno.EIO, "the file VTK wrote is incomplete")


def vtk_write(writer, final: str, suffix: str) -> None:
    """Run a VTK XML writer into a checked temporary beside ``final``, then rename it.

    VTK reports errors through its output window (printed, not raised) and an
    error code; an observer keeps them, so a failure is one line naming
    ``final`` and the file is checked complete before it gets its name.
    """
    errors: list[str] = []
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.util.vtkConstants import VTK_STRING

    @calldata_type(VTK_STRING)
    def keep(_obj, _event, message):
        errors.append(" ".join(str(message).split()))

    from vtkmodules.vtkCommonCore import vtkLogger, vtkObject
    tags = [writer.AddObserver("ErrorEvent", keep), writer.AddObserver("WarningEvent", keep)]
    # the pipeline's executive logs its own copy of the failure (many lines on stderr)
    shown, verbosity = vtkObject.GetGlobalWarningDisplay(), vtkLogger.GetCurrentVerbosityCutoff()
    vtkObject.GlobalWarningDisplayOff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    try:
        with atomic_file(final, suffix, check=check_vtk_xml) as tmp:
            writer.SetFileName(os.fsencode(tmp))   # bytes: names that are not UTF-8 too
            ok = writer.Write()
            code = writer.GetErrorCode()
            if not ok or code or errors:
                from vtkmodules.vtkCommonMisc import vtkErrorCode
                reason = vtkErrorCode.GetStringFromErrorCode(code) if code else ""
                if code == vtkErrorCode.OutOfDiskSpaceError:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                raise IgavoxError(f"{final}: VTK could not write the file "
                                  f"({reason or (errors[-1][-200:] if errors else 'no reason')})"
                                  "; nothing was left at that name")
    finally:
        for t in tags:
            writer.RemoveObserver(t)
        vtkObject.SetGlobalWarningDisplay(shown)
        vtkLogger.SetStderrVerbosity(verbosity)


def write_json(path: str, obj) -> None:
    with atomic_file(path) as tmp:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=1, allow_nan=False)


class Manifest:
    """A JSON record of an export's finished work and of the files it owns.

    Resuming skips what is done; ``--overwrite`` with other settings removes
    every file the previous export owned before the new one starts, so no
    stale file of an earlier export stays beside the new ones.

    Parameters
    ----------
    path : str
        The manifest file.
    key : dict
        What fixes the content (:meth:`ExportJob.key`).
    overwrite : bool
        Start over when an existing manifest has another key (else refuse).
    target : str
        Named in the error message.
    root : str, optional
        Folder the owned file names are relative to (default: the manifest's).
    """

    def __init__(self, path: str, key: dict, *, overwrite: bool, target: str,
                 root: str | None = None):
        self.path, self.key = path, json.loads(json.dumps(key))
        self.root = root or os.path.dirname(os.path.abspath(path))
        self.done: set[str] = set()
        self.files: set[str] = set()
        self.fresh = True
        if not os.path.exists(path):
            self.save()           # the folder is an export in progress from now on
            return
        try:
            with open(path) as fh:
                old = json.load(fh)
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict) and old.get("key") == self.key:
            self.done = {str(x) for x in old.get("done", []) if isinstance(x, (str, int))}
            self.files = {str(x) for x in old.get("files", []) if isinstance(x, str)}
            self.fresh = False
            return
        if not overwrite:
            raise IgavoxError(f"{target}: exists from an export with other settings "
                              "(store, arrays, frames or options); use a new path or "
                              "--overwrite")
        self._remove_owned(old if isinstance(old, dict) else {})
        self.save()

    def _remove_owned(self, old: dict) -> None:
        """Remove what the previous export made (its listed files, else its done files)."""
        # manifests before the owned list named the done files, beside the manifest
        root, names = ((self.root, old["files"]) if isinstance(old.get("files"), list)
                       else (os.path.dirname(os.path.abspath(self.path)), old.get("done")))
        for name in names if isinstance(names, list) else []:
            if not isinstance(name, str) or os.path.isabs(name) or ".." in name.split("/"):
                continue                      # a hand-edited manifest names nothing outside
            p = os.path.join(root, name)
            if os.path.isfile(p) or os.path.islink(p):
                os.remove(p)
        with contextlib.suppress(FileNotFoundError):
            os.remove(self.path)

    def own(self, *paths: str) -> None:
        """Record files this export writes (removed by a later ``--overwrite``)."""
        self.files.update(os.path.relpath(os.path.abspath(p), self.root).replace(os.sep, "/")
                          for p in paths)

    def is_done(self, item) -> bool:
        return str(item) in self.done

    def mark(self, item, *paths: str) -> None:
        self.done.add(str(item))
        self.own(*paths)
        self.save()

    def save(self, **extra) -> None:
        write_json(self.path, {"igavox_export": 2, "key": self.key,
                               "done": sorted(self.done), "files": sorted(self.files),
                               **extra})


def check_target(path: str, overwrite: bool, manifest_path: str) -> None:
    """Refuse to write into a file or folder that no igavox export made.

    ``--overwrite`` replaces an igavox export (its manifest says which files it
    owns); it never replaces what a user put there.
    """
    if os.path.isdir(path):
        # a run killed while it wrote its first manifest left only that manifest's
        # temporary: the folder is still an export that never started
        remove_stale(manifest_path)
    empty = os.path.isdir(path) and not os.listdir(path)    # e.g. made by a run that failed
    if os.path.exists(path) and not empty and not os.path.exists(manifest_path):
        raise IgavoxError(f"{path}: exists and is not an igavox export; igavox will not "
                          "replace it (remove it yourself or choose another path)")


def refuse_foreign(paths, manifest_path: str, root: str) -> None:
    """Refuse to replace an existing file that no igavox export's manifest owns.

    Called before anything is written; ``root`` is the folder the manifest's
    names are relative to.
    """
    owned: set[str] = set()
    with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
        with open(manifest_path) as fh:
            old = json.load(fh)
        owned = {str(x) for x in old.get("files") or [] if isinstance(x, str)}
    for p in paths:
        rel = os.path.relpath(os.path.abspath(p), root).replace(os.sep, "/")
        if os.path.lexists(p) and rel not in owned:
            raise IgavoxError(f"{p}: exists and is not part of an igavox export; igavox "
                              "will not replace it (remove it yourself or choose another path)")


class Ticker:
    """Calls ``progress(done, total, seconds_per_frame)`` after each frame."""

    def __init__(self, progress: Callable | None, total: int, skipped: int):
        self.progress, self.total, self.n = progress, total, 0
        self.skipped, self.t0 = skipped, time.perf_counter()

    def __call__(self) -> None:
        self.n += 1
        if self.progress is not None:
            self.progress(self.skipped + self.n, self.total,
                          (time.perf_counter() - self.t0) / self.n)
