"""A published viewer: a static folder any web host serves, no Python behind it.

:func:`publish` writes ``SITE/index.html``, the viewer's ES modules in
``SITE/static/`` and, in ``SITE/data/``, every answer the page would ask the
server for, precomputed from the same functions the server answers with
(:class:`.data.StoreSource`, :mod:`.views`, :mod:`.sections`), so a published
page draws the bytes ``igavox view`` sends:

``data/manifest.json``
    ``format`` (:data:`FORMAT`), ``version``, ``id`` (random, new at each
    publish: the page names the data files ``?v=ID``, so that a browser's cache
    never mixes the files of two publishes), ``meta`` (``/api/meta``),
    ``first_view`` (the store's first view, before the camera and planes are
    framed for a canvas), ``density`` (each written frame's default density),
    ``colormaps`` (the 256-row RGB tables of the first view's colormaps),
    ``levels`` and ``bits`` published, ``volumes`` (each field's
    payload shape and dtype per bits and level), ``labels`` (each frame's
    labels dtype and largest label), ``constants`` (igavox.view's numbers the
    page's resolver uses: the default camera direction, margin and size, the
    highlight dimming, the table size) and ``files`` (the path templates below).
``data/field/<k>/<bits>/<level>/<frame>.gz``
    The field payload of :mod:`.payloads` (field ``k`` in ``meta.fields``),
    quantized over the field's global range at 8 (and 16) bits, levels
    ``0 .. levels - 1`` (each coarser by 2 per axis), gzip.
``data/brick/<k>/<bits>/<level>/<frame>/<z>_<y>_<x>.gz``
    For a grid of at least :data:`.payloads.BRICK_MIN_EDGE` voxels on every axis
    (or ``bricks=SIZE``): the level-0 field payload cut into bricks with their
    apron (:mod:`.bricks`, the bytes of the server's ``/api/brick``), only those
    the occupancy says may hold the model (the others are all empty, and the page
    never asks for them); with ``levels`` 3, level 1's too (the page draws them
    between its coarse level 2 and level 0).  The manifest's ``bricks`` gives
    ``size``, ``level`` (0), ``counts`` (level 0's bricks per axis, z, y, x),
    ``levels`` and ``counts_by_level``; absent: no bricks.
``data/labels/<frame>.gz``, ``data/occupancy/<frame>.gz``
    The labels and the occupancy grid, gzip.
``data/colormaps.json``
    The 256-row RGB table (cmap's, :func:`igavox.view.tables.colormap_table`) of
    every colormap preset, its ``_r`` and the labels' default, read when a view
    names one the manifest does not hold.
``data/histograms.json``
    Per field, each written frame's counts over its global range
    (``/api/histogram``, 128 bins) and their ``edges``.

The files are gzip streams whatever the host does: the page checks the magic
bytes and inflates them itself (a host that adds ``Content-Encoding: gzip``
hands over the inflated bytes, which the page takes as they are).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from html import escape as _escape
from typing import Any, Callable

import numpy as np

from ..errors import IgavoxError
from ..version import __version__
from ..output.atomic import (OutputError, fsync_path, remove_stale, temporary_name,
                             write_error, writing)
from ..output.targets import target_lock
from ..selection import parse_frames
from ..view.nodes import LabelStyle
from ..view.spec import COLORMAP_PRESETS, ViewSpec
from ..view.tables import colormap_table
from . import views
from .bricks import brick_counts, brick_of_payload, occupied_bricks
from .data import MAX_LEVEL, StoreSource
from .payloads import BRICK, BRICK_MIN_EDGE, BRICK_SIZES
from .sections import Sections
from .sitefiles import SiteWriter
from .sitepartial import PartialSite

__all__ = ["publish", "read_manifest", "FORMAT", "MANIFEST", "HIST_BINS"]

#: the manifest's ``format``; a folder whose ``data/manifest.json`` says it is a site
FORMAT = "igavox-site"
MANIFEST = "data/manifest.json"
#: bins of the published histograms (the server's default)
HIST_BINS = 128
_MARK = '<html lang="en">'


def read_manifest(site) -> dict[str, Any] | None:
    """The manifest of a published site folder, or None when ``site`` is not one."""
    path = os.path.join(os.fspath(site), *MANIFEST.split("/"))
    try:
        with open(path, encoding="utf-8") as fh:
            m = json.load(fh)
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("format") == FORMAT else None


def _check_target(site: str, overwrite: bool) -> None:
    """Refuse an output that is a file or a link, or a folder with content that is not
    a site (unless ``overwrite``)."""
    if not os.path.lexists(site):
        return
    if os.path.islink(site) or not os.path.isdir(site):
        raise IgavoxError(f"{site}: exists and is not a folder; give another name")
    if not overwrite and os.listdir(site) and read_manifest(site) is None:
        raise IgavoxError(f"{site}: a folder that is not a published igavox site; refused "
                          "(give a new name or an empty folder, or --overwrite to replace "
                          "it and everything in it)")


def _open(store) -> StoreSource:
    path = os.fspath(store)
    if not os.path.exists(path):
        raise IgavoxError(f"{path}: no such store")
    source = StoreSource(path)
    s = source.store()
    done = s.done_frames()
    if not s.complete or not done.all():
        raise IgavoxError(f"{path}: the store is incomplete ({int(done.sum())} of "
                          f"{len(done)} frames written); finish it (run the same "
                          "igavox voxelize again) before publishing")
    return source


def _index_html(static: dict[str, bytes], name: str) -> bytes:
    """The viewer's page, marked as a published site (main.js reads the data from
    ``data/`` instead of the server's ``/api/``)."""
    html = static["index.html"].decode("utf-8")
    if _MARK not in html:
        raise IgavoxError("the viewer's index.html has no <html lang=\"en\"> to mark")
    html = html.replace(_MARK, '<html lang="en" data-igavox-site="data/">', 1)
    html = html.replace("<title>igavox view</title>", f"<title>igavox: {_escape(name)}</title>", 1)
    # no icon to ask the host for (igavox view answers /favicon.ico itself)
    return html.replace("</head>", '<link rel="icon" href="data:,">\n</head>', 1).encode()


