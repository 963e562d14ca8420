"""The viewer's local HTTP server (aiohttp): static ES modules, store data, view specs.

Endpoints (all errors are JSON ``{"error": message, "status": code}``, never
a traceback; see docs/viewer.md):

``GET /`` and ``GET /static/NAME``
    The viewer page and its ES modules (shipped in ``igavox/viewer/static``).
``GET /api/meta``
    Store metadata: grid, frames, times, units, fields with global ranges, the
    version's ``generation`` and the frames' identities; and what the controls
    offer (preset names, choices, defaults: :func:`.views.controls`).
``GET /api/view``, ``PUT /api/view``, ``GET /api/view/default``
    The current view spec (``--view`` or the default), replace it (validated,
    returned normalized), the store's default view.
``GET /api/tf``, ``POST /api/tf``
    The transfer function of the current view, or of the posted view spec:
    ``(256, 4)`` RGBA table, range, colour bar ticks and title, label colours.
``GET /api/frame?field=NAME&t=I&bits=8|16[&level=0|1|2]``, ``GET /api/labels?t=I``, ``GET /api/occupancy?t=I``
    Binary volumes (gzip when accepted); their shape, dtype, frame identity
    and generation in the ``X-Igavox-Meta`` header (JSON).
``GET /api/brick?field=NAME&t=I&bits=8|16&level=L&b=Z,Y,X[&size=32]``
    One brick of the field payload at level ``L`` with its one-voxel apron,
    ``(size + 2)**3 x 2`` (:mod:`.bricks`), read from the store chunks it touches.
``GET /api/probe?t=I&x=&y=&z=[&follow=1]``, ``GET /api/probe/series?x=&y=&z=[&follow=1][&fields=A,B]``
    What is at a world point: the record of :func:`igavox.probe` for frame ``I``, or
    ``{"records": [...]}`` for every written frame (:mod:`.probing`).
``POST /api/pick`` (body: ``view``, ``origin``, ``direction``, optional ``t``)
    The first sample along a ray that the view draws with an opacity above zero,
    and its record.
``GET /api/histogram?field=NAME[&t=I|all]``, ``GET /api/slice?field=&t=&origin=&normal=&size=``
    A field's histogram over its global range, a plane resampled at any normal
    (:mod:`.sections`).
``GET /store/PATH``
    Raw files of the store (read-only Zarr v3 over HTTP), only inside it; the
    generation in ``X-Igavox-Generation``.

The server follows the store on disk (:mod:`.follow`): each answer comes from
one metadata version, payloads are cached by the frame's identity, and a
store deleted or unreadable is a 503 until it is back.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from importlib import resources

from aiohttp import web

from ..errors import IgavoxError
from . import views
from ..view.spec import ViewSpec
from .bricks import BRICK, BRICK_SIZES, brick_counts, brick_index, field_brick
from .data import MAX_LEVEL, BadRequest, NotFound, Stale, StoreSource
from .guard import GUARD, Guard, guard, is_loopback, new_token
from .http import (MAX_BODY, ViewConflict, binary, bits, errors, integer,
                   json_body, protocol_logger, query, size)
from .probing import Probes, add_routes as add_probe_routes
from .sections import add_routes as add_section_routes

__all__ = ["make_app", "ViewerServer", "STATIC_TYPES"]

log = logging.getLogger(__name__)

STATIC_TYPES = {".js": "text/javascript", ".html": "text/html", ".css": "text/css"}
_CACHE_BYTES = 512 << 20      # compressed frames kept in memory
_TRIES = 3                    # reads of an answer while the store changes under it


def static_files() -> dict[str, bytes]:
    """The viewer's static files: name -> bytes."""
    root = resources.files("igavox.viewer") / "static"
    return {p.name: p.read_bytes() for p in root.iterdir()
            if p.is_file() and os.path.splitext(p.name)[1] in STATIC_TYPES}


