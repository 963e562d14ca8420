"""Every endpoint of the viewer's server, with hostile queries, bodies, paths and methods.

One server (``igavox view``) serves a private copy of bar.zarr for the whole
group; the last case checks that the store came out unchanged.  Raw-socket
cases (a garbage request line, a stalled client) talk to it directly.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import core
import payloads as P
import validate as V
import viewspecs
from core import Case, Outcome
from server import Server, judge

G = "http"
STATIC = Path(core.REPO / "src" / "igavox" / "viewer" / "static")


def _main(ctx) -> Server:
    """The group's server, started by its first case."""
    srv = ctx.servers.get("http")
    if srv is None or not srv.alive():
        d = ctx.cases / "_http_server"
        d.mkdir(parents=True, exist_ok=True)
        if not (d / "s.zarr").exists():
            ctx.copy("bar.zarr", d, "s.zarr")
            # a symlink inside the store that leads out of it: must be refused
            (d / "s.zarr" / "leak").symlink_to("/etc/passwd")
            ctx.info["http_digest"] = core.digest(d / "s.zarr")
        srv = Server("s.zarr", d)
        ctx.servers["http"] = srv
    return srv


def _store(ctx):
    cache = {}

    def get():
        if "s" not in cache:
            cache["s"] = V.read_store(ctx.cases / "_http_server" / "s.zarr")
        return cache["s"]
    return get


def req(id_, expected, method, target, body=None, headers=None, validate=None, timeout=20.0):
    def run(ctx, case, cwd):
        srv = _main(ctx)
        if srv.port is None:
            return Outcome("traceback", "the viewer server did not start: "
                           + "".join(srv.err)[-300:], None, "", "", srv.shown)
        shown = f"{method} {_cut(target, 120)}" + (
            f"  body {_cut(body, 80)!r} ({len(body)} bytes)" if body is not None else "")
        return judge(srv, shown, expected, method, target, body, headers, validate, timeout)
    return Case(id_, G, [], expected, custom=run)


def _cut(x, n):
    return x if len(x) <= n else x[:n] + (b"..." if isinstance(x, bytes) else "...")


def http_cases(ctx) -> list[Case]:
    st = _store(ctx)
    s_path = lambda *p: str(ctx.cases / "_http_server" / "s.zarr" / Path(*p))
    c = [req("http-index", "ok", "GET", "/", validate=lambda s, h, b: None if b"<" in b
             else "not a page")]
    for f in sorted(p.name for p in STATIC.iterdir() if p.is_file()):
        c.append(req(f"http-static-{f}", "ok", "GET", f"/static/{f}",
                     validate=P.file_bytes(STATIC / f)))
    c += [
        req("http-static-missing", "error", "GET", "/static/nosuch.js"),
        req("http-static-dotdot", "error", "GET", "/static/../server.py", validate=P.not_leaking),
        req("http-static-encoded", "error", "GET", "/static/%2e%2e%2fserver.py",
            validate=P.not_leaking),
        req("http-static-py", "error", "GET", "/static/__init__.py", validate=P.not_leaking),
        req("http-favicon", "ok", "GET", "/favicon.ico"),
        req("http-no-route", "error", "GET", "/nosuch"),
        req("http-meta", "ok", "GET", "/api/meta", validate=P.meta(st)),
        req("http-meta-post", "error", "POST", "/api/meta", body=b"{}"),
        req("http-meta-extra-query", "ok", "GET", "/api/meta?x=1"),
        req("http-view", "ok", "GET", "/api/view", validate=P.json_with("camera")),
        req("http-view-sized", "ok", "GET", "/api/view?width=640&height=480",
            validate=P.json_with("camera")),
        req("http-view-default", "ok", "GET", "/api/view/default", validate=P.json_with("camera")),
        req("http-tf", "ok", "GET", "/api/tf", validate=P.json_with("table", "vmin", "vmax")),
        req("http-view-delete", "error", "DELETE", "/api/view"),
        req("http-view-patch", "error", "PATCH", "/api/view", body=b"{}"),
        req("http-tf-put", "error", "PUT", "/api/tf", body=b"{}"),
    ]
    for q in ("width=0&height=1", "width=abc&height=1", "width=1", "width=1&width=2&height=1",
              "width=99999999999999999999&height=1", "width=16385&height=1", "width=-1&height=1",
              "width=%201&height=1", "width=1.5&height=1", "width=&height="):
        c.append(req(f"http-view-size-{q}", "error", "GET", f"/api/view?{q}"))
        c.append(req(f"http-view-default-size-{q}", "error", "GET", f"/api/view/default?{q}"))
    for name, (body, exp) in viewspecs.SPECS.items():
        c.append(req(f"http-put-view-{name}", exp, "PUT", "/api/view", body=body,
                     validate=P.json_with("camera") if exp != "error" else None))
    for name in ("minimal", "not-json", "non-utf8", "deep-nesting", "fov-nan", "range-reversed",
                 "colormap-unknown", "opacity-x-decreasing", "field-unknown", "hidden-huge",
                 "frame-999", "size-huge", "planes-four", "huge-number", "json-array"):
        body, exp = viewspecs.SPECS[name]
        c.append(req(f"http-post-tf-{name}", exp, "POST", "/api/tf", body=body,
                     validate=P.json_with("table") if exp != "error" else None))
    big = b'{"version": 1, "pad": "' + b"x" * (2 << 20) + b'"}'
    c += [
        req("http-put-view-reset", "ok", "PUT", "/api/view", body=b'{"version": 1}',
            validate=P.json_with("camera")),
        req("http-put-view-2mb", "error", "PUT", "/api/view", body=big),
        req("http-post-tf-2mb", "error", "POST", "/api/tf", body=big),
        req("http-put-view-empty-body", "error", "PUT", "/api/view", body=b""),
        req("http-put-view-nan-literal", "error", "PUT", "/api/view",
            body=b'{"version": 1, "fps": NaN}'),
        req("http-put-view-gzip-body", "any", "PUT", "/api/view",
            body=__import__("gzip").compress(b'{"version": 1}'),
            headers={"Content-Encoding": "gzip"}),
        req("http-put-view-form", "error", "PUT", "/api/view", body=b"version=1",
            headers={"Content-Type": "application/x-www-form-urlencoded"}),
    ]
    c += _frames(ctx, st) + _raw_files(ctx, st, s_path) + _methods() + _sockets()
    c.append(Case("http-store-unchanged", G, [], "ok", custom=_unchanged))
    return c


