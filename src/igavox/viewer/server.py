"""The viewer's local HTTP server (aiohttp): static ES modules, store data, view specs.

Endpoints (all errors are JSON ``{"error": message, "status": code}``, never
a traceback; see docs/viewer.md):

``GET /`` and ``GET /static/NAME``
    The viewer page and its ES modules (shipped in ``igavox/viewer/static``).
``GET /api/meta``
    Store metadata: grid, frames, times, units, fields with global ranges; and
    what the controls offer (preset names, choices, defaults: :func:`.views.controls`).
``GET /api/view``, ``PUT /api/view``, ``GET /api/view/default``
    The current view spec (``--view`` or the default), replace it (validated,
    returned normalized), the store's default view.
``GET /api/tf``, ``POST /api/tf``
    The transfer function of the current view, or of the posted view spec:
    ``(256, 4)`` RGBA table, range, colour bar ticks and title, label colours.
``GET /api/frame?field=NAME&t=I&bits=8|16[&level=0|1|2]``, ``GET /api/labels?t=I``, ``GET /api/occupancy?t=I``
    Binary volumes (gzip when accepted); their shape and dtype in the
    ``X-Igavox-Meta`` header (JSON).
``GET /store/PATH``
    Raw files of the store (read-only Zarr v3 over HTTP), only inside it.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import os
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from typing import Any

from aiohttp import web

from ..errors import IgavoxError
from . import views
from ..view.spec import ViewSpec
from .data import MAX_LEVEL, BadRequest, NotFound, NotReady, StoreSource, UnsafePath

__all__ = ["make_app", "ViewerServer", "STATIC_TYPES"]

log = logging.getLogger(__name__)

STATIC_TYPES = {".js": "text/javascript", ".html": "text/html", ".css": "text/css"}
_STATUS = ((BadRequest, 400), (UnsafePath, 403), (NotFound, 404), (NotReady, 409))
_CACHE_BYTES = 512 << 20      # compressed frames kept in memory
_MAX_BODY = 1 << 20           # largest accepted JSON body (a view spec)


def static_files() -> dict[str, bytes]:
    """The viewer's static files: name -> bytes."""
    root = resources.files("igavox.viewer") / "static"
    return {p.name: p.read_bytes() for p in root.iterdir()
            if p.is_file() and os.path.splitext(p.name)[1] in STATIC_TYPES}


def _error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message, "status": status}, status=status)


@web.middleware
async def _errors(request, handler):
    try:
        return await handler(request)
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        return _error(exc.status, exc.reason or "error")
    except IgavoxError as exc:
        status = next((s for cls, s in _STATUS if isinstance(exc, cls)), 500)
        return _error(status, str(exc))
    except Exception as exc:   # a bug: say what kind, never the traceback
        log.exception("viewer server error")
        return _error(500, f"internal error ({type(exc).__name__})")


class _Frames:
    """Compressed volume payloads: an LRU within a byte budget, one read per key."""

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


def _query(request, name: str, default=None, *, required: bool = True):
    values = request.query.getall(name, [])
    if len(values) > 1:
        raise BadRequest(f"query parameter {name!r} is given {len(values)} times")
    if not values:
        if default is None and required:
            raise BadRequest(f"query parameter {name!r} is missing")
        return default
    return values[0]


def _int(request, name: str, lo: int, hi: int, default: str | None = None) -> int | None:
    v = _query(request, name, default, required=default is not None)
    if v is None:
        return None
    if not (v.isascii() and v.isdigit()) or not lo <= int(v) <= hi:
        raise BadRequest(f"query parameter {name!r} must be an integer in {lo}..{hi}, "
                         f"not {v!r}")
    return int(v)


def _size(request) -> tuple[int, int] | None:
    w = _int(request, "width", 1, 16384)
    h = _int(request, "height", 1, 16384)
    if (w is None) != (h is None):
        raise BadRequest("give both 'width' and 'height', or neither")
    return None if w is None else (w, h)


def _bits(request) -> int:
    b = _query(request, "bits", "8")
    if b not in ("8", "16"):
        raise BadRequest(f"bits must be 8 or 16, not {b!r}")
    return int(b)


async def _json_body(request) -> Any:
    if request.content_length is not None and request.content_length > _MAX_BODY:
        raise BadRequest(f"body larger than {_MAX_BODY} bytes")
    data = await request.content.read(_MAX_BODY + 1)
    if len(data) > _MAX_BODY:
        raise BadRequest(f"body larger than {_MAX_BODY} bytes")
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadRequest(f"body is not JSON ({exc})") from None


def _binary(request, gz: bytes, meta: dict) -> web.Response:
    headers = {"X-Igavox-Meta": json.dumps(meta), "Cache-Control": "no-store"}
    if "gzip" in request.headers.get("Accept-Encoding", ""):
        headers["Content-Encoding"] = "gzip"
        body = gz
    else:
        body = zlib.decompress(gz, wbits=31)
    return web.Response(body=body, headers=headers, content_type="application/octet-stream")