class _Frames:
    """Compressed volume payloads: an LRU within a byte budget, one read per key.

    Keys name what the bytes are (the frame's identity, the store's layout, the
    quantization range), never only a frame number, so that a frame rewritten,
    added or regridded under the server is read again.
    """

    def __init__(self, budget: int = _CACHE_BYTES):
        self.budget, self.used = budget, 0
        self.items: collections.OrderedDict = collections.OrderedDict()
        self.pending: dict = {}
        self.pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="igavox-view")

    @staticmethod
    def _encode(make):
        arr, meta = make()
        raw = arr.tobytes()
        meta["nbytes"] = len(raw)
        return zlib.compress(raw, 1, wbits=31), meta       # gzip, fast level

    async def get(self, key, make):
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key]
        if key not in self.pending:     # several tabs or prefetches of one frame: one read
            loop = asyncio.get_running_loop()
            self.pending[key] = loop.run_in_executor(self.pool, self._encode, make)
        fut = self.pending[key]
        try:
            value = await asyncio.shield(fut)
        finally:
            if fut.done():
                self.pending.pop(key, None)
        if key not in self.items:
            self.items[key] = value
            self.used += len(value[0])
            while self.used > self.budget and len(self.items) > 1:
                _, (gz, _) = self.items.popitem(last=False)
                self.used -= len(gz)
        return value

    def clear(self) -> None:
        """Forget every payload (those being read still arrive)."""
        self.items.clear()
        self.used = 0


class _Payloads:
    """The volume payloads of requests: validated, cached and read at one version."""

    def __init__(self, source: StoreSource, frames: _Frames):
        self.source, self.frames, self.layout = source, frames, None

    def _job(self, v, kind: str, i: int, field, nbits: int, level: int, brick=None):
        s = self.source
        if kind == "brick":
            field = s.field_name(field, v)
            size, b = brick
            key = ("brick", v.layout, v.identity(i), i, field, nbits, level, size, b,
                   s.field_range(field, v))
            return key, lambda: field_brick(s, field, i, nbits, level, b, size, version=v)
        if kind == "field":
            field = s.field_name(field, v)
            key = ("field", v.layout, v.identity(i), i, field, nbits, level,
                   s.field_range(field, v))
            return key, lambda: s.field_frame(field, i, nbits, level, version=v)
        if kind == "labels":
            return (kind, v.layout, v.identity(i), i), lambda: s.labels_frame(i, version=v)
        return (kind, v.layout, v.identity(i), i), lambda: s.occupancy_frame(i, version=v)

    async def get(self, kind: str, t, field=None, nbits: int = 8, level: int = 0,
                  brick=None):
        """``(gzip bytes, description)`` of a payload at the store's current version.

        Raises
        ------
        IgavoxError
            The request does not fit the store (400/404/409), the store is gone
            (503), or it kept changing while read (:class:`Stale`, 503).
        """
        for _ in range(_TRIES):
            v = self.source.version()
            if v.layout != self.layout:      # another grid or folder: nothing cached fits
                self.frames.clear()
                self.layout = v.layout
            i = self.source.frame_index(t, v)
            if brick is not None:      # (size, "z,y,x"): the index checked against the grid
                size = brick[0]
                counts = brick_counts(v.store.spec.grid.array_shape, size, level)
                brick = (size, brick_index(brick[1], counts))
            key, make = self._job(v, kind, i, field, nbits, level, brick)
            try:
                gz, meta = await self.frames.get(key, make)
            except Stale:
                continue
            return gz, {**meta, "generation": v.generation}
        raise Stale(f"{self.source.name}: the store kept changing while it was read; "
                    "try again")


def _read_file(path: str) -> bytes:
    from ..store import fsio
    try:
        return fsio.read_bytes(path)
    except IgavoxError as exc:     # object storage unreachable: as a vanished file
        raise OSError(str(exc)) from None


def _raw_files(source, pool):
    """The handler of ``/store/{tail}``: the store's own files (its chunks and metadata,
    for readers that speak Zarr), as of one version of the store."""

    async def raw(request):
        loop = asyncio.get_running_loop()
        for _ in range(_TRIES):
            v = source.version()
            path = source.file(request.match_info["tail"], request.raw_path.split("?")[0])
            try:
                body = await loop.run_in_executor(pool, _read_file, path)
            except OSError:
                source.check(v)       # vanished with a change of the store: Stale, 503
                raise NotFound(f"{source.name}: no file "
                               f"{request.match_info['tail'][:60]!r}") from None
            try:
                source.check(v)
            except Stale:
                continue
            kind = "application/json" if path.endswith(".json") else "application/octet-stream"
            return web.Response(body=body, content_type=kind,
                                headers={"Cache-Control": "no-store",
                                         "X-Igavox-Generation": str(v.generation)})
        raise Stale(f"{source.name}: the store kept changing while it was read; try again")

    return raw


