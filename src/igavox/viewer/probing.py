"""Probes for the viewer: the record at a point, its series, and the point under the cursor.

The page asks the server rather than reading its own textures: the server has
the float field values, the labels and the tables the renderers draw with
(:mod:`igavox.view.tables`), so a pick follows the same opacity rule as the
picture, and the page keeps no CPU copy of the volumes (a 256R frame is 34 MB
at 8 bit).  A hover is one small request (the page sends at most one at a
time).  Records are those of :func:`igavox.view.probe.probe`.
"""

from __future__ import annotations

import collections
import math
import threading
from typing import Any

import numpy as np

from ..errors import IgavoxError
from .. import linalg
from ..view.probe import Prober
from ..view.tables import label_table, transfer_function, visible_patches
from .data import BadRequest, StoreSource

__all__ = ["Probes", "first_opaque"]

_KEPT = 2             # decoded frames kept for picks (the hovered frame, a neighbour)
_PROBE_BYTES = 768 << 20   # decoded frame arrays kept for probes (a series reads them all)


def _point(body, key: str) -> np.ndarray:
    v = body.get(key) if isinstance(body, dict) else None
    if not (isinstance(v, list) and len(v) == 3
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)):
        raise BadRequest(f"body: {key!r} must be three numbers")
    a = np.asarray(v, np.float64)
    if not np.all(np.isfinite(a)):
        raise BadRequest(f"body: {key!r} must be finite")
    return a


def first_opaque(spec, grid, labels, values, origin, direction, n_patches: int):
    """The first sample along a ray whose opacity under ``spec`` is above zero.

    Samples every half voxel from the ray's entry into the grid's box, each
    the voxel containing it (nearest): in the field view a sample counts where
    the voxel is inside, its patch drawn and the transfer function's opacity
    at its value above zero; in the label view where its patch's opacity is;
    samples on the removed side of a clip plane never count.  A slice plane
    (enabled, opacity above zero) counts where the ray crosses it in a drawn
    voxel not clipped away, when that is nearer.

    Parameters
    ----------
    spec : ViewSpec
        Resolved.
    grid : VoxelGrid
    labels : (Z, Y, X) int
    values : (Z, Y, X) float or None
        The view's field (None in the label view).
    origin, direction : (3,) float64
        The ray (``direction`` need not be unit).

    Returns
    -------
    (3,) float64 or None
    """
    d = np.asarray(direction, np.float64)
    n = float(np.sqrt(linalg.dot(d, d)))
    if not n > 0:
        return None
    d = d / n
    hit = _volume_hit(spec, grid, labels, values, origin, d, n_patches) if spec.volume \
        else None
    best = None if hit is None else float(linalg.dot(hit - origin, d))
    for s in _slice_hits(spec, grid, labels, origin, d, n_patches):
        if best is None or s < best:
            best, hit = s, origin + s * d
    return hit


def _drawn(spec, grid, labels, pts, n_patches):
    """Whether points fall in voxels of drawn patches, on the kept side of every clip plane."""
    lo = np.asarray(grid.origin, np.float64)
    ijk = np.floor((pts - lo) / grid.spacing).astype(np.int64)
    inb = np.all((ijk >= 0) & (ijk < np.asarray(grid.shape)), axis=1)
    ijk = np.clip(ijk, 0, np.asarray(grid.shape) - 1)
    lab = labels[ijk[:, 2], ijk[:, 1], ijk[:, 0]].astype(np.int64)
    vis = visible_patches(spec, n_patches)
    ok = inb & (lab > 0) & (lab <= n_patches)
    ok[ok] &= vis[lab[ok]] > 0
    for p in spec.planes:
        if p.enabled and p.mode == "clip":
            ok &= linalg.dot(pts - np.asarray(p.point), np.asarray(p.normal, np.float64)) >= 0
    return ok, ijk, lab


def _slice_hits(spec, grid, labels, origin, d, n_patches):
    out = []
    for p in spec.planes:
        nrm = np.asarray(p.normal, np.float64)
        den = float(linalg.dot(d, nrm))
        if not (p.enabled and p.mode == "slice" and p.opacity > 0) or den == 0:
            continue
        s = float(linalg.dot(np.asarray(p.point) - origin, nrm)) / den
        if s > 0 and _drawn(spec, grid, labels, (origin + s * d)[None], n_patches)[0][0]:
            out.append(s)
    return out


def _volume_hit(spec, grid, labels, values, origin, d, n_patches):
    lo = np.asarray(grid.origin, np.float64)
    hi = lo + np.asarray(grid.shape, np.float64) * grid.spacing
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / d, (hi - origin) / d
    tmin = np.where(d == 0, np.where((origin >= lo) & (origin <= hi), -np.inf, np.inf),
                    np.minimum(t1, t2))
    tmax = np.where(d == 0, np.where((origin >= lo) & (origin <= hi), np.inf, -np.inf),
                    np.maximum(t1, t2))
    t0, t3 = max(float(np.max(tmin)), 0.0), float(np.min(tmax))
    if not t3 > t0:
        return None
    h = grid.spacing / 2
    ts = t0 + (np.arange(int(math.ceil((t3 - t0) / h))) + 0.5) * h
    pts = origin + ts[:, None] * d
    ok, ijk, lab = _drawn(spec, grid, labels, pts, n_patches)
    if values is None:
        alpha = label_table(spec, n_patches)[:, 3]
        ok[ok] &= alpha[lab[ok]] > 0
    else:
        tf = transfer_function(spec)
        v = values[ijk[:, 2], ijk[:, 1], ijk[:, 0]].astype(np.float64)
        ok &= np.isfinite(v)
        x = np.clip((v[ok] - tf.vmin) / (tf.vmax - tf.vmin), 0, 1) * 255
        i0 = np.floor(x).astype(np.int64)
        i1 = np.minimum(i0 + 1, 255)
        a = tf.table[:, 3].astype(np.float64)
        ok[ok] = a[i0] + (a[i1] - a[i0]) * (x - i0) > 0
    hit = np.flatnonzero(ok)
    return pts[hit[0]] if len(hit) else None


