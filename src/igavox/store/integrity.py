"""Verifying a store (``igavox check``) and marking damaged frames not done.

Every done frame of every array is checked four ways:

* each chunk key its frame record lists is on disk (layout 2; layout-1
  stores, written before the records held keys, skip this test);
* no chunk is on disk that the record does not list (a stale chunk of a frame
  rewritten as empty would otherwise be read back as data);
* every chunk decodes and passes its crc32c checksum (layout 2);
* each field's decoded values agree with the statistics recorded when the
  frame was written: the count of values inside, the minimum and maximum.
  This catches a missing chunk (all fill) or garbage decoded from a
  layout-1 store that has no checksums.

:func:`repair` marks the damaged frames not done, so that the same
``voxelize`` command rewrites them (and ``fields add`` recomputes added
fields there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from typing import Mapping

from ..errors import IgavoxError
from .spec import ATTR_KEY, LABELS_PATH, FieldSpec, _ranges

__all__ = ["Problem", "verify", "repair", "StoreDamagedError", "check_record", "damaged"]


class StoreDamagedError(IgavoxError):
    """A done frame's chunk is missing or fails its checksum."""


def damaged(path: str, name: str, i: int, what: str) -> StoreDamagedError:
    return StoreDamagedError(f"{path}: array '{name}', frame {i}: {what}; run `igavox check "
                             f"{path} --repair` and then the same command again to rewrite it")


def spec_diff(stored: Mapping[str, Any], spec: FieldSpec) -> str:
    new = spec.to_dict()
    return "; ".join(f"{k}: stored {stored.get(k)!r}, requested {v!r}" for k, v in new.items()
                     if stored.get(k) != v) or "same"


def check_record(path: str, i: int, r) -> None:
    """A frame record is ``null`` or a dict with dict ``stats`` of dicts (hand edits)."""
    if r is None:
        return
    bad = None
    if not isinstance(r, dict) or not isinstance(r.get("stats"), dict):
        bad = "has no 'stats'"
    elif not all(isinstance(v, dict) and {"min", "max", "inside_voxels"} <= set(v)
                 for v in r["stats"].values()):
        bad = "has a field entry without min, max and inside_voxels"
    elif not isinstance(r.get("timings", {}), dict) or not isinstance(r.get("chunks", {}), dict):
        bad = "has 'timings' or 'chunks' that are not objects"
    if bad:
        raise IgavoxError(f"{path}: the record of frame {i} in attribute '{ATTR_KEY}.frames' "
                          f"{bad} (edited by hand?); set it to null to have the frame "
                          "rewritten")


@dataclass(frozen=True, kw_only=True)
class Problem:
    """One damaged array of one frame."""

    frame: int
    array: str
    what: str

    def to_dict(self) -> dict[str, Any]:
        return {"frame": self.frame, "array": self.array, "what": self.what}

    @classmethod
    def from_dict(cls, d) -> "Problem":
        return cls(frame=int(d["frame"]), array=str(d["array"]), what=str(d["what"]))


def _stats_problem(values: np.ndarray, st: dict, dtype: str) -> str | None:
    inside = ~np.isnan(values)
    n = int(inside.sum())
    if n != int(st["inside_voxels"]):
        return (f"{n} values inside where the frame record has {st['inside_voxels']} "
                "(data lost or not the data written)")
    if n:
        lo, hi = (float(x) for x in np.array([values[inside].min(), values[inside].max()],
                                             dtype))
        if (lo, hi) != (st["min"], st["max"]):
            return (f"values {lo:.6g}..{hi:.6g} where the frame record has "
                    f"{st['min']:.6g}..{st['max']:.6g} (not the data written)")
    return None


