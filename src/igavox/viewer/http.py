"""The viewer server's request handling: errors as JSON, query values, bodies, payloads.

Every answer to a client's mistake is a 4xx with a JSON body
``{"error": message, "status": code}`` naming what is wrong, and is never
logged above debug: neither the application's refusals nor aiohttp's own
(an unparsable request line, a bad header) print a traceback.  Only a bug (a
500) is logged as an error.
"""

from __future__ import annotations

import json
import logging
import math
import zlib
from typing import Any

from aiohttp import web
from aiohttp.http_exceptions import HttpProcessingError

from ..errors import IgavoxError
from ..store.integrity import StoreDamagedError
from ..view.spec import parse_json
from .data import BadRequest, NotFound, NotReady, Stale, StoreGone, UnsafePath

__all__ = ["ViewConflict", "errors", "error_response", "query", "integer", "size", "bits",
           "json_body", "binary", "protocol_logger", "MAX_BODY", "coordinate"]

log = logging.getLogger("igavox.viewer.server")

#: the largest accepted JSON body, the whole of it (a view spec is about 1 kB; one
#: hiding or highlighting tens of thousands of patches a few hundred kB)
MAX_BODY = 4 << 20


class ViewConflict(IgavoxError):
    """The current view no longer fits the store (it changed on disk; HTTP 409)."""


#: a damaged frame (a missing or corrupt chunk) is a state of the store the request
#: conflicts with, not a failure of the server: 409, with the check command to run
_STATUS = ((BadRequest, 400), (UnsafePath, 403), (NotFound, 404), (NotReady, 409),
           (ViewConflict, 409), (StoreDamagedError, 409), (StoreGone, 503), (Stale, 503))


def error_response(status: int, message: str, headers=None) -> web.Response:
    """The JSON answer of an error (one line, no traceback)."""
    message = " ".join(str(message).split())
    return web.json_response({"error": message, "status": status}, status=status,
                             headers=headers)


@web.middleware
async def errors(request, handler):
    """Errors as JSON: aiohttp's own (404, 405...), the viewer's (see ``_STATUS``), and
    a bug's as a 500 naming only the exception's type (the traceback goes to the log)."""
    try:
        return await handler(request)
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        allow = {"Allow": exc.headers["Allow"]} if "Allow" in exc.headers else None
        return error_response(exc.status, exc.reason or "error", allow)
    except IgavoxError as exc:
        status = next((s for cls, s in _STATUS if isinstance(exc, cls)), 500)
        headers = {"Retry-After": "1"} if status == 503 else None
        return error_response(status, str(exc), headers)
    except Exception as exc:   # a bug: say what kind, never the traceback
        log.exception("viewer server error")
        return error_response(500, f"internal error ({type(exc).__name__})")


def query(request, name: str, default=None, *, required: bool = True):
    """A query parameter given at most once (``default`` when absent and not required)."""
    values = request.query.getall(name, [])
    if len(values) > 1:
        raise BadRequest(f"query parameter {name!r} is given {len(values)} times")
    if not values:
        if default is None and required:
            raise BadRequest(f"query parameter {name!r} is missing")
        return default
    return values[0]


def integer(request, name: str, lo: int, hi: int, default: str | None = None) -> int | None:
    """An integer query parameter in ``lo..hi`` (None when absent without a default)."""
    v = query(request, name, default, required=default is not None)
    if v is None:
        return None
    if not (v.isascii() and v.isdigit() and len(v) < 12) or not lo <= int(v) <= hi:
        raise BadRequest(f"query parameter {name!r} must be an integer in {lo}..{hi}, "
                         f"not {v[:40]!r}")
    return int(v)


def size(request) -> tuple[int, int] | None:
    """``width`` and ``height`` (both or neither)."""
    w = integer(request, "width", 1, 16384)
    h = integer(request, "height", 1, 16384)
    if (w is None) != (h is None):
        raise BadRequest("give both 'width' and 'height', or neither")
    return None if w is None else (w, h)


def coordinate(request, name: str) -> float:
    """A finite number from a query parameter (a world coordinate)."""
    v = query(request, name)
    try:
        x = float(v) if len(v) <= 40 and v.strip() == v else None
    except ValueError:
        x = None
    if x is None or not math.isfinite(x):
        raise BadRequest(f"query parameter {name!r} must be a finite number, not {v[:40]!r}")
    return x


def bits(request) -> int:
    b = query(request, "bits", "8")
    if b not in ("8", "16"):
        raise BadRequest(f"bits must be 8 or 16, not {b[:40]!r}")
    return int(b)


async def json_body(request) -> Any:
    """The request's body as strict JSON (:func:`igavox.view.spec.parse_json`).

    Raises
    ------
    BadRequest
        Larger than :data:`MAX_BODY`, not UTF-8, not JSON, a non-finite number,
        or nested too deeply; the message says which.
    """
    if request.content_length is not None and request.content_length > MAX_BODY:
        raise BadRequest(f"body: larger than {MAX_BODY} bytes ({request.content_length})")
    # read() returns what has arrived so far, not the whole body: read to its end
    parts, n = [], 0
    while True:
        chunk = await request.content.read(MAX_BODY + 1 - n)
        if not chunk:
            break
        parts.append(chunk)
        n += len(chunk)
        if n > MAX_BODY:
            raise BadRequest(f"body: larger than {MAX_BODY} bytes")
    data = b"".join(parts)
    try:
        return parse_json(data, "body")
    except IgavoxError as exc:
        raise BadRequest(str(exc)) from None


def binary(request, gz: bytes, meta: dict) -> web.Response:
    """A volume payload (gzip when accepted), its description in ``X-Igavox-Meta``."""
    headers = {"X-Igavox-Meta": json.dumps(meta), "Cache-Control": "no-store"}
    if "gzip" in request.headers.get("Accept-Encoding", ""):
        headers["Content-Encoding"] = "gzip"
        body = gz
    else:
        body = zlib.decompress(gz, wbits=31)
    return web.Response(body=body, headers=headers, content_type="application/octet-stream")


class _ClientErrors(logging.Filter):
    """aiohttp's report of a request it could not parse (a client's mistake, answered
    400) becomes one debug line without a traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if not (isinstance(exc, HttpProcessingError) and 400 <= (exc.code or 400) < 500):
            return True
        reason = " ".join(str(exc.message).split())[:200]
        record.msg, record.args = f"{record.getMessage()}: {reason}", ()
        record.exc_info = record.exc_text = None
        record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return logging.getLogger(record.name).isEnabledFor(logging.DEBUG)


def protocol_logger() -> logging.Logger:
    """The logger of the server's HTTP protocol (aiohttp's ``logger`` argument)."""
    logger = logging.getLogger("igavox.viewer.http")
    if not any(isinstance(f, _ClientErrors) for f in logger.filters):
        logger.addFilter(_ClientErrors())
    return logger