def make_app(store, *, view=None, warm: bool = True, model=None,
             token: str | None = None) -> web.Application:
    """The viewer's aiohttp application for one store.

    Parameters
    ----------
    store : str, path-like or StoreSource
    view : mapping or ViewSpec, optional
        The initial current view (default: the store's default view).
    warm : bool
        When the server starts, prepare the payloads of the current view's
        frame (field at 8 bits, labels, occupancy) and the metadata in the
        background, so that a page opened after that gets its first picture's
        volumes from memory (:func:`_warm`).
    model : Model, optional
        The model the store was voxelized from (checked against its input
        checksum): the probes then give exact values and point inversion.
    token : str, optional
        Required on every request (:mod:`.guard`).  The accepted ``Host``
        names are set by :class:`ViewerServer` once it listens
        (``app[guard.GUARD].listen(host, port)``).

    Raises
    ------
    IgavoxError
        The store cannot be opened, the view does not fit it, or the model is
        not the store's input.
    """
    source = store if isinstance(store, StoreSource) else StoreSource(store)
    static = static_files()
    # the current view as given: its store-dependent defaults are filled in at each
    # request, from the store as it is then
    # (None: the store's first view, igavox.view.defaults.first_view, as it is then)
    state = {"view": views.parse(view) if view is not None else None}
    first = views.resolved(views.given(state["view"], source), source)  # does it fit?
    frames = _Frames()
    payloads = _Payloads(source, frames)
    probes = Probes(source, model)
    app = web.Application(middlewares=[guard, errors], client_max_size=MAX_BODY)
    app[GUARD] = Guard(token)

    def current(v, **kw) -> ViewSpec:
        """The current view resolved at version ``v``."""
        try:
            return views.resolved(views.given(state["view"], source, v), source, version=v,
                                  **kw)
        except BadRequest as exc:
            raise ViewConflict(f"the current view no longer fits the store ({exc}); "
                               "PUT another one") from None

    async def index(request):
        return web.Response(body=static["index.html"], content_type="text/html",
                            headers={"Cache-Control": "no-store"})

    async def static_file(request):
        name = request.match_info["name"]
        if name not in static:
            raise NotFound(f"no static file {name[:60]!r}")
        return web.Response(body=static[name],
                            content_type=STATIC_TYPES[os.path.splitext(name)[1]],
                            headers={"Cache-Control": "no-store"})

    async def meta(request):
        return web.json_response(views.metadata(source))

    async def get_view(request):
        wh = size(request)
        return web.json_response(source.at(None, lambda v: current(v, size=wh)).to_dict())

    async def default(request):
        wh = size(request)
        return web.json_response(views.default_view(source, size=wh))

    async def put_view(request):
        spec = views.parse(await json_body(request))
        out = views.normalize(spec, source)       # refused here when it cannot be drawn
        state["view"] = spec
        return web.json_response(out)

    async def get_tf(request):
        return web.json_response(source.at(None, lambda v: views.transfer_function(
            current(v), source, v)))

    async def post_tf(request):
        return web.json_response(views.transfer_function(await json_body(request), source))

    async def frame(request):
        name, t, nbits = query(request, "field"), query(request, "t"), bits(request)
        level = integer(request, "level", 0, MAX_LEVEL, "0")
        return binary(request, *await payloads.get("field", t, name, nbits, level))

    async def brick(request):
        name, t, nbits = query(request, "field"), query(request, "t"), bits(request)
        level = integer(request, "level", 0, MAX_LEVEL, "0")
        size = integer(request, "size", 0, 1 << 10, str(BRICK))
        if size not in BRICK_SIZES:
            raise BadRequest(f"query parameter 'size' must be one of "
                             f"{', '.join(map(str, BRICK_SIZES))}, not {size}")
        b = query(request, "b")
        return binary(request, *await payloads.get("brick", t, name, nbits, level, (size, b)))

    async def labels(request):
        return binary(request, *await payloads.get("labels", query(request, "t")))

    async def occ(request):
        return binary(request, *await payloads.get("occupancy", query(request, "t")))

    raw = _raw_files(source, frames.pool)

    async def favicon(request):
        return web.Response(status=204)

    app.router.add_get("/", index)
    app.router.add_get("/favicon.ico", favicon)
    app.router.add_get("/static/{name}", static_file)
    app.router.add_get("/api/meta", meta)
    app.router.add_get("/api/view", get_view)
    app.router.add_put("/api/view", put_view)
    app.router.add_get("/api/view/default", default)
    app.router.add_get("/api/tf", get_tf)
    app.router.add_post("/api/tf", post_tf)
    app.router.add_get("/api/frame", frame)
    app.router.add_get("/api/brick", brick)
    app.router.add_get("/api/labels", labels)
    app.router.add_get("/api/occupancy", occ)
    add_probe_routes(app, probes, frames.pool)        # /api/probe, /api/probe/series, /api/pick
    app.router.add_get("/store/{tail:.*}", raw)
    add_section_routes(app, source, frames.pool)      # /api/histogram, /api/slice

    warming: list = []

    async def start(app):
        if warm:
            warming.append(asyncio.get_running_loop().create_task(_warm(payloads, first)))

    async def close(app):
        for task in warming:
            task.cancel()
        # awaited, so that a warm-up stopped midway ends here, not as a pending task
        # reported when the loop is gone
        await asyncio.gather(*warming, return_exceptions=True)
        frames.pool.shutdown(wait=False, cancel_futures=True)
    app.on_startup.append(start)
    app.on_cleanup.append(close)
    return app