def verify(store, *, frames=None, progress=None) -> list[Problem]:
    """Check every done frame of ``store`` (a :class:`~igavox.store.VoxelStore`).

    Parameters
    ----------
    store : VoxelStore
    frames : sequence of int, optional
        Stored frames to check (default: every done frame).
    progress : callable, optional
        ``progress(done, total)`` after each frame.

    Returns
    -------
    list of Problem
        Empty when the store is sound.
    """
    meta = store._meta
    recs = meta["frames"]
    todo = [i for i in (range(store.n_frames) if frames is None else frames)
            if recs[i] is not None]
    added = {f.name: f for f in store.fields + store._adding()}
    out: list[Problem] = []
    for k, i in enumerate(todo):
        r = recs[i]
        for name in store._paths(adding=True):
            field = added.get(name[7:]) if name.startswith("fields/") else None
            if field is not None and field.name not in r["stats"]:
                continue                         # a field being added, not yet here
            keys = r.get("chunks", {}).get(name)
            if keys is not None:
                on_disk = store.chunk_keys(name, i)
                extra = sorted(set(on_disk) - set(keys))
                if extra:
                    out.append(Problem(frame=i, array=name, what=f"chunk {extra[0]} is on "
                                       "disk but not in the frame record (stale)"))
                    continue
            try:
                values = store._read(name, i)
            except IgavoxError as exc:
                what = str(exc).split(f"frame {i}: ", 1)[-1].split("; run `igavox check", 1)[0]
                out.append(Problem(frame=i, array=name, what=what))
                continue
            if field is not None:
                bad = _stats_problem(values, r["stats"][field.name], field.dtype)
                if bad:
                    out.append(Problem(frame=i, array=name, what=bad))
            elif name == LABELS_PATH and r["stats"]:
                n_lab = int(np.count_nonzero(values))
                n_max = max(int(st["inside_voxels"]) for st in r["stats"].values())
                if n_lab < n_max:
                    out.append(Problem(frame=i, array=name, what=f"{n_lab} labelled voxels "
                                       f"where a field has {n_max} values inside"))
        if progress is not None:
            progress(k + 1, len(todo))
    return out


def repair(store, problems) -> dict[str, list[int]]:
    """Mark the frames of ``problems`` not done so that a rerun rewrites them.

    A damaged voxelized array (labels, a voxelized field, ``xi``, ``flags``)
    marks the whole frame not done; an added field that lost its values there
    goes back to "being added" (``fields add`` with the same settings
    recomputes it).  A damaged added field alone only forgets that field's
    values in that frame.

    Returns
    -------
    dict
        ``{"frames": [...], "fields": [...]}``: frames marked not done, added
        fields to add again.
    """
    store._need_writable()
    m = store._meta
    added_names = {d["name"] for d in m["added_fields"]} | {d["name"] for d in m["adding"]}
    frames, fields = set(), set()
    for p in problems:
        name = p.array[7:] if p.array.startswith("fields/") else None
        if name in added_names:
            fields.add(name)
            r = m["frames"][p.frame]
            if r is not None:
                r["stats"].pop(name, None)
                r.get("chunks", {}).pop(p.array, None)
        else:
            frames.add(p.frame)
    for i in frames:
        m["frames"][i] = None
        fields |= added_names            # their values there go with the frame
    if fields:
        keep = [d for d in m["added_fields"] if d["name"] in fields]
        m["added_fields"] = [d for d in m["added_fields"] if d["name"] not in fields]
        m["adding"] = m["adding"] + keep
    if frames or fields:
        m["complete"] = False
        store._save()
    return {"frames": sorted(frames), "fields": sorted(fields)}


def describe_repair(path: str, done: dict[str, list[int]]) -> str:
    """One line telling the user what to run after :func:`repair`."""
    parts = []
    if done["frames"]:
        parts.append(f"marked frames {_ranges(done['frames'])} not done: run the same "
                     "`igavox voxelize` command again to rewrite them")
    if done["fields"]:
        parts.append(f"{'then ' if parts else ''}run `igavox fields add {path} MODEL` again for "
                     f"{', '.join(done['fields'])} (same settings) to recompute them")
    return f"{path}: " + "; ".join(parts) if parts else f"{path}: nothing to repair"
