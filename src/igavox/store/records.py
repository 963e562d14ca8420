"""The shape of the store's ``igavox`` attribute: what each key must hold, and its totals.

The attribute is JSON that a person may edit by hand.  :func:`meta_problems`
names every part of it of the wrong type or out of range (a string where a
dict is, a negative count, a missing key), one ``(key, what)`` per problem,
without ever raising: :meth:`VoxelStore.open <igavox.store.VoxelStore.open>`
refuses a store with any (so that no later code trips over garbage), and
``igavox check`` reports all of them.  Whether the values agree with each
other and with the chunks is :mod:`.verify`'s and :mod:`.integrity`'s
business; :func:`totals` is what the totals must be.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

__all__ = ["meta_problems", "record_problems", "totals", "kind", "frame_key", "one_line"]

#: counts of a frame's voxelizer diagnostics that the run's summary adds up
_DIAG_COUNTS = ("inside_voxels", "parity_defects", "overlap_voxels", "inversion_failures",
                "extended_voxels", "frame")


def kind(v: Any) -> str:
    """How a JSON value reads in a message: ``a string ('abc')``, ``null``, ``-5``."""
    if v is None:
        return "null"
    if isinstance(v, bool) or isinstance(v, (int, float)):
        return repr(v)
    name = {str: "a string", list: "a list", dict: "an object"}.get(type(v), type(v).__name__)
    text = repr(v)
    return f"{name} ({text[:40]}{'...' if len(text) > 40 else ''})"


def one_line(text: str) -> str:
    """``text`` with unprintable characters escaped: a key edited by hand may hold a
    line break, and a problem is one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def frame_key(i: int, *parts: str) -> str:
    """The key of frame record ``i`` (or of a part of it) in messages."""
    return ".".join((f"igavox.frames[{i}]",) + parts)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _stats_problems(key: str, e) -> list[tuple[str, str]]:
    if not isinstance(e, dict):
        return [(key, f"is {kind(e)}, not an object")]
    miss = [x for x in ("min", "max", "inside_voxels") if x not in e]
    if miss:
        return [(key, f"has no {', '.join(miss)}")]
    n, lo, hi = e["inside_voxels"], e["min"], e["max"]
    if not _count(n):
        return [(f"{key}.inside_voxels", f"is {kind(n)}, not a count")]
    if n == 0:
        if lo is not None or hi is not None:
            return [(key, f"has min {kind(lo)} and max {kind(hi)} with no value inside "
                     "(both must be null)")]
        return []
    for x, v in (("min", lo), ("max", hi)):
        if not _number(v):
            return [(f"{key}.{x}", f"is {kind(v)}, not a finite number")]
    if lo > hi:
        return [(key, f"has min {lo!r} above max {hi!r}")]
    return []


def _map_problems(key: str, v, value_ok, what: str) -> list[tuple[str, str]]:
    """``v`` must be an object of string keys whose values pass ``value_ok``."""
    if not isinstance(v, dict):
        return [(key, f"is {kind(v)}, not an object")]
    for k, x in v.items():
        if not value_ok(x):
            return [(f"{key}.{k}", f"is {kind(x)}, not {what}")]
    return []


def _is_keys(v) -> bool:
    return isinstance(v, list) and all(isinstance(k, str) for k in v)


def _is_digests(v) -> bool:
    return isinstance(v, dict) and all(isinstance(d, str) for d in v.values())


def _diagnostics_problems(key: str, fr) -> list[tuple[str, str]]:
    if not isinstance(fr, dict):
        return [(key, f"is {kind(fr)}, not an object")]
    for k in _DIAG_COUNTS:
        if k in fr and fr[k] is not None and not _count(fr[k]):
            return [(f"{key}.{k}", f"is {kind(fr[k])}, not a count")]
    rows = fr.get("overlapping_patches", [])
    if not (isinstance(rows, list) and all(isinstance(r, list) and len(r) == 3
                                           and all(_count(x) for x in r) for r in rows)):
        return [(f"{key}.overlapping_patches", f"is {kind(rows)}, not rows [p, q, voxels]")]
    if not isinstance(fr.get("folded_patches", []), list):
        return [(f"{key}.folded_patches", f"is {kind(fr['folded_patches'])}, not a list")]
    return []


