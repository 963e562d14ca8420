"""``igavox check``: a store's metadata against its spec and records, then its chunks.

The chunks are :mod:`.integrity`'s part; first this module checks what they
are read through, each problem naming its frame, array or metadata key:

* the ``igavox`` attribute's shape (:mod:`.records`): a string where an
  object is, a negative count, a missing key;
* the spec against the digest of each of its keys recorded at creation and
  the digest of the whole spec each frame record holds (:mod:`.digests`): a
  grid, frames or times edited by hand;
* each record's model frame (its diagnostics' ``frame``) against the spec's
  ``frame_indices``;
* the totals (``field_stats``, ``timings``, ``complete``) against what the
  frame records add up to;
* the ``ome`` attributes (the grid's spacing and origin, the first time and
  the time step) against the spec;
* each array's ``zarr.json`` (missing, unreadable, or another shape, dtype,
  chunking, fill value or codecs than the spec gives) and the groups'.

:func:`check_store` then opens the store, malformed records set aside, and
checks the chunks of the frames whose records are sound.  With ``repair`` it
rebuilds what the spec and the records determine (an array's or group's
``zarr.json``, the OME attributes, the totals), sets malformed records to
null and marks damaged frames not done (the same ``voxelize`` command then
rewrites them).  A spec edited by hand it cannot restore: it says so, and
changes nothing.
"""

from __future__ import annotations

import copy
import json
import os
import re
from dataclasses import dataclass, field as dc_field
from typing import Callable

import zarr

from ..errors import IgavoxError
from . import document as _doc, fsio
from .create import array_definitions, group_definitions, io_errors
from .document import RECORDS_NODE
from .digests import spec_digest, spec_key_digests
from .integrity import Problem, repair as _repair, verify as _verify
from .layout import ome_attribute
from .remote_lock import lock_for
from .records import kind, meta_problems, totals
from .spec import ATTR_KEY, LAYOUT_VERSION, FieldSpec, StoreSpec, _ranges
from .zarrstore import VoxelStore

__all__ = ["CheckReport", "check_store"]

_FRAME_KEY = re.compile(r"igavox\.frames\[([0-9]+)\]")
#: what an array's zarr.json must say, as the spec gives it
_ARRAY_KEYS = ("node_type", "shape", "data_type", "chunk_grid", "chunk_key_encoding",
               "fill_value", "dimension_names")


@dataclass
class CheckReport:
    """What :func:`check_store` found and did.

    Attributes
    ----------
    path : str
    problems : list of Problem
        Empty when the store is sound.
    n_frames : int or None
        The spec's frames (``None``: the spec is unreadable).
    frames_checked : int
        Done frames whose chunks were checked.
    layout : int or None
    deep : bool
    digests : {"all", "some", "none"}
        Whether the checked frames' records hold chunk digests (older ones do
        not: their chunks are decoded and checked against their statistics).
    not_verified : str or None
        Why no chunk was checked, if none was.
    repaired : dict or None
        With ``repair``: ``frames`` marked not done, added ``fields`` to add
        again, ``metadata`` rebuilt (keys).
    unrepaired : list of Problem
        Problems ``repair`` left (the message of each says what to do).
    """

    path: str
    problems: list[Problem] = dc_field(default_factory=list)
    n_frames: int | None = None
    frames_checked: int = 0
    layout: int | None = None
    deep: bool = False
    digests: str = "all"
    not_verified: str | None = None
    repaired: dict | None = None
    unrepaired: list[Problem] = dc_field(default_factory=list)


@dataclass
class _Context:
    meta: dict
    spec: StoreSpec | None = None
    layout: int | None = None
    fields: list[FieldSpec] | None = None      # every field, complete and being added
    top: int = 0                               # the largest label of the done frames
    spec_trusted: bool = True                  # not shown to be edited
    spec_verified: bool = False                # and digests were there to show it
    malformed: set[int] = dc_field(default_factory=set)     # records of the wrong shape
    bad_records: set[int] = dc_field(default_factory=set)   # those and other wrong ones
    arrays_broken: bool = False


