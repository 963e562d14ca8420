"""Verifying the chunks of a store's done frames and marking damaged frames not done.

Every done frame of every array is checked (``igavox check``; the metadata
itself, the records' shape, the spec and the arrays' ``zarr.json``, is
:mod:`.verify`'s part, done first):

* each chunk key its frame record lists is on disk (layout 2; layout-1
  stores, written before the records held keys, skip this test);
* no chunk is on disk that the record does not list (a stale chunk of a frame
  rewritten as empty would otherwise be read back as data);
* each chunk file has the digest its record holds (:mod:`.digests`): its bytes
  are those written for that frame.  This catches a sound chunk of another
  frame or store copied over it, which passes its crc32c checksum;
* ``deep``, and for arrays whose record holds no digests (layout-1 stores,
  frames written before records held digests, fields added by ``fields
  add``): every chunk decodes and passes its crc32c checksum (layout 2), each
  field's decoded values agree with the statistics recorded when the frame
  was written (the count of values inside, the minimum and maximum), and
  every voxel with a field value is labelled.

:func:`repair` marks the damaged frames not done, so that the same
``voxelize`` command rewrites them (and ``fields add`` recomputes added
fields there).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import IgavoxError
from .digests import array_dir, differing
from .pyramid import downsample_labels, downsample_mean, level_path, split_level
from .records import one_line, record_problems
from .spec import LABELS_PATH, FieldSpec

__all__ = ["Problem", "verify", "repair", "StoreDamagedError", "check_record", "damaged",
           "malformed"]


class StoreDamagedError(IgavoxError):
    """A done frame's chunk is missing, fails its checksum or is not the one written."""


def damaged(path: str, name: str, i: int, what: str) -> StoreDamagedError:
    return StoreDamagedError(f"{path}: array '{name}', frame {i}: {what}; run `igavox check "
                             f"{path} --repair` and then the same command again to rewrite it")


def spec_diff(stored: Mapping[str, Any], spec: FieldSpec) -> str:
    new = spec.to_dict()
    return "; ".join(f"{k}: stored {stored.get(k)!r}, requested {v!r}" for k, v in new.items()
                     if stored.get(k) != v) or "same"


def malformed(path: str, key: str, what: str) -> IgavoxError:
    """The error of a store whose metadata key ``key`` is malformed (a hand edit)."""
    m = re.match(r"igavox\.frames\[([0-9]+)\]", key)
    key, what = one_line(key), one_line(what)
    if m:
        return IgavoxError(f"{path}: the record of frame {m.group(1)} is malformed: {key} "
                           f"{what} (edited by hand?); `igavox check {path} --repair` sets it "
                           "to null, and the same command then rewrites the frame")
    return IgavoxError(f"{path}: attribute '{key}' {what} (edited by hand?); `igavox check "
                       f"{path}` names every problem and what --repair rebuilds")


def check_record(path: str, i: int, r) -> None:
    """Raise :class:`IgavoxError` naming the first malformed part of frame record ``i``."""
    bad = record_problems(i, r)
    if bad:
        raise malformed(path, *bad[0])


@dataclass(frozen=True, kw_only=True)
class Problem:
    """One problem of a store: of an array in a frame, or of a metadata key.

    Attributes
    ----------
    frame : int or None
        The stored frame, if the problem is one frame's.
    array : str or None
        The array path (``fields/height``), if the problem is one array's.
    what : str
    key : str or None
        The metadata key (``igavox.frames[4].stats.height``,
        ``fields/height/zarr.json``), if the problem is in the metadata.
    fix : {"rewrite", "metadata", ""}
        What ``--repair`` does: mark the frame not done so that it is
        rewritten, rebuild the metadata from the spec and the frame records,
        or nothing (the problem says what to do).
    """

    frame: int | None = None
    array: str | None = None
    what: str
    key: str | None = None
    fix: str = "rewrite"

    def line(self) -> str:
        """``frame 3, array 'xi': what`` / ``metadata 'igavox.times': what``."""
        where = ([f"frame {self.frame}"] if self.frame is not None else []) + (
            [f"array '{self.array}'"] if self.array is not None else []) + (
            [f"metadata '{self.key}'"] if self.key is not None else [])
        return one_line(f"{', '.join(where) or 'store'}: {self.what}")

    def to_dict(self) -> dict[str, Any]:
        return {"frame": self.frame, "array": self.array, "key": self.key,
                "what": self.what, "repair": self.fix}

    @classmethod
    def from_dict(cls, d) -> "Problem":
        return cls(frame=None if d.get("frame") is None else int(d["frame"]),
                   array=None if d.get("array") is None else str(d["array"]),
                   key=None if d.get("key") is None else str(d["key"]), what=str(d["what"]),
                   fix=str(d.get("repair", "rewrite")))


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


class _Owners:
    """Which frame wrote a chunk of a given digest (built on the first question)."""

    def __init__(self, records):
        self.records, self.index = records, None

    def find(self, name: str, digest: str, not_frame: int) -> tuple[int, str] | None:
        if self.index is None:
            self.index = {}
            for i, r in enumerate(self.records):
                for a, ds in ((r or {}).get("digests") or {}).items():
                    for k, d in ds.items():
                        self.index.setdefault((a, d), []).append((i, k))
        return next((o for o in self.index.get((name, digest), ()) if o[0] != not_frame), None)


