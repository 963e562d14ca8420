"""The viewer's questions about a frame's values: ``/api/histogram`` and ``/api/slice``.

``GET /api/histogram?field=NAME[&t=I|all][&bins=N]``
    The counts of the field's finite values in ``N`` (default 128) equal bins
    over its global range, of frame ``I``, or summed over every written frame
    (``t`` absent or ``all``).  JSON; each frame's counts are kept per frame
    identity, so the transfer-function editor asks again at no cost.
``GET /api/slice?field=NAME&t=I&origin=X,Y,Z&normal=A,B,C&size=W,H[&spacing=S][&interp=linear|nearest]``
    The field resampled on a plane at any normal (:func:`.resample.resample_plane`):
    ``(H, W)`` float32 little endian, NaN outside the model, binary (gzip when
    accepted) with its axes in ``X-Igavox-Meta``.

Values are the store's own (not quantized), read at one version of the store
(:meth:`.data.StoreSource.at`).
"""

from __future__ import annotations

import asyncio
import collections
import math
import threading
import zlib

import numpy as np

from ..view.values import COORD_LIMIT
from .data import BadRequest
from .http import binary, integer, query
from .resample import LINEAR, NEAREST, histogram, resample_plane

__all__ = ["Sections", "add_routes", "MAX_BINS", "MAX_SLICE"]

#: the most bins of a histogram, the largest slice edge (pixels)
MAX_BINS, MAX_SLICE = 4096, 4096
_KEPT_FIELDS = 3          # decoded field frames kept (the slices of one frame reuse it)


def _vector(request, name: str, n: int, *, nonzero: bool = False) -> tuple[float, ...]:
    text = query(request, name)
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(parts) != n or len(vals) != n or not all(math.isfinite(x) and abs(x) <= COORD_LIMIT
                                                    for x in vals):
        raise BadRequest(f"query parameter {name!r} must be {n} finite numbers separated by "
                         f"commas, not {text[:60]!r}")
    if nonzero and not math.hypot(*vals) > 0:
        raise BadRequest(f"query parameter {name!r} must not be the zero vector")
    return vals


class Sections:
    """Histograms and plane slices of a :class:`~.data.StoreSource`'s frames (thread safe)."""

    def __init__(self, source):
        self.source = source
        self._lock = threading.Lock()
        self._fields: collections.OrderedDict = collections.OrderedDict()
        self._counts: dict = {}

    def _values(self, v, i: int, name: str) -> np.ndarray:
        key = (v.layout, v.identity(i), name)
        with self._lock:
            arr = self._fields.get(key)
            if arr is not None:
                self._fields.move_to_end(key)
                return arr
        arr = self.source._read(v, i, name)["fields"][name]      # the store's checks
        with self._lock:
            self._fields[key] = arr
            while len(self._fields) > _KEPT_FIELDS:
                self._fields.popitem(last=False)
        return arr

    def histogram(self, field, t=None, bins: int = 128) -> dict:
        """The histogram answer (see module doc) at the store's current version."""
        return self.source.at(None, lambda v: self._histogram(v, field, t, bins))

    def _histogram(self, v, field, t, bins):
        name = self.source.field_name(field, v)
        lo, hi = self.source.field_range(name, v)
        if t is None or t == "all":
            frames = [int(i) for i in np.flatnonzero(v.store.done_frames())]
        else:
            frames = [self.source.frame_index(t, v)]
        total = np.zeros(bins, np.int64)
        edges = None
        for i in frames:
            key = (v.layout, v.identity(i), name, bins, lo, hi)
            with self._lock:
                got = self._counts.get(key)
            if got is None:
                got = histogram(self._values(v, i, name), lo, hi, bins)
                with self._lock:
                    if len(self._counts) > 4096:
                        self._counts.clear()
                    self._counts[key] = got
            c, edges = got
            total += c
        self.source.check(v)
        return {"field": name, "frame": "all" if t is None or t == "all" else frames[0],
                "frames": len(frames), "bins": bins, "range": [lo, hi],
                "edges": [] if edges is None else edges.tolist(), "counts": total.tolist(),
                "total": int(total.sum()), "generation": v.generation}

    def plane(self, field, t, *, origin, normal, size, spacing=None, mode=LINEAR):
        """``(image, description)`` of a slice (see module doc)."""
        return self.source.at(None, lambda v: self._plane(v, field, t, origin, normal, size,
                                                          spacing, mode))

    def _plane(self, v, field, t, origin, normal, size, spacing, mode):
        name, i = self.source.field_name(field, v), self.source.frame_index(t, v)
        img, desc = resample_plane(self._values(v, i, name), v.store.spec.grid, origin=origin,
                                   normal=normal, size=size, spacing=spacing, mode=mode)
        self.source.check(v)
        desc.update(kind="slice", field=name, frame=i, identity=v.identity(i),
                    generation=v.generation, dtype="float32", shape=list(img.shape),
                    interp="nearest" if mode == NEAREST else "linear",
                    time=v.store.spec.times[i])
        return img, desc


def add_routes(app, source, pool) -> Sections:
    """Add ``/api/histogram`` and ``/api/slice`` to the viewer's aiohttp ``app``; the
    work runs in ``pool`` (the server's frame threads)."""
    sections = Sections(source)

    async def run(fn):
        return await asyncio.get_running_loop().run_in_executor(pool, fn)

    async def hist(request):
        from aiohttp import web
        field, t = query(request, "field"), query(request, "t", required=False)
        if t is not None and t != "all":
            source.frame_index(t)       # a malformed frame is a 400 before any work
        nb = integer(request, "bins", 1, MAX_BINS, "128")
        return web.json_response(await run(lambda: sections.histogram(field, t, nb)))

    async def plane(request):
        field, t = query(request, "field"), query(request, "t")
        origin = _vector(request, "origin", 3)
        normal = _vector(request, "normal", 3, nonzero=True)
        wh = _vector(request, "size", 2)
        if not all(x.is_integer() and 1 <= x <= MAX_SLICE for x in wh):
            raise BadRequest(f"query parameter 'size' must be two integers in 1..{MAX_SLICE}")
        sp = query(request, "spacing", required=False)
        if sp is not None:
            try:
                spv = float(sp)
            except ValueError:
                spv = math.nan
            if not (math.isfinite(spv) and 0 < spv <= COORD_LIMIT):
                raise BadRequest(f"query parameter 'spacing' must be a positive number, "
                                 f"not {sp[:40]!r}")
            sp = spv
        interp = query(request, "interp", "linear")
        if interp not in ("linear", "nearest"):
            raise BadRequest(f"query parameter 'interp' must be linear or nearest, "
                             f"not {interp[:40]!r}")
        mode = LINEAR if interp == "linear" else NEAREST
        img, desc = await run(lambda: sections.plane(field, t, origin=origin, normal=normal,
                                                     size=(int(wh[0]), int(wh[1])),
                                                     spacing=sp, mode=mode))
        raw = np.ascontiguousarray(img, "<f4").tobytes()
        desc["nbytes"] = len(raw)
        return binary(request, zlib.compress(raw, 1, wbits=31), desc)

    app.router.add_get("/api/histogram", hist)
    app.router.add_get("/api/slice", plane)
    return sections