def record_problems(i: int, r) -> list[tuple[str, str]]:
    """``(key, what)`` of each malformed part of frame record ``i`` (``null``: none)."""
    if r is None:
        return []
    if not isinstance(r, dict):
        return [(frame_key(i), f"is {kind(r)}, not an object or null")]
    out = []
    st = r.get("stats")
    if not isinstance(st, dict):
        out.append((frame_key(i, "stats"), "is missing" if "stats" not in r
                    else f"is {kind(st)}, not an object"))
    else:
        for name, e in st.items():
            out += _stats_problems(frame_key(i, "stats", name), e)
    optional = {"timings": (_number, "a number of seconds"),
                "chunks": (_is_keys, "a list of chunk keys"),
                "digests": (_is_digests, "an object of chunk digests")}
    for part, (ok, what) in optional.items():
        if part in r:
            out += _map_problems(frame_key(i, part), r[part], ok, what)
    # a record that names its spec was written with its chunk list and digests: one
    # without them lost them (by hand), and its chunks could no longer be verified
    if "spec_digest" in r:
        for part in ("chunks", "digests"):
            if part not in r:
                out.append((frame_key(i, part), "is missing (the record names its spec, "
                            "so it was written with it)"))
    if "frame" in r:
        out += _diagnostics_problems(frame_key(i, "frame"), r["frame"])
    if "labels_max" in r and not _count(r["labels_max"]):
        out.append((frame_key(i, "labels_max"), f"is {kind(r['labels_max'])}, not a count"))
    if "spec_digest" in r and not isinstance(r["spec_digest"], str):
        out.append((frame_key(i, "spec_digest"), f"is {kind(r['spec_digest'])}, not a string"))
    return out


def _field_list_problems(key: str, v) -> list[tuple[str, str]]:
    if not isinstance(v, list):
        return [(key, f"is {kind(v)}, not a list")]
    for j, d in enumerate(v):
        if not isinstance(d, dict) or not isinstance(d.get("name"), str):
            return [(f"{key}[{j}]", f"is {kind(d)}, not a field spec with a name")]
    return []


def meta_problems(meta: Mapping[str, Any], n_frames: int) -> list[tuple[str, str]]:
    """``(key, what)`` of each malformed key of an ``igavox`` attribute whose spec parsed.

    ``n_frames``: the spec's number of frames.  Keys written by every igavox
    version must be there; ``added_fields``, ``adding``, ``spec_digests`` and a
    record's ``chunks``, ``digests``, ``spec_digest`` (added later) may be
    missing.
    """
    out = []
    frames = meta.get("frames")
    if not isinstance(frames, list) or len(frames) != n_frames:
        got = f"has {len(frames)} entries" if isinstance(frames, list) else (
            "is missing" if "frames" not in meta else f"is {kind(frames)}")
        out.append(("igavox.frames", f"{got}; the spec has {n_frames} frames"))
    else:
        for i, r in enumerate(frames):
            out += record_problems(i, r)
    for key in ("added_fields", "adding"):
        if key in meta:
            out += _field_list_problems(f"igavox.{key}", meta[key])
    for key, ok, what in (("field_stats", lambda e: isinstance(e, dict), "an object"),
                          ("timings", _number, "a number")):
        out += ([(f"igavox.{key}", "is missing")] if key not in meta
                else _map_problems(f"igavox.{key}", meta[key], ok, what))
    if not isinstance(meta.get("complete"), bool):
        out.append(("igavox.complete", "is missing" if "complete" not in meta
                    else f"is {kind(meta['complete'])}, not true or false"))
    if "spec_digests" in meta:
        out += _map_problems("igavox.spec_digests", meta["spec_digests"],
                             lambda d: isinstance(d, str), "a string")
    return out


def totals(frames: Iterable, fields) -> tuple[dict[str, dict], dict[str, float]]:
    """``field_stats`` and ``timings`` of the root metadata, from the frame records.

    ``fields``: the :class:`~igavox.store.FieldSpec` of every field (complete
    and being added), in order.  Per field: ``min``, ``max`` (``None`` when
    nothing is inside), ``units``, ``dtype``, ``frames`` (records with it),
    ``inside_voxels`` (sum); per phase the seconds summed over the records.
    """
    frames = list(frames)
    stats, timings = {}, {}
    for f in fields:
        recs = [r["stats"][f.name] for r in frames if r and f.name in r["stats"]]
        lo = [r["min"] for r in recs if r["min"] is not None]
        hi = [r["max"] for r in recs if r["max"] is not None]
        stats[f.name] = {"min": min(lo) if lo else None, "max": max(hi) if hi else None,
                         "units": f.units, "dtype": f.dtype, "frames": len(recs),
                         "inside_voxels": sum(r["inside_voxels"] for r in recs)}
    for r in frames:
        for k, v in (r or {}).get("timings", {}).items():
            timings[k] = timings.get(k, 0.0) + v
    return stats, timings
