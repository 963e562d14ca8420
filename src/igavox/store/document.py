"""Where a store's metadata lives: the root attributes and the frame-record node.

Up to layout 2 the root group's ``igavox`` attribute held everything: the
spec, one record per frame and the totals, so the root ``zarr.json`` grew by
about a kilobyte a frame and every OME reader that prints or parses the root
read all of it.  From layout 3 the parts that change as frames are written
(``frames``, ``field_stats``, ``timings``, ``complete``, ``added_fields``,
``adding``) are the attributes of the node ``igavox`` (a zero-dimensional
array that stores no chunk: Zarr v3 has no other kind of node that holds a
document), and the root keeps the spec, its digests, the OME metadata with
its display window, and a *stamp* of the records.

The commit point is still one atomic file write: the records node's
``zarr.json`` (zarr writes a temporary and renames it).  After it the label
image's and the root's attributes are rewritten where what they derive from
the records (display window, label colours, stamp) changed.  The root thus
changes on every commit (the viewer follows a store by its root
``zarr.json``); a writer killed between the writes leaves derived metadata
behind the records, which readers never use for anything but display:
``igavox check`` names it and ``--repair`` or the next writer rewrites it.

The same node's directory keeps the writer lock (:mod:`.lock`): Zarr lists a
group's directory and warns about every entry that is not a node, but never
lists an array's directory.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

import zarr

from ..errors import IgavoxError
from .layout import label_attributes, ome_attribute
from .spec import ATTR_KEY, LABELS_PATH, StoreSpec

__all__ = ["RECORDS_NODE", "RECORD_KEYS", "FIRST_SPLIT_LAYOUT", "records_definition",
           "read_records", "merge", "split", "stamp", "derived", "save"]

RECORDS_NODE = "igavox"
RECORD_KEYS = ("frames", "field_stats", "timings", "complete", "added_fields", "adding")
FIRST_SPLIT_LAYOUT = 3


def split_layout(meta) -> bool:
    """Whether the metadata ``meta`` (the root's ``igavox`` attribute) keeps its records
    in the records node."""
    v = meta.get("layout_version") if isinstance(meta, dict) else None
    return type(v) is int and v >= FIRST_SPLIT_LAYOUT


def records_definition(records: dict[str, Any]) -> dict[str, Any]:
    """``create_array`` arguments of the records node holding ``records``."""
    return dict(shape=(), dtype="uint8", fill_value=0, attributes=records)


def read_records(path: str) -> dict[str, Any]:
    """The records node's attributes, read as plain JSON (never through zarr's parse of
    a possibly hand-edited file).

    Raises
    ------
    IgavoxError
        The node's ``zarr.json`` is missing, unreadable or not an object with
        attributes (the message names it).
    """
    from . import fsio
    f = fsio.join(path, RECORDS_NODE, "zarr.json")
    loc = f"{path}: the frame records ({RECORDS_NODE}/zarr.json)"
    try:
        doc = json.loads(fsio.read_bytes(f))
    except FileNotFoundError:
        raise IgavoxError(f"{loc} are missing") from None
    except (OSError, ValueError) as exc:
        raise IgavoxError(f"{loc} cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("attributes"), dict):
        raise IgavoxError(f"{loc} are not a zarr.json with attributes")
    return doc["attributes"]


def merge(root_meta: dict[str, Any], records: dict[str, Any]) -> dict[str, Any]:
    """The whole ``igavox`` metadata, as layout 2 kept it in one attribute."""
    out = dict(root_meta)
    out.update({k: records[k] for k in RECORD_KEYS if k in records})
    return out


def split(meta: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(root igavox attribute, records node attributes)`` of the whole metadata."""
    root = {k: v for k, v in meta.items() if k not in RECORD_KEYS}
    return root, {k: meta[k] for k in RECORD_KEYS if k in meta}


def stamp(records: dict[str, Any]) -> dict[str, Any]:
    """What the root says of the records: the node, the done frames and a digest."""
    frames = records.get("frames")
    done = sum(r is not None for r in frames) if isinstance(frames, list) else 0
    body = json.dumps(records, sort_keys=True, separators=(",", ":"), default=str)
    return {"node": RECORDS_NODE, "frames_done": done,
            "digest": hashlib.sha256(body.encode()).hexdigest()[:32]}


def _display(meta: dict[str, Any], spec: StoreSpec):
    """The first field's range and the top label over the done frames (or None, 0).

    Taken from the records themselves, defensively (a record edited by hand may
    hold anything; ``igavox check`` names it): the totals are made of them.
    """
    lo = hi = None
    top = 0
    name = spec.fields[0].name if spec.fields else None
    frames = meta.get("frames")
    for r in frames if isinstance(frames, list) else ():
        if not isinstance(r, dict):
            continue
        v = r.get("labels_max")
        if isinstance(v, int) and not isinstance(v, bool) and v > top:
            top = v
        st = r.get("stats")
        e = st.get(name) if isinstance(st, dict) and name else None
        if isinstance(e, dict) and _num(e.get("min")) and _num(e.get("max")):
            lo = e["min"] if lo is None else min(lo, e["min"])
            hi = e["max"] if hi is None else max(hi, e["max"])
    return (None if lo is None else (lo, hi)), top


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def derived(meta: dict[str, Any], spec: StoreSpec) -> dict[str, Any]:
    """What layout 3 derives from the records: ``{"ome": root OME attribute,
    "label_image": the label image's OME attribute, "top": the largest label,
    "records": the root's stamp}``."""
    rng, top = _display(meta, spec)
    _, image = label_attributes(spec, top)
    return {"ome": ome_attribute(spec, rng), "label_image": image, "top": top,
            "records": stamp(split(meta)[1])}


def label_image_group(group):
    """The store's label image group (``labels/patches``), or None if it cannot be opened."""
    try:
        return group[LABELS_PATH.rsplit("/", 1)[0]]
    except Exception:   # zarr raises several kinds for a missing or broken zarr.json
        return None


def save(path: str, group, meta: dict[str, Any], spec: StoreSpec, *,
         force: bool = False) -> None:
    """Write ``meta`` (the whole metadata, totals recomputed) to the store ``group``.

    Layouts 1 and 2: one write of the root attribute.  Layout 3: the records
    node (the commit), then the label image and the root where they changed
    (``force``: always).
    """
    if not split_layout(meta):
        group.update_attributes({ATTR_KEY: meta})
        return
    root_meta, records = split(meta)
    group[RECORDS_NODE].update_attributes(records)
    d = derived(meta, spec)
    label_group = label_image_group(group)
    # (a label image whose zarr.json was lost keeps no colours: `igavox check` names
    # it and --repair rebuilds it, colours included)
    if label_group is not None and (force or label_group.attrs.get("ome") != d["label_image"]):
        label_group.update_attributes({"ome": d["label_image"]})
    root_meta["records"] = d["records"]
    meta["records"] = d["records"]
    group.update_attributes({ATTR_KEY: root_meta, "ome": d["ome"]})