class Probes:
    """The viewer's probes of one store (the model, when given, checked once).

    Parameters
    ----------
    source : StoreSource
    model : Model, optional
    """

    def __init__(self, source: StoreSource, model=None):
        self.source = source
        self._base = Prober(source.store(), model, cache_bytes=_PROBE_BYTES)
        self._lock = threading.Lock()
        self._frames: collections.OrderedDict = collections.OrderedDict()

    @property
    def exact(self) -> bool:
        return self._base.exact is not None

    def _prober(self, v) -> Prober:
        return self._base.with_store(v.store)

    def record(self, point, t, follow: bool = False) -> dict[str, Any]:
        """The record of ``point`` at stored frame ``t`` (``follow``: of the material point
        found in the first written frame)."""
        def at(v):
            i = self.source.frame_index(t, v)
            pr = self._prober(v)
            if not follow:
                return pr.at(point, i)
            first = int(np.flatnonzero(v.store.done_frames())[0])
            return pr.records(point, sorted({first, i}), follow=True)[-1 if i != first else 0]
        return self._run(at)

    def series(self, point, follow: bool = False, fields=None) -> list[dict[str, Any]]:
        """One record per written frame (of ``fields`` only, when given)."""
        return self._run(lambda v: self._prober(v).only(fields).records(point, None,
                                                                         follow=follow))

    def pick(self, body) -> dict[str, Any]:
        """``{"point": the first opaque sample or None, "record": its probe or None}`` of
        the ray ``origin + s direction`` in the view ``body["view"]`` at frame
        ``body["t"]`` (default: the view's frame)."""
        from . import views
        if not isinstance(body, dict):
            raise BadRequest("body: expected a JSON object with 'view', 'origin', 'direction'")
        origin, direction = _point(body, "origin"), _point(body, "direction")

        def at(v):
            spec = views.resolved(body.get("view") or {}, self.source, version=v)
            t = body.get("t", spec.frame)
            i = self.source.frame_index(t if not isinstance(t, bool) else None, v)
            field = spec.field if spec.mode == "field" else None
            labels, values = self._frame(v, i, field)
            pt = first_opaque(spec, v.store.spec.grid, labels, values, origin, direction,
                              max(self.source.label_max(v), 1))
            return {"frame": i, "point": None if pt is None else [float(c) for c in pt],
                    "record": None if pt is None else self._prober(v).at(pt, i)}
        return self._run(at)

    def _frame(self, v, i: int, field):
        key = (v.layout, v.identity(i), field)
        with self._lock:
            got = self._frames.get(key)
        if got is None:
            data = v.store.read_frame(i, fields=() if field is None else (field,), xi=False)
            got = (data["labels"], None if field is None else data["fields"][field])
            with self._lock:
                self._frames[key] = got
                while len(self._frames) > _KEPT:
                    self._frames.popitem(last=False)
        return got

    def _run(self, fn):
        try:
            return self.source.at(None, fn)
        except BadRequest:
            raise
        except IgavoxError as exc:
            if type(exc) is IgavoxError:       # the probe's own refusals: the request's fault
                raise BadRequest(str(exc)) from None
            raise


def add_routes(app, probes: Probes, pool) -> None:
    """Add ``/api/probe``, ``/api/probe/series`` and ``/api/pick`` to the viewer's aiohttp
    ``app``; the work runs in ``pool`` (the server's frame threads)."""
    import asyncio

    from aiohttp import web

    from .http import coordinate, json_body, query

    def point(request):
        return [coordinate(request, k) for k in ("x", "y", "z")]

    def follow(request) -> bool:
        f = query(request, "follow", "0")
        if f not in ("0", "1"):
            raise BadRequest(f"follow must be 0 or 1, not {f[:40]!r}")
        return f == "1"

    async def run(fn, *args):
        return await asyncio.get_running_loop().run_in_executor(pool, fn, *args)

    async def probe(request):
        p, t, f = point(request), query(request, "t"), follow(request)
        return web.json_response(await run(probes.record, p, t, f))

    async def probe_series(request):
        p, f = point(request), follow(request)
        names = query(request, "fields", required=False)
        names = None if names is None else [n for n in names.split(",") if n]
        return web.json_response({"exact": probes.exact,
                                  "records": await run(probes.series, p, f, names)})

    async def pick(request):
        return web.json_response(await run(probes.pick, await json_body(request)))

    app.router.add_get("/api/probe", probe)
    app.router.add_get("/api/probe/series", probe_series)
    app.router.add_post("/api/pick", pick)