def _first_difference(got, want, where: str = "") -> str | None:
    """The first JSON path at which ``got`` and ``want`` differ, with both values."""
    if isinstance(got, dict) and isinstance(want, dict):
        for k in list(want) + [k for k in got if k not in want]:
            d = _first_difference(got.get(k), want.get(k), f"{where}.{k}" if where else k)
            if d:
                return d
        return None
    flat = all(not isinstance(x, (dict, list)) for x in [*(got or []), *(want or [])]
               ) if isinstance(got, list) and isinstance(want, list) else False
    if isinstance(got, list) and isinstance(want, list) and len(got) == len(want) \
            and not flat:                       # (a list of numbers: named whole)
        for j, (a, b) in enumerate(zip(got, want)):
            d = _first_difference(a, b, f"{where}[{j}]")
            if d:
                return d
        return None
    if got == want and type(got) is type(want):
        return None
    text = [json.dumps(v, default=str)[:80] for v in (got, want)]
    return f"{where or 'it'}: stored {text[0]}, the spec gives {text[1]}"


def _read_root(path: str) -> tuple[dict, dict, str | None]:
    """``(igavox metadata, root attributes, why the records are unreadable or None)``.

    Layout 3: the metadata merges the root's attribute and the records node's.
    """
    if fsio.is_url(path):
        fsio.check_store_url(path, writing=False)
    elif not os.path.isdir(path):
        raise IgavoxError(f"{path}: no such voxel store" if not os.path.exists(path)
                          else f"{path}: is a file, not a voxel store (a directory)")
    try:
        attrs = zarr.open_group(fsio.zarr_store(path, read_only=True), mode="r",
                                zarr_format=3).attrs.asdict()
    except IgavoxError:
        raise
    except Exception as exc:   # zarr raises many kinds for a foreign directory
        raise IgavoxError(f"{path}: not a Zarr v3 group ({type(exc).__name__}: "
                          f"{exc})") from None
    if ATTR_KEY not in attrs:
        raise IgavoxError(f"{path}: a Zarr group but not an igavox voxel store "
                          f"(no '{ATTR_KEY}' attribute)")
    meta, lost = attrs[ATTR_KEY], None
    if _doc.split_layout(meta) and meta.get("layout_version") <= LAYOUT_VERSION:
        try:
            meta = _doc.merge(meta, _doc.read_records(path))
        except IgavoxError as exc:
            lost = str(exc).removeprefix(f"{path}: the frame records ({RECORDS_NODE}"
                                         "/zarr.json) ")
    return meta, attrs, lost


def _spec_problems(ctx: _Context, out: list[Problem]) -> None:
    """The spec against its digests: at creation (each key) and in each frame record."""
    meta, raw = ctx.meta, ctx.meta["spec"]
    recorded = meta.get("spec_digests")
    if isinstance(recorded, dict):
        ctx.spec_verified = True
        now = spec_key_digests(raw)
        for k in sorted(set(now) | set(recorded)):
            if now.get(k) != recorded.get(k):
                ctx.spec_trusted = False
                what = ("is missing" if k not in now else "is not in the spec recorded at "
                        "creation" if k not in recorded else "differs from the value the "
                        "store was created with (its digest recorded at creation differs)")
                out.append(Problem(key=f"igavox.spec.{k}", what=f"{what}: edited by hand? "
                                   "restore it (--repair cannot: the frames were "
                                   "voxelized with the original)", fix=""))
    want = spec_digest(raw)
    frames = meta["frames"] if isinstance(meta.get("frames"), list) else []
    other = [i for i, r in enumerate(frames) if i not in ctx.bad_records and r is not None
             and r.get("spec_digest", want) != want]
    ctx.spec_verified |= any(isinstance(r, dict) and "spec_digest" in r for r in frames)
    if other:
        ctx.spec_trusted = False
        out.append(Problem(key="igavox.spec", what=f"frames {_ranges(other)} were written "
                           "with another spec (their records' spec digests differ): the "
                           "spec was edited by hand? restore it (--repair cannot)", fix=""))


def _record_problems(ctx: _Context, out: list[Problem]) -> None:
    """Sound records against the spec: their model frame, fields they know."""
    spec, names = ctx.spec, {f.name for f in ctx.fields or ()}
    for i, r in enumerate(ctx.meta["frames"]):
        if r is None or i in ctx.bad_records:
            continue
        model = r.get("frame", {}).get("frame")
        if model is not None and model != spec.frame_indices[i] and ctx.spec_trusted:
            ctx.bad_records.add(i)
            out.append(Problem(frame=i, key=f"igavox.frames[{i}].frame.frame", what=f"is "
                               f"model frame {model}, the spec's frame_indices give "
                               f"{spec.frame_indices[i]}"))
        elif ctx.fields is not None:
            extra = sorted(set(r["stats"]) - names)
            if extra:
                ctx.bad_records.add(i)
                out.append(Problem(frame=i, key=f"igavox.frames[{i}].stats.{extra[0]}",
                                   what="is the statistics of a field the store does not "
                                   "have"))