def _damage(exc: IgavoxError, i: int) -> str:
    """The part of a :func:`damaged` message that says what is wrong."""
    return str(exc).split(f"frame {i}: ", 1)[-1].split("; run `igavox check", 1)[0]


def _chunk_problem(store, name: str, i: int, r: dict, owners: _Owners) -> str | None:
    """Stale, foreign, missing or replaced chunks of one array of frame ``i`` (no decoding)."""
    keys, want = (r.get("chunks") or {}).get(name), (r.get("digests") or {}).get(name)
    pattern = re.compile(rf"c/{i}(/[0-9]+)*")
    for k in list(keys or ()) + list(want or ()):
        if not pattern.fullmatch(k):
            return f"the frame record names chunk {k!r}, not a key of frame {i} (edited by hand?)"
    if keys is not None and want is not None and set(keys) != set(want):
        return "the frame record's digests name other chunks than its chunk list"
    if keys is not None:
        extra = sorted(set(store.chunk_keys(name, i)) - set(keys))
        if extra:
            return f"chunk {extra[0]} is on disk but not in the frame record (stale)"
    bad = differing(array_dir(store.path, name), want or {})
    if not bad:
        return None
    key, got = bad[0]
    if got is None:
        return f"chunk {key} is missing"
    owner = owners.find(name, got, i)
    if owner is not None:
        return (f"chunk {key} holds the bytes that frame {owner[0]} wrote as its chunk "
                f"{owner[1]} (copied over it?), not those written for frame {i}")
    try:
        store._read(name, i, digests=False)
    except IgavoxError as exc:
        return f"chunk {key} is not the one written (its digest differs): {_damage(exc, i)}"
    sound = " and passes its crc32c checksum" if store.layout_version >= 2 else ""
    return (f"chunk {key} is not the one written: its digest differs from the frame "
            f"record's, yet it decodes{sound} (a chunk of another store?)")


def _verify_frame(store, i: int, r: dict, fields: dict, adding: set, deep: bool,
                  owners: _Owners) -> list[Problem]:
    out, labels, decoded = [], None, {}
    for name in store._paths(adding=True):
        base, level = split_level(name)
        field = fields.get(base[7:]) if base.startswith("fields/") else None
        if field is not None and field.name not in r["stats"]:
            if field.name not in adding:        # (a field being added is not there yet)
                out.append(Problem(frame=i, array=name, what="the frame record has no "
                                   "statistics of this field (edited by hand?)"))
            continue
        bad = _chunk_problem(store, name, i, r, owners)
        if bad is None and (deep or name not in (r.get("digests") or {})):
            try:
                values = store._read(name, i, digests=False)
            except IgavoxError as exc:
                values, bad = None, _damage(exc, i)
            if level:
                # a coarser level: no statistics of its own; it must be the level above
                # it downsampled (when that was decoded too)
                above = decoded.get(level_path(base, level - 1))
                decoded[name] = values
                if values is not None and above is not None:
                    want = (downsample_labels(above) if field is None
                            else downsample_mean(above))
                    if not np.array_equal(values, want, equal_nan=field is not None):
                        bad = (f"level {level} is not level {level - 1} downsampled "
                               f"({int(np.sum(values != want))} voxels differ)")
            elif values is not None and field is not None:
                bad = _stats_problem(values, r["stats"][field.name], field.dtype)
                if bad is None and labels is not None:
                    n = int(np.count_nonzero(~np.isnan(values) & (labels == 0)))
                    bad = (f"{n} voxels hold a value of this field but no label" if n
                           else None)
            elif name == LABELS_PATH:
                labels = values         # (the fields decoded next must lie inside them)
            if not level and (name == LABELS_PATH or name.startswith("fields/")):
                decoded[name] = values
        if bad:
            out.append(Problem(frame=i, array=name, what=bad))
    return out


def verify(store, *, frames=None, deep: bool = False, progress=None) -> list[Problem]:
    """Check the chunks of every done frame of ``store`` (a :class:`~igavox.store.VoxelStore`).

    Parameters
    ----------
    store : VoxelStore
    frames : sequence of int, optional
        Stored frames to check (default: every done frame).
    deep : bool
        Also decode every chunk and recompute each frame's statistics (count
        inside, minimum, maximum per field; every voxel with a field value
        labelled), also where the chunk digests already show that the bytes
        are those written.
    progress : callable, optional
        ``progress(done, total)`` after each frame.

    Returns
    -------
    list of Problem
        Empty when the chunks are sound.
    """
    recs = store._meta["frames"]
    todo = [i for i in (range(store.n_frames) if frames is None else frames)
            if recs[i] is not None]
    fields = {f.name: f for f in store.fields + store._adding()}
    adding = {f.name for f in store._adding()}
    owners = _Owners(recs)
    out: list[Problem] = []
    for k, i in enumerate(todo):
        out += _verify_frame(store, i, recs[i], fields, adding, deep, owners)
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
        if p.fix != "rewrite" or p.frame is None:
            continue                  # metadata: rebuilt by igavox.store.verify
        base = split_level(p.array or "")[0]
        name = base[7:] if base.startswith("fields/") else None
        if name in added_names:
            fields.add(name)
            r = m["frames"][p.frame]
            if r is not None:
                r["stats"].pop(name, None)
                for part in ("chunks", "digests"):
                    for arr in [a for a in r.get(part, {}) if split_level(a)[0] == base]:
                        r[part].pop(arr, None)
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
