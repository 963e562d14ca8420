"""The viewer's HTTP API under random requests (hypothesis): never a 500.

Random and malformed methods, paths (``..``, encoded dots and slashes, absolute
paths, symlinks in the store), query strings and bodies against a
:class:`~igavox.viewer.server.ViewerServer` on 127.0.0.1: every answer is below
500, every 4xx carries a JSON error, nothing outside the store is ever served,
nothing is logged at warning or above, and the server answers normally afterwards.
"""

from __future__ import annotations

import http.client
import json
import logging
import os
import shutil
import urllib.parse

import pytest

pytest.importorskip("aiohttp")
pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings, strategies as st  # noqa: E402

from _viewer_store import make_store  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402

SECRET = b"the secret outside the store 5f1c"
SETTINGS = settings(max_examples=150, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    outside = tmp_path_factory.mktemp("outside")
    (outside / "secret.txt").write_bytes(SECRET)
    path = make_store(tmp_path_factory.mktemp("fuzz") / "s.zarr")
    os.symlink(outside / "secret.txt", os.path.join(path, "leak.txt"))
    os.symlink(outside, os.path.join(path, "leakdir"))
    # a chunk of frame 3 that points outside the store
    top = os.path.join(path, "fields", "temp", "c", "3")
    chunk = next(os.path.join(d, f) for d, _, fs in os.walk(top) for f in fs)
    shutil.copy(chunk, outside / "chunk")
    os.remove(chunk)
    os.symlink(outside / "chunk", chunk)
    srv = ViewerServer(path).start()
    yield srv
    srv.stop()


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


@pytest.fixture()
def logged():
    h = _Records()
    root = logging.getLogger()
    root.addHandler(h)
    try:
        yield h.records
    finally:
        root.removeHandler(h)


SEGMENTS = st.sampled_from([
    "..", "%2e%2e", "%2E%2e", ".%2e", "%252e%252e", "%2e", ".", "", "etc", "passwd",
    "zarr.json", "fields", "temp", "labels", "patches", "c", "0", "3", "leak.txt", "leakdir",
    "secret.txt", "chunk", "%00", "%2f", "%5c", "\\", "main.js", "index.html", "%ff", "~",
    "a" * 300, "%", "%zz", "é", "igavox.lock", "\u2024\u2024"])
PREFIXES = st.sampled_from([
    "/", "/api/meta", "/api/view", "/api/view/default", "/api/tf", "/api/frame",
    "/api/labels", "/api/occupancy", "/api/brick", "/store/", "/store", "/static/", "/favicon.ico",
    "/nope/", "//", "/api/", "/store//", "/STORE/"])
PATHS = st.one_of(
    st.builds(lambda p, segs: p + "/".join(segs), PREFIXES, st.lists(SEGMENTS, max_size=5)),
    st.sampled_from(["/store/../../../../etc/passwd", "/store/%2e%2e/%2e%2e/etc/passwd",
                     "/store/leak.txt", "/store/leakdir/secret.txt", "/store//etc/passwd",
                     "/store/fields/temp/c/3/0/0/0", "/static/../server.py",
                     "/store/fields/temp/zarr.json", "/store/zarr.json"]))
KEYS = st.sampled_from(["field", "t", "bits", "level", "width", "height", "x", "", "t[]",
                        "b", "size"])
QVALUES = st.one_of(
    st.sampled_from(["0", "1", "3", "-1", "99999999999999999999", "1e3", "temp", "pressure",
                     "../temp", "/etc/passwd", "NaN", "", "16", "8", "2", " 1", "0x1",
                     "\u00b3", "16384", "0", "0,0,0", "1,1,1", "0,0", "-1,0,0", "9,9,9"]),
    st.text(max_size=12))
QUERIES = st.one_of(
    st.lists(st.tuples(KEYS, QVALUES), max_size=5).map(urllib.parse.urlencode),
    st.sampled_from(["%ZZ", "t=%FF", "field=%00&t=0", "&&&", "=", "t=0&t=1", "a=%",
                     "field=temp&t=0&bits=16&level=2", "field=temp&t=3",
                     "field=temp&t=0&b=0,0,0&size=8", "field=temp&t=1&b=1,1,1&size=16&level=1"]))

NUMBERS = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.integers(),
                    st.sampled_from([1e-300, 5e-324, 1e300, 0, -1, 179, 0.05]))
