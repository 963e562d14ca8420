"""Building a new store's skeleton beside its target and swapping it into place.

Kept apart from :mod:`.zarrstore` (which opens, resumes and writes stores).
The skeleton (groups, empty arrays, attributes) is built in
``PATH.tmp-<pid>`` with its writer lock already held, then renamed to
``PATH``: a store half-created by a kill never sits at ``PATH``, and no other
writer can take the new store between the rename and the lock.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil

import numpy as np
import zarr

from ..errors import IgavoxError
from .layout import codec_args, label_attributes, ome_attribute
from .lock import StoreLock
from .spec import ATTR_KEY, LABELS_PATH, LAYOUT_VERSION, FieldSpec, StoreSpec

__all__ = ["build_store", "new_field_array", "remove_stale", "StoreAppeared", "io_errors"]

DIMS = ("t", "z", "y", "x")


class StoreAppeared(Exception):
    """Another process created the store while this one built its own."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale(path: str) -> None:
    """Remove ``path.tmp-<pid>`` / ``path.old-<pid>`` left by dead processes."""
    for p in glob.glob(glob.escape(path) + ".tmp-*") + glob.glob(glob.escape(path) + ".old-*"):
        pid = p.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def io_errors(loc: str, doing: str = "write"):
    """OS and zarr errors as one-line :class:`IgavoxError` (``loc: cannot <doing> (...)``)."""
    try:
        yield
    except IgavoxError:
        raise
    except (OSError, ValueError, TypeError, KeyError, RuntimeError) as exc:
        raise IgavoxError(f"{loc}: cannot {doing} ({type(exc).__name__}: {exc})") from None


def new_field_array(group, f: FieldSpec, shape) -> None:
    """Create (or replace) the array ``fields/<name>`` of one field."""
    group.create_array(f.name, shape=shape, dtype=f.dtype, fill_value=np.nan,
                       dimension_names=DIMS, overwrite=True,
                       attributes={"units": f.units, "long_name": f.name,
                                   ATTR_KEY: f.to_dict()},
                       **codec_args(shape, f.dtype))


def _skeleton(tmp: str, spec: StoreSpec) -> None:
    T, shape = spec.n_frames, spec.grid.array_shape
    # "a": the directory holds only the lock file so far
    root = zarr.open_group(zarr.storage.LocalStore(tmp), mode="a", zarr_format=3)
    labels_group, label_image = label_attributes(spec)
    lg = root.create_group("labels", attributes={"ome": labels_group})
    lg.create_group("patches", attributes={"ome": label_image})
    root.create_array(LABELS_PATH, shape=(T, *shape), dtype=spec.labels_dtype,
                      fill_value=0, dimension_names=DIMS,
                      attributes={"long_name": "patch index + 1 (0 outside)"},
                      **codec_args((T, *shape), spec.labels_dtype))
    fg = root.create_group("fields")
    for f in spec.fields:
        new_field_array(fg, f, (T, *shape))
    if spec.store_xi:
        root.create_array("xi", shape=(T, *shape, 3), dtype="float32",
                          fill_value=np.nan, dimension_names=DIMS + ("c",),
                          attributes={"long_name": "patch parameters (u, v, w)"},
                          **codec_args((T, *shape, 3), "float32"))
    if spec.store_flags:
        root.create_array("flags", shape=(T, *shape), dtype="uint8", fill_value=0,
                          dimension_names=DIMS,
                          attributes={"long_name": "inversion status (0 solved, "
                                      "4 solved on the extension just outside; "
                                      "failed: 1 iterations, 2 singular, 3 outside)"},
                          **codec_args((T, *shape), "uint8"))
    root.update_attributes({"ome": ome_attribute(spec), ATTR_KEY: {
        "layout_version": LAYOUT_VERSION, "spec": spec.to_dict(),
        "frames": [None] * T, "field_stats": {}, "timings": {},
        "added_fields": [], "adding": [], "complete": False}})


def build_store(path: str, spec: StoreSpec, *, replace: bool) -> StoreLock:
    """Build the store in ``path.tmp-<pid>`` and rename it to ``path``.

    ``replace``: ``path`` holds a store (whose lock the caller holds) to swap
    out.  Returns the new store's writer lock, held.

    Raises
    ------
    StoreAppeared
        ``path`` appeared meanwhile (another writer created it first).
    IgavoxError
        The skeleton could not be written (e.g. no space left).
    """
    tmp, old = f"{path}.tmp-{os.getpid()}", f"{path}.old-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    lock = None
    try:
        with io_errors(path, "create the store"):
            os.mkdir(tmp)
            lock = StoreLock(tmp).acquire(name=path)   # moves with the directory
            _skeleton(tmp, spec)
            if replace:
                os.rename(path, old)
            try:
                os.rename(tmp, path)
            except OSError:
                if replace:
                    os.rename(old, path)
                elif os.path.lexists(path):
                    raise StoreAppeared(path) from None
                raise
    except BaseException:
        if lock is not None:
            lock.release()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    lock.directory = path
    shutil.rmtree(old, ignore_errors=True)
    return lock