def _colormaps(names) -> dict[str, list[float]]:
    """The 256-row RGB tables of the colormaps named (the rows one after the other)."""
    out = {}
    for n in names:
        if isinstance(n, str) and n not in out:
            out[n] = [round(float(x), 7) for x in colormap_table(n).ravel()]
    return out


def _first_colormaps(first: dict) -> list:
    """The colormaps of the first view's tables (the manifest carries them: the first
    picture waits for no other file)."""
    defaults = ViewSpec()
    return [first.get("colormap") or defaults.colormap,
            (first.get("labels") or {}).get("colormap") or defaults.labels.colormap]


def _all_colormaps(first: dict) -> list:
    """Every preset and its ``_r``, the labels' default and the first view's."""
    return [n for name in COLORMAP_PRESETS for n in (name, name + "_r")] + \
        [LabelStyle().colormap] + _first_colormaps(first)


def _constants() -> dict[str, Any]:
    """The numbers the page's resolver and tables (sitetables.js) use, igavox.view's."""
    from ..view import defaults, tables
    return {"direction": list(defaults.DEFAULT_DIRECTION), "margin": defaults._MARGIN,
            "size": list(defaults.DEFAULT_SIZE), "highlight_dim": tables.HIGHLIGHT_DIM,
            "table_size": tables.TABLE_SIZE}


def _site_meta(meta: dict, sel: list[int], bits, levels: int) -> dict:
    """``/api/meta`` of the site: the selected frames only, renumbered 0..len(sel)-1
    (the fields' ranges stay the store's: the payloads are the server's bytes)."""
    meta = dict(meta)
    meta["choices"] = dict(meta["choices"], bits=list(bits))
    # the first picture's coarse level must be one of those published
    meta["preview_level"] = min(meta["preview_level"], levels - 1)
    for key in ("done", "frame_ids", "frame_indices", "times"):
        meta[key] = [meta[key][i] for i in sel]
    meta.update(n_frames=len(sel), complete=True, store_frames=list(sel), field_levels=levels)
    return meta


def _first_view(source: StoreSource, v, sel: list[int]) -> dict:
    """The store's first view, its frame the selected one nearest to the store's choice."""
    first = views.initial(source, v).to_dict()
    f = first.get("frame", 0)
    first["frame"] = min(range(len(sel)), key=lambda j: (abs(sel[j] - f), j))
    return first