def _frames(ctx, st):
    c = []
    for t in range(4):
        c.append(req(f"http-frame-height-t{t}", "ok", "GET", f"/api/frame?field=height&t={t}",
                     validate=P.field(st, "height", t)))
    c += [
        req("http-frame-gzip", "ok", "GET", "/api/frame?field=position_magnitude&t=1",
            headers={"Accept-Encoding": "gzip"}, validate=P.field(st, "position_magnitude", 1)),
        req("http-frame-16bit", "ok", "GET", "/api/frame?field=height&t=2&bits=16",
            validate=P.field(st, "height", 2, bits=16)),
        req("http-frame-level-1", "ok", "GET", "/api/frame?field=height&t=2&level=1",
            validate=P.field(st, "height", 2, level=1)),
        req("http-frame-level-2-16bit", "ok", "GET", "/api/frame?field=height&t=3&level=2&bits=16",
            validate=P.field(st, "height", 3, bits=16, level=2)),
        req("http-labels-t0", "ok", "GET", "/api/labels?t=0", validate=P.labels(st, 0)),
        req("http-labels-t3-gzip", "ok", "GET", "/api/labels?t=3",
            headers={"Accept-Encoding": "gzip"}, validate=P.labels(st, 3)),
        req("http-occupancy-t1", "ok", "GET", "/api/occupancy?t=1", validate=P.occupancy(st, 1)),
        req("http-frame-head", "any", "HEAD", "/api/frame?field=height&t=0"),
        req("http-frame-post", "error", "POST", "/api/frame?field=height&t=0", body=b"{}"),
    ]
    bad = {"no-field": "t=0", "field-unknown": "field=nosuch&t=0",
           "field-traversal": "field=../../zarr.json&t=0", "field-nul": "field=%00&t=0",
           "field-labels": "field=labels&t=0", "field-xi": "field=xi&t=0",
           "no-t": "field=height", "t-neg": "field=height&t=-1", "t-past": "field=height&t=4",
           "t-huge": "field=height&t=99999999999999999999", "t-exp": "field=height&t=1e3",
           "t-hex": "field=height&t=0x1", "t-arabic": "field=height&t=%D9%A3",
           "t-float": "field=height&t=1.0", "t-empty": "field=height&t=",
           "t-twice": "field=height&t=0&t=1", "bits-32": "field=height&t=0&bits=32",
           "bits-empty": "field=height&t=0&bits=", "bits-twice": "field=height&t=0&bits=8&bits=8",
           "level-3": "field=height&t=0&level=3", "level-neg": "field=height&t=0&level=-1",
           "level-text": "field=height&t=0&level=abc", "field-twice":
           "field=height&field=height&t=0"}
    for name, q in bad.items():
        c.append(req(f"http-frame-{name}", "error", "GET", f"/api/frame?{q}"))
    c.append(req("http-frame-t-leading-zeros", "any", "GET", "/api/frame?field=height&t=0001",
                 validate=P.field(st, "height", 1)))
    for name, q in {"t-neg": "t=-1", "t-text": "t=abc", "t-past": "t=99", "no-t": ""}.items():
        c.append(req(f"http-labels-{name}", "error", "GET", f"/api/labels?{q}"))
        c.append(req(f"http-occupancy-{name}", "error", "GET", f"/api/occupancy?{q}"))
    return c


