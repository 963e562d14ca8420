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
from typing import Any

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from ..errors import IgavoxError
from .digests import spec_key_digests
from .document import RECORDS_NODE, records_definition, stamp
from .layout import codec_args, label_attributes, ome_attribute
from .lock import StoreLock
from .pyramid import level_path, level_shape, n_levels_of
from .spec import ATTR_KEY, LABELS_PATH, LAYOUT_VERSION, FieldSpec, StoreSpec

__all__ = ["build_store", "new_field_array", "remove_stale", "reopen_own", "StoreAppeared",
           "io_errors", "skeleton_into",
           "array_definitions", "group_definitions", "root_attributes", "initial_records"]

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


def _codecs(shape, dtype: str, layout: int, spec: StoreSpec | None = None) -> dict[str, Any]:
    args = codec_args(shape, dtype, *((spec.shards, spec.chunks) if spec is not None else ()))
    if layout < 2:          # the stores written before checksums: blosc alone
        args["compressors"] = [c for c in args["compressors"]
                               if not isinstance(c, Crc32cCodec)]
    return args


def _field_array(f: FieldSpec, shape, layout: int = LAYOUT_VERSION,
                 spec: StoreSpec | None = None) -> dict[str, Any]:
    return dict(shape=shape, dtype=f.dtype, fill_value=np.nan, dimension_names=DIMS,
                attributes={"units": f.units, "long_name": f.name, ATTR_KEY: f.to_dict()},
                **_codecs(shape, f.dtype, layout, spec))


def new_field_array(root, spec: StoreSpec, f: FieldSpec) -> None:
    """Create (or replace) the arrays ``fields/<name>`` (and its levels) of one field."""
    for path, args in _levels(spec, f"fields/{f.name}",
                              _field_array(f, (spec.n_frames, *spec.grid.array_shape),
                                           spec=spec)).items():
        root.create_array(path, overwrite=True, **args)


def _levels(spec: StoreSpec, base: str, args: dict[str, Any], layout: int = LAYOUT_VERSION
            ) -> dict[str, dict[str, Any]]:
    """``base``'s definition and those of its coarser levels (same but shape and chunks)."""
    out = {base: args}
    for lev in range(1, n_levels_of(spec)):
        shape = (spec.n_frames, *level_shape(spec.grid.array_shape, lev))
        a = {k: v for k, v in args.items() if k not in ("shards", "chunks", "compressors")}
        a.update(shape=shape, **_codecs(shape, str(args["dtype"]), layout, spec))
        a["attributes"] = {**args["attributes"], "level": lev}
        out[level_path(base, lev)] = a
    return out


def array_definitions(spec: StoreSpec, added=(), layout: int = LAYOUT_VERSION
                      ) -> dict[str, dict[str, Any]]:
    """Array path -> the ``create_array`` arguments of every array of a store of ``spec``.

    ``added``: the :class:`FieldSpec` of fields added later.  ``layout``: the
    store's layout version (1 had no crc32c codec).  The skeleton is built from
    these, and ``igavox check --repair`` rebuilds a lost array's ``zarr.json``
    from them.
    """
    T, shape = spec.n_frames, spec.grid.array_shape
    full = (T, *shape)
    out = _levels(spec, LABELS_PATH, dict(
        shape=full, dtype=spec.labels_dtype, fill_value=0, dimension_names=DIMS,
        attributes={"long_name": "patch index + 1 (0 outside)"},
        **_codecs(full, spec.labels_dtype, layout, spec)), layout)
    for f in (*spec.fields, *added):
        out.update(_levels(spec, f"fields/{f.name}", _field_array(f, full, layout, spec),
                           layout))
    if spec.store_xi:
        out["xi"] = dict(shape=full + (3,), dtype="float32", fill_value=np.nan,
                         dimension_names=DIMS + ("c",),
                         attributes={"long_name": "patch parameters (u, v, w)"},
                         **_codecs(full + (3,), "float32", layout, spec))
    if spec.store_flags:
        out["flags"] = dict(shape=full, dtype="uint8", fill_value=0, dimension_names=DIMS,
                            attributes={"long_name": "inversion status (0 solved, "
                                        "4 solved on the extension just outside; "
                                        "failed: 1 iterations, 2 singular, 3 outside)"},
                            **_codecs(full, "uint8", layout, spec))
    return out


def group_definitions(spec: StoreSpec, top: int = 0) -> dict[str, dict[str, Any]]:
    """Group path -> attributes of the groups below the root (``top``: the largest
    label of the done frames, which the label image lists colours for)."""
    labels_group, label_image = label_attributes(spec, top)
    out = {"labels": {"ome": labels_group}, "labels/patches": {"ome": label_image},
           "fields": {}}
    if n_levels_of(spec) > 1:       # the coarser levels of the fields
        out["levels"] = {}
        for lev in range(1, n_levels_of(spec)):
            out[f"levels/{lev}"], out[f"levels/{lev}/fields"] = {}, {}
    return out


def initial_records(spec: StoreSpec) -> dict[str, Any]:
    """The records of a new store: no frame done, no totals."""
    return {"frames": [None] * spec.n_frames, "field_stats": {}, "timings": {},
            "added_fields": [], "adding": [], "complete": False}


def root_attributes(spec: StoreSpec) -> dict[str, Any]:
    """The root group's attributes of a new store of ``spec`` (the records apart)."""
    records = initial_records(spec)
    return {"ome": ome_attribute(spec), ATTR_KEY: {
        "layout_version": LAYOUT_VERSION, "spec": spec.to_dict(),
        # each key's digest: `igavox check` names a key of the spec edited by hand
        "spec_digests": spec_key_digests(spec.to_dict()), "records": stamp(records)}}


def _skeleton(tmp: str, spec: StoreSpec) -> None:
    skeleton_into(zarr.storage.LocalStore(tmp), spec)


def skeleton_into(zstore, spec: StoreSpec) -> None:
    """Write the skeleton of a store of ``spec`` (groups, empty arrays, attributes) into
    the zarr store ``zstore`` (a directory's, or a memory store uploaded later)."""
    # "a": the directory holds only the records node's directory (and lock) so far
    root = zarr.open_group(zstore, mode="a", zarr_format=3)
    for path, attrs in group_definitions(spec).items():
        root.create_group(path, attributes=attrs)
    for path, args in array_definitions(spec).items():
        root.create_array(path, **args)
    root.create_array(RECORDS_NODE, **records_definition(initial_records(spec)))
    root.update_attributes(root_attributes(spec))


def build_store(path: str, spec: StoreSpec, *, replace: bool) -> StoreLock:
    """Build the store in ``path.tmp-<pid>`` and rename it to ``path``.

    ``replace``: ``path`` holds a store (whose lock the caller holds) to swap
    out.  Returns the new store's writer lock, held.  (A URL is built by
    :func:`.remote.build_remote`: object storage has no rename.)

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
            os.mkdir(os.path.join(tmp, RECORDS_NODE))  # where the lock lives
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


def reopen_own(cls, path: str, wait):
    """The igavox store at ``path`` opened for writing (``cls.open``, ``"r+"``), to be
    resumed or replaced; anything else there is refused (igavox replaces only its own
    stores)."""
    try:
        cls.open(path)
    except IgavoxError as exc:
        raise IgavoxError(f"{exc}; use a new path (igavox replaces only its own "
                          "stores)") from None
    return cls.open(path, mode="r+", wait=wait)