def make_app(store, *, view=None, warm: bool = True) -> web.Application:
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

    Raises
    ------
    IgavoxError
        The store cannot be opened or the view does not fit it.
    """
    source = store if isinstance(store, StoreSource) else StoreSource(store)
    static = static_files()
    state = {"view": views.parse(view) if view is not None else ViewSpec()}
    first = views.resolved(state["view"], source)  # a view that does not fit fails here
    frames = _Frames()
    app = web.Application(middlewares=[_errors], client_max_size=_MAX_BODY)

    async def index(request):
        return web.Response(body=static["index.html"], content_type="text/html",
                            headers={"Cache-Control": "no-store"})

    async def static_file(request):
        name = request.match_info["name"]
        if name not in static:
            raise NotFound(f"no static file {name!r}")
        return web.Response(body=static[name],
                            content_type=STATIC_TYPES[os.path.splitext(name)[1]],
                            headers={"Cache-Control": "no-store"})

    async def meta(request):
        return web.json_response(views.metadata(source))

    async def get_view(request):
        return web.json_response(views.normalize(state["view"], source, size=_size(request)))

    async def default(request):
        return web.json_response(views.default_view(source, size=_size(request)))

    async def put_view(request):
        state["view"] = views.resolved(await _json_body(request), source)
        return web.json_response(state["view"].to_dict())

    async def get_tf(request):
        return web.json_response(views.transfer_function(state["view"], source))

    async def post_tf(request):
        return web.json_response(views.transfer_function(await _json_body(request), source))

    async def frame(request):
        name, t, bits = _query(request, "field"), _query(request, "t"), _bits(request)
        level = _int(request, "level", 0, MAX_LEVEL, "0")
        name, i = source.field_name(name), source.frame_index(t)
        gz, m = await frames.get(("field", name, i, bits, level),
                                 lambda: source.field_frame(name, i, bits, level))
        return _binary(request, gz, m)

    async def labels(request):
        i = source.frame_index(_query(request, "t"))
        gz, m = await frames.get(("labels", i), lambda: source.labels_frame(i))
        return _binary(request, gz, m)

    async def occ(request):
        i = source.frame_index(_query(request, "t"))
        gz, m = await frames.get(("occupancy", i), lambda: source.occupancy_frame(i))
        return _binary(request, gz, m)

    async def raw(request):
        path = source.file(request.match_info["tail"], request.raw_path.split("?")[0])
        return web.FileResponse(path, headers={"Cache-Control": "no-store"})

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
    app.router.add_get("/api/labels", labels)
    app.router.add_get("/api/occupancy", occ)
    app.router.add_get("/store/{tail:.*}", raw)

    warming: list = []

    async def start(app):
        if warm:
            warming.append(asyncio.get_running_loop().create_task(_warm(frames, source, first)))

    async def close(app):
        for task in warming:
            task.cancel()
        frames.pool.shutdown(wait=False, cancel_futures=True)
    app.on_startup.append(start)
    app.on_cleanup.append(close)
    return app


async def _warm(frames: _Frames, source: StoreSource, spec: ViewSpec) -> None:
    """The first picture's payloads into the cache, under the keys the requests use.

    The field first (the largest: 0.3 s at 256R against 0.1-0.2 s for the others),
    in parallel with the labels; then the occupancy (from the labels just
    decoded) and the metadata.  A page that asks meanwhile waits for the same
    computation (one read per key), never for a second one.  Failures are the
    requests' to report: here they are only logged.
    """
    try:
        i = spec.frame
        if not source.store().done_frames()[i]:
            return
        jobs = []
        level = source.preview_level()
        if spec.mode == "field" and spec.field is not None and level:
            # the preview's coarse field first (the page asks for it first), then the
            # full one from the same quantization
            jobs.append(frames.get(("field", spec.field, i, 8, level),
                                   lambda: source.field_frame(spec.field, i, 8, level)))
        jobs.append(frames.get(("labels", i), lambda: source.labels_frame(i)))
        await asyncio.gather(*jobs)
        await frames.get(("occupancy", i), lambda: source.occupancy_frame(i))
        if spec.mode == "field" and spec.field is not None:
            await frames.get(("field", spec.field, i, 8, 0),
                             lambda: source.field_frame(spec.field, i, 8, 0))
        await asyncio.get_running_loop().run_in_executor(frames.pool, source.metadata)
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

    Examples
    --------
    >>> srv = ViewerServer("heart.zarr").start()   # doctest: +SKIP
    >>> srv.url                                    # doctest: +SKIP
    'http://127.0.0.1:40123/'
    >>> srv.stop()                                 # doctest: +SKIP
    """

    def __init__(self, store, *, host: str = "127.0.0.1", port: int = 0, view=None,
                 warm: bool = True):
        self.app = make_app(store, view=view, warm=warm)
        self.host, self.port = host, int(port)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    async def _start(self) -> None:
        self._runner = web.AppRunner(self.app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise IgavoxError(f"cannot listen on {self.host}:{self.port} ({exc.strerror or exc})"
                              ) from None
        self.port = site._server.sockets[0].getsockname()[1]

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
