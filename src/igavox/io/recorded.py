"""The model a store was voxelized from, as the store records it: its *source*.

``igavox voxelize`` records how it loaded its input in the store's parameters
(``parameters["source"]``): the model path or paths made absolute (or the
``demo:NAME`` and its options), the forced format and the reader options.
``igavox probe`` and ``igavox view`` load the model from there when no
``--model`` is given, so that the exact values come without the user naming the
input again.  The store's ``input_checksum`` decides whether what is found
there is still that input: a file edited or replaced since is not used (a note
says why), never an approximation.

A record is plain JSON::

    {"path": "/abs/heart.exnode" | ["/abs/f0.xml", ...] | "demo:heart",
     "format": "cmiss" | None, "options": {...}, "time_unit": "s" | None}

It names absolute paths of the machine that voxelized: a store shared with
others tells them where its input lay (nothing more: the files are not in it).
"""

from __future__ import annotations

import os
from typing import Any, Mapping

from ..errors import IgavoxError

__all__ = ["source_record", "source_of", "load_recorded", "recorded_model", "SOURCE_KEY"]

#: the key of the record in a store's parameters
SOURCE_KEY = "source"


def _absolute(p) -> str:
    p = os.fspath(p)
    return p if p.startswith("demo:") or "://" in p else os.path.abspath(p)


def source_record(path, *, format: str | None = None, options: Mapping[str, Any] | None = None,
                  time_unit: str | None = None, absolute: bool = True) -> dict[str, Any]:
    """The record of a model loaded by :func:`igavox.io.load` as
    ``load(path, format=format, **options)``.

    Parameters
    ----------
    path : str, path-like or list of them
        As given to ``load`` (``demo:NAME``, a file, a glob pattern or a list).
    format : str, optional
    options : mapping, optional
        The reader's (or the demo builder's) options, JSON values.  Path-valued
        G+Smo ``fields`` patterns are made absolute with the paths.
    time_unit : str, optional
        A unit set on the model after loading (``voxelize --time-unit``).
    absolute : bool
        Make file paths absolute (a record kept in a store); False keeps them as
        given (the messages of a load name the files as the user wrote them).
    """
    fix = _absolute if absolute else os.fspath
    paths = fix(path) if isinstance(path, (str, os.PathLike)) else [fix(p) for p in path]
    opts = dict(options or {})
    if absolute and isinstance(opts.get("fields"), Mapping):
        opts["fields"] = {k: _absolute(v) if isinstance(v, (str, os.PathLike)) else v
                          for k, v in opts["fields"].items()}
    return {"path": paths, "format": format, "options": opts, "time_unit": time_unit}


def source_of(model) -> dict[str, Any] | None:
    """The record of a built-in demo model (its name and recipe), None for others: a
    model made in Python has no file to find it again by."""
    src, meta = str(getattr(model, "source", "")), getattr(model, "metadata", {})
    if src.startswith("demo:") and "demo" in meta:
        # (its time unit is the demo's own)
        return source_record(src, options=dict(meta.get("options") or {}))
    return None


def load_recorded(record: Mapping[str, Any]):
    """Load the model a record names (:func:`igavox.io.load`).

    Raises
    ------
    IgavoxError
        The record is malformed, or the model cannot be loaded (the reader's
        message, naming the file).
    """
    from . import load
    if not isinstance(record, Mapping) or "path" not in record:
        raise IgavoxError(f"a model source record needs a 'path', not {record!r}")
    path, options = record["path"], record.get("options") or {}
    if not isinstance(options, Mapping) or not isinstance(path, (str, list)):
        raise IgavoxError(f"malformed model source record {dict(record)!r}")
    model = load(path, format=record.get("format"), **options)
    unit = record.get("time_unit")
    if unit:
        model.metadata["time_unit"] = str(unit)
    return model


def recorded_model(store) -> tuple[Any, str | None]:
    """The model ``store`` was voxelized from, found by its recorded source.

    Returns
    -------
    model : Model or None
        The model, when the record names one that loads and whose checksum is
        the store's ``input_checksum``.
    note : str or None
        Why there is no model when the store records an input (it is gone,
        unreadable or changed since), naming the path; None when the store
        records none (made in Python from a model of no file: nothing was lost).
    """
    from ..model import model_checksum
    record = store.spec.parameters.get(SOURCE_KEY)
    if not record:
        return None, None
    where = record.get("path") if isinstance(record, Mapping) else record
    if isinstance(where, list) and where:
        where = f"{where[0]} (and {len(where) - 1} more)"
    head = f"the recorded input of {store.path} ({where})"
    try:
        model = load_recorded(record)
    except (IgavoxError, OSError, ValueError, TypeError) as exc:
        return None, f"{head} cannot be loaded ({exc}): give --model for exact values"
    want = store.spec.input_checksum
    if want and model_checksum(model) != want:
        return None, (f"{head} has changed since it was voxelized (its checksum "
                      "differs): no exact values")
    if max(store.spec.frame_indices) >= model.n_frames:
        return None, f"{head} has {model.n_frames} frames, fewer than the store uses"
    return model, None
