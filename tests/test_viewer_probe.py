"""The viewer server's probes and its guards: /api/probe equals igavox.probe, picks,
the Host check, the access token, the lock files, request bodies."""

from __future__ import annotations

import http.client
import json
import os

import numpy as np
import pytest

pytest.importorskip("aiohttp")

import igavox  # noqa: E402
from _probe_models import SHIFT, cube_store  # noqa: E402
from _viewer_store import make_store  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402
from test_viewer_server import assert_error, get_json, request  # noqa: E402


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    return cube_store(tmp_path_factory.mktemp("vprobe"))


@pytest.fixture(scope="module")
def exact_server(cube):
    m, path, _ = cube
    srv = ViewerServer(path, model=m, warm=False).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    path = make_store(tmp_path_factory.mktemp("vprobe") / "s.zarr")
    srv = ViewerServer(path, warm=False).start()
    yield path, srv
    srv.stop()


def q(p):
    return f"x={p[0]!r}&y={p[1]!r}&z={p[2]!r}"


def test_probe_endpoint_equals_the_library(cube, exact_server):
    m, path, _ = cube
    for p in ([0.45, 0.5, 0.55], [0.2, 0.8, 0.3], [3.0, 3.0, 3.0]):
        for t in (0, 2):
            st, rec = get_json(exact_server, f"/api/probe?t={t}&{q(p)}")
            assert st == 200
            assert rec == json.loads(json.dumps(igavox.probe(path, p, frames=[t], model=m)[0]))
        st, rec = get_json(exact_server, f"/api/probe?t=2&{q(p)}&follow=1")
        assert rec == json.loads(json.dumps(
            igavox.probe(path, p, model=m, follow=True)[2]))
        st, d = get_json(exact_server, f"/api/probe/series?{q(p)}&follow=1")
        assert st == 200 and d["exact"] is True
        assert d["records"] == json.loads(json.dumps(igavox.probe(path, p, model=m,
                                                                  follow=True)))
    # a series of some fields only
    p = [0.45, 0.5, 0.55]
    st, d = get_json(exact_server, f"/api/probe/series?{q(p)}&fields=gq")
    assert d["records"] == json.loads(json.dumps(igavox.probe(path, p, model=m,
                                                              fields=["gq"])))
    assert all(set(r["fields"]) == set(r["exact"]) == {"gq"} for r in d["records"])
    assert_error(exact_server, f"/api/probe/series?{q(p)}&fields=nope", 400, ["nope"])
    # the material point of the series moves with the model
    st, d = get_json(exact_server, "/api/probe/series?x=0.45&y=0.5&z=0.55&follow=1")
    for t, r in enumerate(d["records"]):
        np.testing.assert_allclose(r["position"], np.array([0.45, 0.5, 0.55]) + t * SHIFT,
                                   atol=1e-9)


def test_probe_refusals(exact_server):
    for path, words in [("/api/probe?t=0&x=nan&y=0&z=0", ["'x'", "finite"]),
                        ("/api/probe?t=0&x=1&y=0", ["'z'", "missing"]),
                        ("/api/probe?t=0&x=1&y=0&z=inf", ["'z'"]),
                        ("/api/probe?t=0&x=1&x=2&y=0&z=0", ["'x'", "2 times"]),
                        ("/api/probe?t=0&x=1&y=0&z=0&follow=yes", ["follow"])]:
        assert_error(exact_server, path, 400, words)
    assert_error(exact_server, "/api/probe?t=9&x=1&y=0&z=0", 404, ["frame 9"])


def test_a_model_of_another_store_is_refused(cube, plain):
    m, _, _ = cube
    with pytest.raises(IgavoxError, match="not the model"):
        ViewerServer(plain[0], model=m, warm=False)