def _totals_problems(ctx: _Context, out: list[Problem]) -> None:
    meta = ctx.meta
    if ctx.malformed:
        return           # the totals include them: --repair recomputes them without
    stats, timings = totals(meta["frames"], ctx.fields)
    for key, got, want in (("field_stats", meta.get("field_stats"), stats),
                           ("timings", meta.get("timings"), timings)):
        if not isinstance(got, dict):
            continue                                  # reported as malformed
        for k in sorted(set(got) | set(want)):
            g, w = got.get(k), want.get(k)
            if isinstance(g, dict) and isinstance(w, dict):
                diffs = [(f".{x}", g.get(x), w.get(x)) for x in sorted(set(g) | set(w))
                         if not _same(g.get(x), w.get(x))]
            else:
                diffs = [] if _same(g, w) else [("", g, w)]
            out += [Problem(key=f"igavox.{key}.{k}{sub}", what=f"is {kind(a)} where the "
                            f"frame records give {kind(b)}", fix="metadata")
                    for sub, a, b in diffs]
    pending = [i for i, r in enumerate(meta["frames"]) if r is None]
    if meta.get("complete") is True and pending:
        out.append(Problem(key="igavox.complete", what=f"is true while frames "
                           f"{_ranges(pending)} are not done", fix="metadata"))


def _same(a, b) -> bool:
    return a == b and type(a) is type(b)


def _expected_json(defs: dict[str, dict], groups: dict[str, dict]) -> dict[str, bytes]:
    """zarr.json of each array and group, as zarr writes them for these definitions."""
    mem: dict = {}
    root = zarr.open_group(zarr.storage.MemoryStore(store_dict=mem), mode="w", zarr_format=3)
    for path, attrs in groups.items():
        root.create_group(path, attributes=attrs)
    for path, args in defs.items():
        root.create_array(path, **args)
    return {k[:-len("/zarr.json")]: v.to_bytes() for k, v in mem.items()
            if k.endswith("/zarr.json")}


def _node_problems(ctx: _Context, path: str, out: list[Problem]) -> dict[str, bytes]:
    """Arrays' and groups' zarr.json against the spec; returns those to rebuild."""
    spec = ctx.spec
    defs = array_definitions(spec, tuple(ctx.fields[len(spec.fields):]), ctx.layout)
    want = _expected_json(defs, group_definitions(spec, ctx.top))
    rebuild = {}
    for name, raw in want.items():
        w, is_array = json.loads(raw), name in defs
        f = fsio.join(path, *name.split("/"), "zarr.json")
        try:
            got = json.loads(fsio.read_bytes(f))
        except FileNotFoundError:
            got, what = None, "is missing"
        except (OSError, ValueError) as exc:
            got, what = None, f"cannot be read ({type(exc).__name__}: {exc})"
        if got is not None:
            if not isinstance(got, dict):
                got, what = None, f"is {kind(got)}, not an object"
            else:
                keys = _ARRAY_KEYS if is_array else ("node_type",)
                d = _first_difference({k: got.get(k) for k in keys}, {k: w[k] for k in keys})
                d = d or _codec_difference(got, w) if is_array else d
                if d is None and not is_array and "ome" in w["attributes"]:
                    d = _first_difference(got.get("attributes", {}).get("ome"),
                                          w["attributes"]["ome"], "attributes.ome")
                if d is None and name.startswith("fields/"):
                    d = _first_difference(got.get("attributes", {}).get(ATTR_KEY),
                                          w["attributes"][ATTR_KEY], f"attributes.{ATTR_KEY}")
                if d is None:
                    continue
                what = f"does not match the store spec ({d})"
        fix = "metadata" if got is None or ctx.spec_trusted and ctx.spec_verified else ""
        ctx.arrays_broken |= is_array or got is None     # (a group's attributes: harmless)
        rebuild[name] = raw
        out.append(Problem(key=f"{name}/zarr.json", what=what + _blame(ctx, fix), fix=fix))
    return rebuild


def _blame(ctx: _Context, fix: str) -> str:
    """Why --repair leaves a metadata file that disagrees with the spec."""
    if fix:
        return ""
    if not ctx.spec_trusted:
        return ": it follows the spec as it was created (see igavox.spec above)"
    return (": the spec or this metadata was edited by hand (no digests to tell which: "
            "written before igavox recorded them)? restore it")