async def _warm(payloads: _Payloads, spec: ViewSpec) -> None:
    """The first picture's payloads into the cache, under the keys the requests use.

    The field first (the largest: 0.3 s at 256R against 0.1-0.2 s for the others),
    in parallel with the labels; then the occupancy (from the labels just
    decoded) and the metadata.  A page that asks meanwhile waits for the same
    computation (one read per key), never for a second one.  Failures are the
    requests' to report: here they are only logged.
    """
    source = payloads.source
    try:
        i = spec.frame
        if not source.store().done_frames()[i]:
            return
        jobs = []
        level = source.preview_level()
        if spec.mode != "labels" and spec.field is not None and level:
            # the preview's coarse field first (the page asks for it first), then the
            # full one from the same quantization
            jobs.append(payloads.get("field", i, spec.field, 8, level))
        jobs.append(payloads.get("labels", i))
        await asyncio.gather(*jobs)
        await payloads.get("occupancy", i)
        if spec.mode != "labels" and spec.field is not None:
            await payloads.get("field", i, spec.field, 8, 0)
        await asyncio.get_running_loop().run_in_executor(payloads.frames.pool,
                                                         source.metadata)
    except asyncio.CancelledError:
        raise
    except Exception as exc:      # noqa: BLE001  (a request will say what is wrong)
        log.debug("viewer warm-up: %s", exc)


class ViewerServer:
    """The viewer server on a background thread (tests, Jupyter, scripts).

    Parameters
    ----------
    store : str or path-like
    host : str
        Interface to listen on (default loopback only).
    port : int
        0 picks a free port.
    view : mapping or ViewSpec, optional
    warm : bool
        Prepare the first picture's payloads when the server starts (see
        :func:`make_app`).
    model : Model, optional
        The store's model: exact probes (see :func:`make_app`).
    token : str, "auto" or None
        The access token every request must carry; ``"auto"`` (default): a
        random one when ``host`` is not loopback, none on loopback.

    Examples
    --------
    >>> srv = ViewerServer("heart.zarr").start()   # doctest: +SKIP
    >>> srv.url                                    # doctest: +SKIP
    'http://127.0.0.1:40123/'
    >>> srv.stop()                                 # doctest: +SKIP
    """

    def __init__(self, store, *, host: str = "127.0.0.1", port: int = 0, view=None,
                 warm: bool = True, model=None, token: str | None = "auto"):
        if token == "auto":
            token = None if is_loopback(host) else new_token()
        self.token = token
        self.app = make_app(store, view=view, warm=warm, model=model, token=token)
        self.host, self.port = host, int(port)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    async def _start(self) -> None:
        # aiohttp's own 400s (an unparsable request) are logged at debug only
        # a browser keeps its connections open: stopping waits for them at most a second
        # (aiohttp's default is a minute, so Ctrl-C seemed ignored)
        self._runner = web.AppRunner(self.app, access_log=None, logger=protocol_logger(),
                                     shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise IgavoxError(f"cannot listen on {self.host}:{self.port} ({exc.strerror or exc})"
                              ) from None
        self.port = site._server.sockets[0].getsockname()[1]
        self.app[GUARD].listen(self.host, self.port)

    def start(self) -> "ViewerServer":
        """Start listening; returns self (``url`` is then set)."""
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True,
                                        name="igavox-viewer")
        self._thread.start()
        fut = asyncio.run_coroutine_threadsafe(self._start(), self._loop)
        try:
            fut.result(timeout=30)
        except BaseException:
            self._loop.call_soon_threadsafe(self._loop.stop)
            raise
        return self

    def stop(self) -> None:
        """Stop listening and end the thread."""
        if self._loop is None:
            return
        if self._runner is not None:
            asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop).result(30)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(30)
        self._loop.close()
        self._loop = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