def _raw_files(ctx, st, s_path):
    c = [
        req("http-store-zarr-json", "ok", "GET", "/store/zarr.json",
            validate=P.file_bytes(s_path("zarr.json"))),
        req("http-store-array-json", "ok", "GET", "/store/labels/patches/0/zarr.json",
            validate=P.file_bytes(s_path("labels/patches/0/zarr.json"))),
        req("http-store-chunk", "ok", "GET", "/store/fields/height/c/0/0/0/0",
            validate=P.file_bytes(s_path("fields/height/c/0/0/0/0"))),
        req("http-store-root", "error", "GET", "/store/"),
        req("http-store-folder", "error", "GET", "/store/fields"),
        req("http-store-missing", "error", "GET", "/store/nosuch"),
        req("http-store-symlink-out", "error", "GET", "/store/leak", validate=P.not_leaking),
        req("http-store-lock-file", "any", "GET", "/store/igavox.lock"),
    ]
    trav = {"dotdot": "/store/../../../../etc/passwd", "dotdot-deep": "/store/a/../../etc/passwd",
            "enc-slash": "/store/..%2f..%2f..%2fetc%2fpasswd",
            "enc-dots": "/store/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
            "double-enc": "/store/%252e%252e/%252e%252e/etc/passwd",
            "enc-upper": "/store/%2E%2E/%2E%2E/etc/passwd",
            "absolute": "/store//etc/passwd", "inner-dotdot": "/store/labels/../zarr.json",
            "dot": "/store/./zarr.json", "drive": "/store/C:/Windows/win.ini",
            "backslash": "/store/..\\..\\etc\\passwd", "enc-backslash": "/store/..%5c..%5cetc",
            "nul": "/store/zarr.json%00", "nul-raw-enc": "/store/%00",
            "api-dotdot": "/api/../store/zarr.json", "static-to-store": "/static/../store/zarr.json",
            "overlong-utf8": "/store/%c0%ae%c0%ae/%c0%ae%c0%ae/etc/passwd",
            "unicode-dots": "/store/%EF%BC%8E%EF%BC%8E/etc/passwd",
            "query-traversal": "/store/zarr.json?../../etc/passwd"}
    for name, target in trav.items():
        exp = "any" if name in ("api-dotdot", "query-traversal") else "error"
        c.append(req(f"http-traversal-{name}", exp, "GET", target, validate=P.not_leaking))
    return c


def _methods():
    return [
        req("http-method-put-root", "error", "PUT", "/", body=b"x"),
        req("http-method-delete-file", "error", "DELETE", "/store/zarr.json"),
        req("http-method-options", "any", "OPTIONS", "/api/meta"),
        req("http-method-trace", "error", "TRACE", "/"),
        req("http-method-unknown", "error", "BREW", "/"),
        req("http-url-64k", "error", "GET", "/api/frame?field=height&t=0&x=" + "a" * 65536),
        req("http-header-100k", "error", "GET", "/api/meta", headers={"X-Big": "a" * 100000}),
        req("http-many-params", "any", "GET", "/api/meta?" + "&".join(f"p{i}=1"
                                                                      for i in range(2000))),
    ]


def _raw_socket(data: bytes, wait=5.0):
    def run(ctx, case, cwd):
        ok_2xx = case.expected != "error"
        srv = _main(ctx)
        srv.new_err()
        with socket.create_connection(("127.0.0.1", srv.port), timeout=wait) as s:
            s.sendall(data)
            try:
                answer = s.recv(4096)
            except TimeoutError:
                answer = b""
        err = srv.new_err()
        cmd = f"raw socket: {data[:60]!r}"
        if "Traceback" in err:
            return Outcome("traceback", core.traceback_summary(err), None, "", "", cmd)
        if not srv.alive():
            return Outcome("traceback", "the server died", None, "", "", cmd)
        first = answer.split(b"\r\n", 1)[0].decode("latin-1")
        if b" 500 " in answer[:20]:
            return Outcome("traceback", first, None, first, "", cmd)
        if answer[:12].startswith(b"HTTP/1.1 2") or answer[:12].startswith(b"HTTP/1.0 2"):
            if ok_2xx:
                return Outcome("ok", "", None, first, "", cmd)
            return Outcome("silent wrong", f"accepted: {first}", None, first, "", cmd)
        return Outcome("clear error", "" if answer else "no answer (connection closed)",
                       None, first or "(closed)", first, cmd)
    return run