def test_pick_finds_the_first_drawn_voxel(plain):
    path, srv = plain
    # along +x at y = 0.1, z = 0.2 the ball (patch 0) starts at x = -2 - sqrt(3.5^2 - 0.05)
    body = {"view": {}, "origin": [-20.0, 0.1, 0.2], "direction": [2.0, 0.0, 0.0], "t": 1}
    st, d = get_json(srv, "/api/pick", method="POST", body=body)
    assert st == 200 and d["frame"] == 1
    x0 = -2 - np.sqrt(3.5 ** 2 - (0.1 + 0.5) ** 2 - 0.2 ** 2)    # frame 1: ball at y = -0.5
    assert abs(d["point"][0] - x0) <= 0.5 + 1e-9 and d["point"][1:] == [0.1, 0.2]
    assert d["record"] == json.loads(json.dumps(igavox.probe(path, d["point"], frames=[1])[0]))
    # a clip plane keeping x >= 1 moves the hit into the box (patch 1, x from 1)
    body["view"] = {"planes": [{"normal": [1, 0, 0], "point": [1.0, 0, 0], "mode": "clip"}]}
    st, d = get_json(srv, "/api/pick", method="POST", body=body)
    assert d["record"]["patch"] == 1 and 1.0 <= d["point"][0] <= 1.5
    # a slice plane: where the ray crosses it, when nearer than the volume's first sample
    sl = {"normal": [1, 0, 0], "point": [2.0, 0, 0], "mode": "slice"}
    body["view"] = {"volume": False, "planes": [sl]}
    st, d = get_json(srv, "/api/pick", method="POST", body=body)
    assert d["point"] == pytest.approx([2.0, 0.1, 0.2], abs=1e-12) and d["record"]["patch"] == 1
    body["view"] = {"planes": [sl]}
    st, d = get_json(srv, "/api/pick", method="POST", body=body)
    assert d["record"]["patch"] == 0 and d["point"][0] < -4
    # a hidden patch is passed through; a ray missing the grid hits nothing
    body["view"] = {"labels": {"hidden": [0]}}
    st, d = get_json(srv, "/api/pick", method="POST", body=body)
    assert d["record"]["patch"] == 1
    body.update(view={}, origin=[-20.0, 30.0, 0.0])
    st, d = get_json(srv, "/api/pick", method="POST", body=body)
    assert st == 200 and d["point"] is None and d["record"] is None
    for bad in ({"view": {}, "origin": [0, 0], "direction": [1, 0, 0]},
                {"view": {}, "origin": [0, 0, 0], "direction": [1, 0, True]}, [1, 2]):
        assert_error(srv, "/api/pick", 400, ["body"], method="POST", body=bad)


def with_host(srv, host, path="/api/meta"):
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=30)
    try:
        c.putrequest("GET", path, skip_host=True)
        c.putheader("Host", host)
        c.endheaders()
        r = c.getresponse()
        return r.status, r.read()
    finally:
        c.close()


def test_host_header_is_checked(plain):
    path, srv = plain
    for host in (f"localhost:{srv.port}", f"127.0.0.1:{srv.port}", f"[::1]:{srv.port}",
                 f"LocalHost:{srv.port}"):
        assert with_host(srv, host)[0] == 200, host
    for host in ("evil.example:%d" % srv.port, "localhost", f"localhost:{srv.port + 1}",
                 f"127.0.0.1.evil.example:{srv.port}", ""):
        for path in ("/api/meta", "/", "/store/zarr.json"):
            st, body = with_host(srv, host, path)
            assert st == 421 and "not this server's address" in json.loads(body)["error"], host