def _codec_difference(got: dict, want: dict) -> str | None:
    """Codec names (and a shard's inner chunks): what decoding needs, not tuning."""
    def names(codecs):
        if not isinstance(codecs, list):
            return codecs
        return [(c.get("name"), names(c.get("configuration", {}).get("codecs")),
                 c.get("configuration", {}).get("chunk_shape"))
                if isinstance(c, dict) else c for c in codecs]
    return _first_difference(names(got.get("codecs")), names(want.get("codecs")), "codecs")


def _metadata(path: str, meta, attrs: dict, lost: str | None = None
              ) -> tuple[_Context, list[Problem], dict]:
    """Every problem of the metadata, and the zarr.json files to rebuild."""
    out: list[Problem] = []
    if lost is not None:
        out.append(Problem(key=f"{RECORDS_NODE}/zarr.json", what=f"(the frame records) "
                           f"{lost}: restore it, or voxelize into a new store", fix=""))
    if not isinstance(meta, dict):
        out.append(Problem(key=ATTR_KEY, what=f"is {kind(meta)}, not an object", fix=""))
        return _Context(meta={}), out, {}
    ctx = _Context(meta=meta)
    version = meta.get("layout_version")
    if type(version) is int and version > LAYOUT_VERSION:
        raise IgavoxError(f"{path}: store layout version {version} is not supported (this "
                          f"igavox reads 1 to {LAYOUT_VERSION})")
    if type(version) is int and version >= 1:
        ctx.layout = version
    else:
        out.append(Problem(key=f"{ATTR_KEY}.layout_version", what=f"is {kind(version)}, "
                           f"not a layout version 1 to {LAYOUT_VERSION}", fix=""))
    try:
        ctx.spec = StoreSpec.from_dict(meta["spec"]) if "spec" in meta else None
    except IgavoxError as exc:
        out.append(Problem(key=f"{ATTR_KEY}.spec", what=f"cannot be read: {exc}", fix=""))
        return ctx, out, {}
    if ctx.spec is None:
        out.append(Problem(key=f"{ATTR_KEY}.spec", what="is missing", fix=""))
        return ctx, out, {}
    if lost is not None:
        return ctx, out, {}
    for key, what in meta_problems(meta, ctx.spec.n_frames):
        m = _FRAME_KEY.match(key)
        if m:
            ctx.malformed.add(int(m.group(1)))
            ctx.bad_records.add(int(m.group(1)))
        out.append(Problem(frame=int(m.group(1)) if m else None, key=key, what=what,
                           fix="rewrite" if m else "" if key.startswith(
                               ("igavox.frames", "igavox.added", "igavox.adding",
                                "igavox.spec")) else "metadata"))
    frames_ok = not any(p.key == "igavox.frames" for p in out)
    try:
        ctx.fields = list(ctx.spec.fields) + [FieldSpec.from_dict(d) for key in
                                              ("added_fields", "adding")
                                              for d in meta.get(key, [])]
    except (IgavoxError, KeyError, TypeError, ValueError, AttributeError) as exc:
        out.append(Problem(key=f"{ATTR_KEY}.added_fields", what=f"holds a malformed field "
                           f"spec ({exc})", fix=""))
    if ctx.fields is not None and len({f.name for f in ctx.fields}) != len(ctx.fields):
        out.append(Problem(key=f"{ATTR_KEY}.added_fields", what="names a field twice (or "
                           "one voxelized with the store)", fix=""))
        ctx.fields = None
    if frames_ok:
        _spec_problems(ctx, out)
        _record_problems(ctx, out)
        if ctx.fields is not None:
            _totals_problems(ctx, out)
    rebuild = {}
    if ctx.fields is not None and ctx.layout is not None:
        want, ctx.top = ome_attribute(ctx.spec), 0
        if ctx.layout >= _doc.FIRST_SPLIT_LAYOUT and frames_ok:
            d = _doc.derived(_sound(ctx), ctx.spec)
            want, ctx.top = d["ome"], d["top"]
            if not ctx.malformed:
                _stamp_problems(meta, d["records"], out)
        d = _first_difference(attrs.get("ome"), want, "ome")
        if d:
            fix = "metadata" if ctx.spec_trusted and ctx.spec_verified else ""
            out.append(Problem(key="ome", what=f"does not match the store spec and the frame "
                               f"records ({d})" + _blame(ctx, fix), fix=fix))
        rebuild = _node_problems(ctx, path, out)
    return ctx, out, rebuild