def _write_data(source: StoreSource, w: SiteWriter, sel: list[int], bits: tuple[int, ...],
                levels: int, progress: Callable[[int, int], None] | None,
                brick: int, partial: PartialSite, v) -> dict[str, Any]:
    meta = _site_meta(views.metadata(source, v), sel, bits, levels)
    names = [f["name"] for f in meta["fields"]]
    files = {"field": "field/{k}/{bits}/{level}/{frame}.gz", "labels": "labels/{frame}.gz",
             "occupancy": "occupancy/{frame}.gz", "histograms": "histograms.json",
             "colormaps": "colormaps.json"}
    shape = v.store.spec.grid.array_shape
    counts = brick_counts(shape, brick) if brick else None
    brick_levels = ([0, 1] if levels >= 3 else [0]) if brick else []
    by_level = {lv: brick_counts(shape, brick, lv) for lv in brick_levels}
    if brick:
        files["brick"] = "brick/{k}/{bits}/{level}/{frame}/{b}.gz"
        meta["bricks"] = dict(meta.get("bricks") or {}, size=brick, sizes=[brick],
                              levels=brick_levels)
    else:
        meta["bricks"] = None          # the page draws whole frames
    volumes: dict[str, dict] = {n: {} for n in names}
    labels, density = [], []
    sections = Sections(source)
    hists: dict[str, dict] = {n: {"frames": []} for n in names}
    occ_shape = None

    def finished(j, rec):      # every file of site frame j is on the disk
        partial.done(j, rec)
        if progress is not None:
            progress(j + 1, len(sel))
    for j, i in enumerate(sel):          # j: the site's frame, i: the store's
        if j < len(partial.records):     # finished by a run before: reported at once
            rec = partial.records[j]
            if progress is not None and j + 1 == len(partial.records):
                progress(j + 1, len(sel))
        else:
            rec = _write_frame(source, v, w, j, i, names, bits, levels, files, brick,
                               brick_levels, by_level, sections)
            w.after_written(lambda j=j, rec=rec: finished(j, rec))
        for name in names:
            hists[name]["frames"].append(rec["histograms"][name]["counts"])
            hists[name].update({k: rec["histograms"][name][k] for k in ("range", "edges",
                                                                        "bins")})
            volumes[name].update(rec["volumes"][name])
        labels.append(rec["labels"])
        occ_shape = rec["occupancy_shape"]
        density.append(rec["density"])
    w.finish()
    source.check(v)          # the store did not change while it was read
    w.json("data/" + files["histograms"], hists)
    first = _first_view(source, v, sel)
    w.json("data/" + files["colormaps"], _colormaps(_all_colormaps(first)))
    return {"format": FORMAT, "version": 1, "id": secrets.token_hex(8),
            "meta": meta, "first_view": first,
            "density": density, "colormaps": _colormaps(_first_colormaps(first)),
            "bits": list(bits),
            "levels": levels, "volumes": volumes, "labels": labels, "files": files,
            "constants": _constants(),
            "occupancy_shape": occ_shape,
            **({"bricks": {"size": brick, "level": 0, "counts": list(counts),
                           "levels": brick_levels,
                           "counts_by_level": {str(lv): list(c) for lv, c in by_level.items()}}}
               if brick else {})}


def _write_frame(source, v, w, j, i, names, bits, levels, files, brick, brick_levels,
                 by_level, sections) -> dict[str, Any]:
    """Site frame ``j`` (the store's ``i``) handed to the writer; its record
    (:mod:`.sitepartial`): what the manifest and the histograms take of it."""
    occ, occ_d = source.occupancy_frame(i, version=v)
    wanted = {lv: np.argwhere(occupied_bricks(occ, brick << lv, by_level[lv]))
              for lv in brick_levels}
    volumes: dict[str, dict] = {n: {} for n in names}
    hists = {}
    for k, name in enumerate(names):
        for b in bits:
            for level in range(levels):
                arr, d = source.field_frame(name, i, b, level, version=v)
                volumes[name].setdefault(str(b), {})[str(level)] = {
                    "shape": d["shape"], "dtype": d["dtype"], "scale": d["scale"]}
                w.array("data/" + files["field"].format(k=k, bits=b, level=level, frame=j),
                        arr)
                for zyx in wanted.get(level, ()):   # /api/brick's bytes, cut from it
                    w.array("data/" + files["brick"].format(
                        k=k, bits=b, level=level, frame=j, b="_".join(map(str, zyx))),
                        brick_of_payload(arr, tuple(zyx), brick))
        h = sections.histogram(name, str(i), HIST_BINS)
        hists[name] = {key: h[key] for key in ("counts", "range", "edges", "bins")}
    lab, d = source.labels_frame(i, version=v)
    w.array("data/" + files["labels"].format(frame=j), lab)
    w.array("data/" + files["occupancy"].format(frame=j), occ)
    return {"labels": {"dtype": d["dtype"], "shape": d["shape"], "max_label": d["max_label"]},
            "density": source.chord_density(i, v), "histograms": hists, "volumes": volumes,
            "occupancy_shape": occ_d["shape"]}