JSONS = st.recursive(st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=10)),
                     lambda inner: st.one_of(st.lists(inner, max_size=4),
                                             st.dictionaries(st.sampled_from(
                                                 ["camera", "fov", "range", "frame", "planes",
                                                  "normal", "position", "field", "colormap",
                                                  "labels", "hidden", "x"]), inner,
                                                 max_size=4)), max_leaves=10)
BODIES = st.one_of(
    st.none(), st.binary(max_size=64),
    JSONS.map(lambda v: json.dumps(v).encode()),
    st.sampled_from([b'{"camera": {"fov": NaN}}', b'{"range": [0, Infinity]}',
                     b"[" * 5000 + b"]" * 5000, b'{"frame": ' + b"9" * 600 + b"}",
                     b'{"frame": 1e999}', b"\xff\xfe", b'{"camera": {"fov": 1e-300}}',
                     b'{"range": [0, 5e-324]}', b'{"camera": {"position": [1e9, 0, 0]}}',
                     b"{}", b'"text"', b"null"]))
METHODS = st.sampled_from(["GET", "GET", "GET", "PUT", "POST", "HEAD", "DELETE", "PATCH",
                           "OPTIONS"])


def send(srv, method: str, path: str, body: bytes | None, gzip: bool):
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=60)
    try:
        c.putrequest(method, path, skip_accept_encoding=True)
        if gzip:
            c.putheader("Accept-Encoding", "gzip")
        if body is not None:
            c.putheader("Content-Type", "application/json")
            c.putheader("Content-Length", str(len(body)))
        c.endheaders(body)
        r = c.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        c.close()


def check_answer(method, path, status, headers, body):
    assert status < 500, (method, path, status, body[:300])
    assert SECRET not in body and b"root:" not in body, (method, path)
    if status >= 400 and method != "HEAD":
        assert headers.get("Content-Type", "").startswith("application/json"), \
            (method, path, status, headers, body[:200])
        d = json.loads(body)
        assert d["status"] == status and isinstance(d["error"], str), d
        assert "\n" not in d["error"] and "Traceback" not in d["error"], d
    if status == 200 and path.startswith("/store/"):
        # a raw file of the store: its path has no '..' and no encoded dot or slash
        low = path.split("?")[0].lower()
        assert ".." not in low and "%2e" not in low and "%2f" not in low, path


def assert_healthy(srv):
    status, _, body = send(srv, "GET", "/api/meta", None, False)
    assert status == 200 and json.loads(body)["n_frames"] == 4
    assert send(srv, "GET", "/api/frame?field=temp&t=0&bits=8", None, True)[0] == 200
    assert send(srv, "GET", "/api/labels?t=1", None, False)[0] == 200
    assert send(srv, "PUT", "/api/view", b"{}", False)[0] == 200
    assert send(srv, "GET", "/api/tf", None, False)[0] == 200


@SETTINGS
@given(method=METHODS, path=PATHS, query=QUERIES, body=BODIES, gzip=st.booleans())
@example(method="PUT", path="/api/view", query="", body=b"[" * 5000 + b"]" * 5000, gzip=False)
@example(method="POST", path="/api/tf", query="", body=b'{"frame": ' + b"9" * 600 + b"}",
         gzip=False)
def test_random_requests_are_answered_below_500(server, logged, method, path, query, body,
                                                 gzip):
    # non-ASCII characters as an HTTP client sends them: percent-encoded UTF-8
    full = urllib.parse.quote(path, safe="/%\\~.") + ("?" + query if query else "")
    try:
        status, headers, answer = send(server, method, full, body, gzip)
    except http.client.InvalidURL:        # a path no HTTP client sends (a space, a control)
        return
    check_answer(method, full, status, headers, answer)
    assert not logged, [r.getMessage()[:200] for r in logged]


@SETTINGS
@given(path=st.sampled_from(["/api/view", "/api/tf"]), method=st.sampled_from(["PUT", "POST"]),
       body=BODIES)
def test_random_bodies_leave_the_server_healthy(server, logged, path, method, body):
    status, headers, answer = send(server, method, path, body or b"", False)
    check_answer(method, path, status, headers, answer)
    assert not logged, [r.getMessage()[:200] for r in logged]
    # whatever was PUT, every later request still works
    for p in ("/api/view", "/api/tf", "/api/view/default", "/api/meta"):
        s, h, a = send(server, "GET", p, None, False)
        assert s == 200, (p, s, a[:300])


def test_the_server_is_healthy_after_the_fuzzing(server):
    assert_healthy(server)
    assert send(server, "GET", "/store/leak.txt", None, False)[0] == 403
    assert send(server, "GET", "/api/frame?field=temp&t=3", None, False)[0] == 403