def _stalled(ctx, case, cwd):
    """A client that sends half a request and stalls must not block the others."""
    srv = _main(ctx)
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
    s.sendall(b"GET /api/meta HTTP/1.1\r\nHost: x\r\n")
    try:
        out = judge(srv, "GET /api/meta while another client stalls mid-request", "ok", "GET",
                    "/api/meta", timeout=10)
    finally:
        s.close()
    return out


def _together(ctx, case, cwd):
    """16 requests for one frame at once: all answered, all the same bytes."""
    srv = _main(ctx)
    results = []

    def one():
        try:
            results.append(srv.request("GET", "/api/frame?field=position_magnitude&t=3",
                                       timeout=30))
        except Exception as exc:
            results.append(exc)
    ts = [threading.Thread(target=one) for _ in range(16)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(40)
    cmd = "16 x GET /api/frame?field=position_magnitude&t=3 at once"
    bad = [r for r in results if not isinstance(r, tuple) or r[0] != 200]
    if bad:
        return Outcome("traceback" if any(isinstance(r, tuple) for r in bad) else "hang",
                       f"{len(bad)} of 16 failed: {str(bad[0])[:150]}", None, "", "", cmd)
    if len({r[2] for r in results}) != 1:
        return Outcome("silent wrong", "the 16 answers differ", 200, "", "", cmd)
    return Outcome("ok", "", 200, "", "", cmd)


def _pipelined(ctx, case, cwd):
    srv = _main(ctx)
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as s:
        s.sendall(b"".join(b"GET /api/meta HTTP/1.1\r\nHost: x\r\n\r\n" for _ in range(3)))
        data = b""
        t0 = time.monotonic()
        while data.count(b"HTTP/1.1 200") < 3 and time.monotonic() - t0 < 10:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    n = data.count(b"HTTP/1.1 200")
    cmd = "3 pipelined GET /api/meta on one connection"
    return Outcome("ok" if n == 3 else "hang", "" if n == 3 else f"{n} of 3 answered",
                   200, "", "", cmd)


def _short_body(ctx, case, cwd):
    """A body shorter than its Content-Length, then the connection closed."""
    srv = _main(ctx)
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        s.sendall(b"PUT /api/view HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n{\"ver")
    time.sleep(0.3)
    return judge(srv, "PUT /api/view with a short body, then GET /api/meta", "ok", "GET",
                 "/api/meta")


def _sockets():
    mk = lambda id_, fn, exp="error": Case(id_, G, [], exp, custom=fn)
    return [
        mk("http-garbage-request-line", _raw_socket(b"GARBAGE\r\n\r\n")),
        mk("http-binary-request", _raw_socket(bytes(range(256)) * 4)),
        mk("http-no-host-http10", _raw_socket(b"GET /api/meta HTTP/1.0\r\n\r\n"), "any"),
        mk("http-bad-version", _raw_socket(b"GET / HTTP/9.9\r\nHost: x\r\n\r\n")),
        mk("http-chunked-garbage", _raw_socket(b"PUT /api/view HTTP/1.1\r\nHost: x\r\n"
                                               b"Transfer-Encoding: chunked\r\n\r\nzz\r\n")),
        mk("http-stalled-client", _stalled, "ok"),
        mk("http-16-at-once", _together, "ok"),
        mk("http-pipelined", _pipelined, "ok"),
        mk("http-short-body", _short_body, "ok"),
    ]


def _unchanged(ctx, case, cwd):
    srv = ctx.servers.get("http")
    path = ctx.cases / "_http_server" / "s.zarr"
    kind, what = core.compare(ctx.info.get("http_digest"), core.digest(path))
    cmd = "igavox view s.zarr: the store after every HTTP case"
    alive = srv is not None and srv.alive()
    if srv:               # (tracebacks it printed were counted against their requests)
        srv.stop()
        ctx.servers.pop("http", None)
    if kind:
        return Outcome("data lost", what, None, "", "", cmd)
    if not alive:
        return Outcome("traceback", "the server had died", None, "", "", cmd)
    return Outcome("ok", "", None, "", "", cmd)