def _replace(tmp: str, final: str) -> None:
    """``tmp`` to ``final``; an existing site there is moved aside first, then removed."""
    old = None
    if os.path.lexists(final):
        if os.path.isdir(final) and not os.listdir(final):
            os.rmdir(final)
        else:
            old = temporary_name(final, ".old")
            os.replace(final, old)
    try:
        os.replace(tmp, final)
    except OSError:
        if old is not None:
            os.replace(old, final)
        raise
    fsync_path(os.path.dirname(final))
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def publish(store, site, *, frames: str | None = None, bits=(8,),
            levels: int = MAX_LEVEL + 1, overwrite: bool = False, bricks: int | None = None,
            progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Write a static viewer site of a complete store (see module doc).

    Parameters
    ----------
    store : str or path-like
        A complete voxel store.
    site : str or path-like
        The output folder: new, empty, or a site published before (replaced).
        Written in ``.<site>.publishing`` beside it (:mod:`.sitepartial`: a stopped
        publish resumes), then renamed.
    frames : str, optional
        The store's frames to publish, ``START:STOP:STEP``
        (:func:`igavox.selection.parse_frames`; default all); the site numbers
        them from 0, its metadata's ``store_frames`` lists the store's.
    bits : sequence of {8, 16}
        The quantizations published (the page's ``bits`` choices).
    levels : int
        Field levels ``0 .. levels - 1`` (1 to ``MAX_LEVEL + 1``); the page's first
        picture and playback fall back on the coarser ones.
    overwrite : bool
        Replace a folder at ``site`` that is not a site too (with all it holds).
    bricks : int, optional
        The level-0 brick edge to publish bricks of (one of
        :data:`.payloads.BRICK_SIZES`), 0 for none; default :data:`.payloads.BRICK`
        for a grid of at least :data:`.payloads.BRICK_MIN_EDGE` voxels on every
        axis, else none.
    progress : callable, optional
        ``progress(frames_done, n_frames)`` after each frame is on the disk; the
        frames a stopped run finished are one call, before the first new frame.

    Returns
    -------
    dict
        ``site`` (its absolute path), ``files``, ``bytes`` written and ``frames``.

    Raises
    ------
    IgavoxError
        No such store, an incomplete store, an output that is not a site, bad
        options; :class:`~igavox.output.atomic.OutputError` when writing fails
        (nothing is left at ``site``).
    """
    bits = tuple(sorted({int(b) for b in bits}))
    if not bits or any(b not in (8, 16) for b in bits):
        raise IgavoxError(f"bits: {list(bits)}; give 8, 16 or both")
    if not (isinstance(levels, int) and 1 <= levels <= MAX_LEVEL + 1):
        raise IgavoxError(f"levels: {levels!r}; give 1 to {MAX_LEVEL + 1}")
    if bricks is not None and bricks != 0 and bricks not in BRICK_SIZES:
        raise IgavoxError(f"bricks: {bricks!r}; give 0 (none) or one of "
                          f"{', '.join(map(str, BRICK_SIZES))}")
    final = os.path.abspath(os.fspath(site))
    source = _open(store)
    if bricks is None:
        big = min(source.store().spec.grid.array_shape) >= BRICK_MIN_EDGE
        bricks = BRICK if big else 0
    sel = parse_frames(frames, source.store().n_frames, of="store")
    root = source.root
    if os.path.commonpath([root, final]) in (root, final):
        raise IgavoxError(f"{final}: inside the store {root}, or the store inside it; "
                          "give a folder beside the store")
    _check_target(final, overwrite)
    if not os.path.isdir(os.path.dirname(final)):
        raise IgavoxError(f"{final}: the folder {os.path.dirname(final)} does not exist")
    remove_stale(final)
    with target_lock(final):           # one publisher of SITE at a time
        return _publish(source, final, sel, bits, levels, bricks, progress)


def _publish(source, final, sel, bits, levels, bricks, progress) -> dict[str, Any]:
    v = source.version()
    plan = {"store": source.root, "frames": sel, "identities": [v.identity(i) for i in sel],
            "bits": list(bits), "levels": levels, "bricks": bricks, "site_format": FORMAT,
            "igavox": __version__}       # another igavox may encode payloads otherwise
    with writing(final):
        partial = PartialSite(final, plan)
    w = SiteWriter(partial.root)
    try:
        from .server import static_files
        static = static_files()
        for name, body in sorted(static.items()):
            if name != "index.html":
                w.write(f"static/{name}", body)
        w.write("index.html", _index_html(static, source.name))
        manifest = _write_data(source, w, sel, bits, levels, progress, bricks, partial, v)
        w.json(MANIFEST, manifest)
        partial.seal()
        w.sync()
        _replace(partial.root, final)
    except OSError as exc:
        w.abort()
        raise OutputError(f"{write_error(final, exc)} (the {partial.finished} frames "
                          f"finished are kept in {partial.root}: run the same command "
                          "again to resume)") from None
    except BaseException:
        w.abort()      # no thread writes into the folder after this
        raise
    resumed = len(partial.records)
    files, nbytes = w.files, w.nbytes
    if resumed:           # the files of the frames written before count too
        files, nbytes = _tree_size(final)
    return {"site": final, "files": files, "bytes": nbytes, "frames": len(manifest["labels"]),
            "resumed": resumed}


def _tree_size(root: str) -> tuple[int, int]:
    files = nbytes = 0
    for d, _, names in os.walk(root):
        files += len(names)
        nbytes += sum(os.path.getsize(os.path.join(d, n)) for n in names)
    return files, nbytes