def test_token_beyond_loopback(tmp_path):
    path = make_store(tmp_path / "s.zarr")
    srv = ViewerServer(path, host="0.0.0.0", warm=False).start()
    try:
        assert srv.token and len(srv.token) >= 32 and f"?token={srv.token}" in srv.url
        assert_error(srv, "/api/meta", 403, ["token"])
        assert_error(srv, "/", 403, ["token"])
        assert_error(srv, "/api/meta?token=wrong", 403)
        st, h, _ = request(srv, f"/?token={srv.token}")
        cookie = f"igavox_token_{srv.port}"
        assert st == 200 and f"{cookie}={srv.token}" in h["Set-Cookie"]
        assert "HttpOnly" in h["Set-Cookie"] and "SameSite=Strict" in h["Set-Cookie"]
        assert_error(srv, "/api/meta", 403, headers={"Cookie": f"igavox_token={srv.token}x"})
        for hdr in ({"Cookie": f"{cookie}={srv.token}"}, {"X-Igavox-Token": srv.token}):
            st, _, _ = request(srv, "/static/main.js", headers=hdr)
            assert st == 200
            st, _, _ = request(srv, "/api/frame?field=temp&t=0", headers=hdr)
            assert st == 200
        # any Host on a wildcard address: the token guards it
        c = http.client.HTTPConnection(srv.host, srv.port, timeout=30)
        c.putrequest("GET", "/api/meta", skip_host=True)
        c.putheader("Host", "some.name.example:1234")
        c.putheader("X-Igavox-Token", srv.token)
        c.endheaders()
        assert c.getresponse().status == 200
        c.close()
    finally:
        srv.stop()
    loop = ViewerServer(path, warm=False)
    assert loop.token is None and "token" not in loop.url


def test_lock_files_are_not_served(plain):
    path, srv = plain
    for name in ("igavox.lock", "igavox.lock.owner"):
        open(os.path.join(path, name), "a").close()
        assert_error(srv, f"/store/{name}", 404)
    st, _, _ = request(srv, "/store/zarr.json")
    assert st == 200


def test_bodies(plain):
    path, srv = plain
    hidden = list(range(0, 48000))
    body = json.dumps({"labels": {"hidden": hidden}}).encode()
    assert 250_000 < len(body) < 400_000
    st, d = get_json(srv, "/api/view", method="PUT", body=body)
    assert st == 200 and d["labels"]["hidden"] == hidden
    # a body sent in pieces is read whole
    c = http.client.HTTPConnection(srv.host, srv.port, timeout=60)
    c.putrequest("POST", "/api/tf")
    c.putheader("Content-Type", "application/json")
    c.putheader("Transfer-Encoding", "chunked")
    c.endheaders()
    for k in range(0, len(body), 4096):
        piece = body[k:k + 4096]
        c.send(b"%x\r\n%s\r\n" % (len(piece), piece))
    c.send(b"0\r\n\r\n")
    r = c.getresponse()
    assert r.status == 200, r.read()[:200]
    assert json.loads(r.read())["view"]["labels"]["hidden"] == hidden
    c.close()
    assert_error(srv, "/api/tf", 400, ["larger than"], method="POST",
                 body=b"[" + b"0," * (3 << 20) + b"0]")
    for depth in (33, 100, 100_000):
        for text in ("[" * depth + "]" * depth,
                     '{"labels": {"hidden": ' + "[" * depth + "]" * depth + "}}"):
            assert_error(srv, "/api/tf", 400, ["nested"], method="POST", body=text.encode())
    for bad in (b'{"density": NaN}', b'{"density": Infinity}', b'{"density": -Infinity}',
                b'{"density": 1e999}', b'{"range": [0, NaN]}'):
        assert_error(srv, "/api/view", 400, method="PUT", body=bad)
        assert_error(srv, "/api/pick", 400, method="POST", body=bad)


def test_cli_model_and_token(cube, plain):
    import subprocess
    from _cli import igavox_command, one_line
    _, path, model_file = cube
    r = subprocess.run(igavox_command("view", plain[0], "--model", model_file),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not the model" in one_line(r.stderr)
    p = subprocess.Popen(igavox_command("view", path, "--model", model_file, "--host",
                                        "0.0.0.0"), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert "?token=" in line, line
        url = line.split(" at ")[1].split()[0]
        token = url.split("?token=")[1]
        port = int(url.split(":")[2].split("/")[0])
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        c.request("GET", "/api/probe/series?x=0.45&y=0.5&z=0.55&follow=1",
                  headers={"X-Igavox-Token": token})
        r = c.getresponse()
        d = json.loads(r.read())
        assert r.status == 200 and d["exact"] and len(d["records"]) == 3
        c.request("GET", "/api/meta")
        r = c.getresponse()
        r.read()
        assert r.status == 403
    finally:
        p.terminate()
        p.wait(30)