def _sound(ctx: _Context) -> dict:
    """The metadata with the bad records set to null (as --repair leaves it)."""
    meta = dict(ctx.meta)
    meta["frames"] = [None if i in ctx.bad_records else r for i, r in enumerate(meta["frames"])]
    if ctx.fields is not None:
        meta["field_stats"] = totals(meta["frames"], ctx.fields)[0]
    return meta


def _stamp_problems(meta: dict, want: dict, out: list[Problem]) -> None:
    """The root's stamp of the records: its node and count of done frames (the digest
    changes with every commit, so that a reader following the root sees each one;
    a hand edit of the records changes it too, and is named by what it edited)."""
    got = meta.get("records")
    if not isinstance(got, dict):
        out.append(Problem(key=f"{ATTR_KEY}.records", what=f"is {kind(got)}, not the stamp "
                           "of the frame records", fix="metadata"))
        return
    for k in ("node", "frames_done"):
        if not _same(got.get(k), want[k]):
            out.append(Problem(key=f"{ATTR_KEY}.records.{k}", what=f"is {kind(got.get(k))} "
                               f"where the frame records give {kind(want[k])} (a writer "
                               "stopped between its two metadata writes?)", fix="metadata"))


def _records_usable(ctx: _Context) -> bool:
    """Whether the frame list and the fields are sound enough to recompute the totals."""
    frames = ctx.meta.get("frames")
    return (ctx.spec is not None and ctx.fields is not None and isinstance(frames, list)
            and len(frames) == ctx.spec.n_frames)


def _write_bytes(path: str, data: bytes) -> None:
    if fsio.is_url(path):      # one PUT: the old bytes or the new
        fsio.write_bytes(path, data)
        return
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _repair_metadata(path: str, ctx: _Context, problems: list[Problem],
                     rebuild: dict[str, bytes]) -> list[str]:
    """Rewrite what the spec and the sound records determine; returns the keys rebuilt."""
    done = []
    fixes = {p.key for p in problems if p.fix == "metadata"}
    with io_errors(path, "repair the metadata"):
        for name, w in rebuild.items():
            if f"{name}/zarr.json" in fixes:
                if not fsio.is_url(path):
                    os.makedirs(os.path.join(path, *name.split("/")), exist_ok=True)
                _write_bytes(fsio.join(path, *name.split("/"), "zarr.json"), w)
                done.append(f"{name}/zarr.json")
        meta = ctx.meta
        bad = sorted(ctx.bad_records)
        if not (bad or any(k.startswith(ATTR_KEY) or k == "ome" for k in fixes)) \
                or not _records_usable(ctx):
            return done
        for i in bad:
            meta["frames"][i] = None
        stats, timings = totals(meta["frames"], ctx.fields)
        meta["field_stats"], meta["timings"] = stats, timings
        meta["complete"] = meta.get("complete") is True and None not in meta["frames"]
        group = zarr.open_group(fsio.zarr_store(path, read_only=False), mode="r+",
                                zarr_format=3)
        if ctx.layout >= _doc.FIRST_SPLIT_LAYOUT:
            _doc.save(path, group, meta, ctx.spec, force=True)
        else:
            new = {ATTR_KEY: meta}
            if "ome" in fixes:
                new["ome"] = ome_attribute(ctx.spec)
            group.update_attributes(new)
    done += [k for k in sorted(fixes) if k.startswith(ATTR_KEY) or k == "ome"]
    return done


def _sanitized(path: str, ctx: _Context) -> VoxelStore:
    """The store read through its metadata with the malformed parts set aside."""
    meta = copy.deepcopy(ctx.meta)
    for i in ctx.bad_records:
        meta["frames"][i] = None
    meta["field_stats"], meta["timings"] = totals(meta["frames"], ctx.fields)
    meta["complete"] = meta.get("complete") is True
    meta.pop("spec_digests", None)              # checked above, unused by the store
    group = zarr.open_group(fsio.zarr_store(path, read_only=True), mode="r", zarr_format=3)
    store = VoxelStore(path, group, meta, False)
    store._check()
    return store


def check_store(path, *, deep: bool = False, repair: bool = False, wait: bool | float = False,
                progress: Callable[[int, int], None] | None = None) -> CheckReport:
    """Check a voxel store's metadata and the chunks of its done frames (``igavox check``).

    Parameters
    ----------
    path : str or path-like
    deep : bool
        Decode every chunk and recompute each frame's statistics, also where
        the chunk digests show that the bytes are those written (see
        :func:`igavox.store.integrity.verify`).
    repair : bool
        Rebuild the metadata the spec and the records determine, set
        malformed records to null and mark damaged frames not done (takes
        the store's writer lock).  A store with a problem it cannot repair
        (a spec edited by hand) is left unchanged.
    wait : bool or float
        With ``repair``: wait for another writer instead of failing.
    progress : callable, optional
        ``progress(done, total)`` after each frame's chunks.

    Returns
    -------
    CheckReport

    Raises
    ------
    IgavoxError
        ``path`` is not an igavox store (missing, not a Zarr v3 group, no
        ``igavox`` attribute), of a newer layout, or (``repair``) another
        process writes it.  Damage is reported, never raised.
    """
    path = fsio.normalize(path).rstrip("/") or "/"
    meta, attrs, lost = _read_root(path)
    if repair and fsio.read_only_protocol(path):
        raise IgavoxError(f"{path}: {fsio.protocol(path)}:// stores are read only; "
                          "--repair needs a writable store")
    lock = lock_for(path).acquire(wait=wait, name=path) if repair else None
    try:
        if lock is not None:
            meta, attrs, lost = _read_root(path)      # as it is now that no one writes
        ctx, problems, rebuild = _metadata(path, meta, attrs, lost)
        rep = CheckReport(path=path, n_frames=ctx.spec.n_frames if ctx.spec else None,
                          layout=ctx.layout, deep=deep)
        # a store with a problem it cannot repair (an edited spec) is left as it is
        fixable = repair and not any(p.fix == "" for p in problems)
        metadata_done = _repair_metadata(path, ctx, problems, rebuild) if fixable else []
        store = None
        try:
            if ctx.layout is None or not _records_usable(ctx):
                rep.not_verified = "the metadata above is broken"
            elif fixable:
                store = VoxelStore.open(path, mode="r+", _lock=lock)
            elif ctx.arrays_broken:
                rep.not_verified = "the arrays' metadata above is broken"
            else:
                store = _sanitized(path, ctx)
        except IgavoxError as exc:
            rep.not_verified = str(exc).removeprefix(f"{path}: ")
        chunk_problems = []
        if store is not None:
            sound = [i for i, r in enumerate(store._meta["frames"])
                     if r is not None and i not in ctx.bad_records]
            chunk_problems = _verify(store, frames=sound, deep=deep, progress=progress)
            rep.frames_checked = len(sound)
            have = [bool(store._meta["frames"][i].get("digests")) for i in sound]
            rep.digests = "all" if all(have) else "some" if any(have) else "none"
        rep.problems = problems + chunk_problems
        if repair:
            rep.unrepaired = [p for p in rep.problems if p.fix == ""]
            done = {"frames": [], "fields": []}
            if store is not None and store._writable:
                done = _repair(store, [p for p in rep.problems if p.fix == "rewrite"])
            rep.repaired = {**done, "metadata": metadata_done}
    finally:
        if lock is not None:
            lock.release()
    return rep


def describe(rep: CheckReport) -> list[str]:
    """The lines ``igavox check`` prints after the problems (what --repair did)."""
    if rep.repaired is None:
        return []
    parts, meta = [], rep.repaired["metadata"]
    rebuilt = [k for k in meta if not k.startswith(f"{ATTR_KEY}.")]
    recomputed = sorted({".".join(k.split(".")[:2]) for k in meta if k not in rebuilt})
    if rebuilt:
        parts.append(f"rebuilt {', '.join(rebuilt)} from the store spec")
    if recomputed:
        parts.append(f"recomputed {', '.join(recomputed)} from the frame records")
    if rep.repaired["frames"]:
        parts.append(f"marked frames {_ranges(rep.repaired['frames'])} not done: run the "
                     "same `igavox voxelize` command again to rewrite them")
    if rep.repaired["fields"]:
        parts.append(f"{'then ' if parts else ''}run `igavox fields add {rep.path} MODEL` "
                     f"again for {', '.join(rep.repaired['fields'])} (same settings) to "
                     "recompute them")
    if rep.unrepaired:
        names = sorted({p.line().split(": ", 1)[0] for p in rep.unrepaired})
        return [f"{rep.path}: cannot repair {'; '.join(names)} (see above), so nothing was "
                "changed: restore it, then run --repair again"]
    return [f"{rep.path}: " + "; ".join(parts)] if parts else [f"{rep.path}: nothing to repair"]
