"""A published site (igavox publish) in headless Chromium, served by plain static hosts.

The site's page must draw what the server's page draws for the same view (the same
bytes, the same shader: the viewer tests' tolerance), compute the tables the server
computes, play frames, and read only static files with GETs (no ``/api/``).  A site
on another host opens with ``?url=`` when that host sends Access-Control-Allow-Origin
(the one-liner of docs/viewer.md), and says why when it does not.  Playback falls back
on a coarser level while the full one travels (a host that delays the full level),
and the picture is refined when paused.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from test_viewer_browser import (H, W, browser, differs, drawn, open_viewer,  # noqa: F401
                                 pixels, resolved, set_spec)
from _viewer_store import make_store  # noqa: E402
from igavox.viewer.publish import publish  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402
from test_viewer_server import get_json, request  # noqa: E402

# the CORS host of docs/viewer.md ("Publishing a result"), serving the current folder
CORS_HOST = ("import http.server as h; h.test(type('C', (h.SimpleHTTPRequestHandler,), "
             "{'end_headers': lambda s: (s.send_header('Access-Control-Allow-Origin', '*'), "
             "h.SimpleHTTPRequestHandler.end_headers(s))}), port=0, bind='127.0.0.1')")
# a host that sends the full field level (0) of every frame but the first 3 s late
SLOW_HOST = ("import http.server as h, re, time\n"
             "class S(h.SimpleHTTPRequestHandler):\n"
             "    def do_GET(self):\n"
             "        if re.search(r'/data/field/\\d+/\\d+/0/[1-9]\\d*\\.gz', self.path):\n"
             "            time.sleep(3.0)\n"
             "        super().do_GET()\n"
             "h.test(S, port=0, bind='127.0.0.1')\n")

# a host that labels the .gz files Content-Encoding: gzip (the browser inflates them)
GZIP_HOST = ("import http.server as h\n"
             "class G(h.SimpleHTTPRequestHandler):\n"
             "    def end_headers(self):\n"
             "        if self.path.split('?')[0].endswith('.gz'):\n"
             "            self.send_header('Content-Encoding', 'gzip')\n"
             "        super().end_headers()\n"
             "h.test(G, port=0, bind='127.0.0.1')\n")


class Host:
    """A static web server (a child process) over a folder: ``url``, ``stop()``."""

    def __init__(self, folder, code=None):
        cmd = [sys.executable, "-u", "-m", "http.server", "0", "--bind", "127.0.0.1"] \
            if code is None else [sys.executable, "-u", "-c", code]
        self.proc = subprocess.Popen(cmd, cwd=folder, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        line = self.proc.stdout.readline()          # "Serving HTTP on 127.0.0.1 port N ..."
        assert " port " in line, line
        self.port = int(line.split(" port ")[1].split()[0])
        self.url = f"http://127.0.0.1:{self.port}/"

    def stop(self):
        self.proc.terminate()
        self.proc.wait(10)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("pubbrowser") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def site(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("site") / "site"
    publish(store, out, bits=(8, 16))
    return str(out)


@pytest.fixture(scope="module")
def host(site):
    h = Host(site)
    yield h
    h.stop()


def open_site(browser, url, query=""):  # noqa: F811
    """The site's page in a new context; ``page.requests``: (method, url) of each request."""
    ctx = browser.new_context(viewport={"width": 900, "height": 700})
    pg = ctx.new_page()
    pg.errors, pg.requests = [], []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.on("request", lambda r: pg.requests.append((r.method, r.url)))
    pg.goto(url + ("&" if "?" in url else "?") + f"width={W}&height={H}{query}")
    pg.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=60000)
    return ctx, pg


@pytest.fixture(scope="module")
def page(browser, host):  # noqa: F811
    ctx, pg = open_site(browser, host.url)
    assert pg.evaluate("window.igavoxError || null") is None
    yield pg
    assert not pg.errors, pg.errors
    ctx.close()


@pytest.fixture(scope="module")
def server_page(browser, server):  # noqa: F811
    ctx, pg = open_viewer(browser, server)
    yield pg
    ctx.close()


def static_gets_only(requests, origin):
    web = [(m, u) for m, u in requests if u.startswith("http")]
    assert web and all(m == "GET" for m, _ in web), web
    assert not [u for _, u in web if "/api/" in u or not u.startswith(origin)], web
    return web


# ------------------------------------------------------------------ pictures
def test_first_picture_is_the_server_pages(page, server_page, server):
    """Opened as it is, the site shows the store's first view framed as the server
    frames it, and the same picture."""
    _, want = get_json(server, f"/api/view?width={W}&height={H}")
    got = page.evaluate("window.igavoxViewer.spec")
    assert got["frame"] == want["frame"] and got["field"] == want["field"]
    assert got["range"] == pytest.approx(want["range"]) and got["density"] == pytest.approx(want["density"])
    for k in ("position", "focal_point", "ortho_scale"):
        assert np.allclose(got["camera"][k], want["camera"][k], rtol=1e-9, atol=1e-9), k
    a, b = pixels(page), pixels(server_page)
    bg = np.round(np.asarray(want["background"]) * 255)
    assert 0.02 < (np.abs(a - bg).max(-1) > 10).mean() < 0.9
    d = np.abs(a.astype(int) - b.astype(int))
    assert d.mean() <= 2 and (d.max(-1) <= 8).mean() >= 0.99, d.mean()


@pytest.mark.parametrize("d", [
    {"frame": 2, "colormap": "magma", "opacity": "tent"},
    {"field": "pressure", "shading": {"enabled": True}, "labels": {"hidden": [1]},
     "planes": [{"normal": "-x", "point": [1.0, 0, 0], "mode": "clip"}]},
    {"mode": "labels", "labels": {"opacity": 0.3, "highlight": [1]}},
])
def test_views_draw_as_on_the_server_page(page, server_page, store, d):
    spec = resolved(store, d).to_dict()
    set_spec(page, spec)
    set_spec(server_page, spec)
    a, b = pixels(page), pixels(server_page)
    d = np.abs(a.astype(int) - b.astype(int))
    assert d.mean() <= 2 and (d.max(-1) <= 8).mean() >= 0.99, d.mean()
    assert (a.max(-1) > 30).mean() > 0.02


def test_16_bit_frames(page, server_page, store):
    spec = resolved(store, {"frame": 3, "colormap": "turbo"}).to_dict()
    for pg in (page, server_page):
        pg.select_option("[data-k=bits]", "16")
        set_spec(pg, spec)
    try:
        a, b = pixels(page), pixels(server_page)
    finally:
        for pg in (page, server_page):
            pg.select_option("[data-k=bits]", "8")
    d = np.abs(a.astype(int) - b.astype(int))
    assert d.mean() <= 2 and (d.max(-1) <= 8).mean() >= 0.99, d.mean()
    assert any("/field/0/16/0/3.gz" in u for _, u in page.requests)


@pytest.mark.parametrize("d", [
    {},
    {"colormap": "viridis_r", "opacity": "tent", "threshold": [12.0, 16.0], "density": 0.3},
    {"field": "pressure", "labels": {"highlight": [1], "opacity": 0.4}},
    {"mode": "iso", "iso": {"color_field": "pressure"}, "frame": 1, "labels": {"hidden": [1]}},
    {"mode": "labels", "camera": {"projection": "orthographic"}, "size": [300, 100]},
])
def test_tables_are_the_servers(page, server, d):
    """The page computes the tables of an edited view itself (no server): they must be
    the server's (POST /api/tf), numbers and labels."""
    got = page.evaluate("s => window.igavoxViewer.api.send('/api/tf', s).then((r) => r.json)", d)
    status, _, body = request(server, "/api/tf", method="POST", body=d)
    assert status == 200
    want = json.loads(body)
    assert set(got) == set(want)
    for k in ("table", "labels"):
        if want[k] is None:
            assert got[k] is None
        else:
            np.testing.assert_allclose(got[k], want[k], atol=2e-7, err_msg=k)
    for k in ("visible", "n_patches", "title", "units"):
        assert got[k] == want[k], k
    assert [t["label"] for t in got["ticks"]] == [t["label"] for t in want["ticks"]]
    np.testing.assert_allclose([t["value"] for t in got["ticks"]],
                               [t["value"] for t in want["ticks"]], rtol=1e-12)
    gv, wv = got["view"], want["view"]
    assert set(gv) == set(wv)
    for k in wv:
        if k == "camera":
            for c in wv[k]:
                assert np.allclose(gv[k][c], wv[k][c], rtol=1e-9) if isinstance(wv[k][c], (list, float)) \
                    else gv[k][c] == wv[k][c], (k, c)
        elif isinstance(wv[k], float):
            assert gv[k] == pytest.approx(wv[k], rel=1e-12), k
        else:
            assert json.loads(json.dumps(gv[k])) == wv[k], k


def test_plays_frames_from_static_files(page, host):
    page.evaluate("window.igavoxViewer.setFrame(0)")
    a = pixels(page)
    page.click("[data-k=play]")
    seen = set()
    for _ in range(100):
        seen.add(page.evaluate("window.igavoxViewer.state.frame"))
        if len(seen) >= 3:
            break
        page.wait_for_timeout(200)
    page.click("[data-k=play]")
    assert len(seen) >= 3, seen
    assert page.evaluate("window.igavoxViewer.state.frame") != 0 or len(seen) >= 3
    page.evaluate("window.igavoxViewer.setFrame(1)")
    assert differs(a, pixels(page))          # the ball moved
    web = static_gets_only(page.requests, host.url)
    data = [u for _, u in web if "/data/" in u]
    for i in range(4):
        assert any(f"/data/labels/{i}.gz?v=" in u for u in data), i
    # no server-only tool in the page: no probes, no section views
    assert page.evaluate("window.igavoxViewer.probes") is None
    assert page.locator(".igv-site-note").count() == 1


@pytest.mark.parametrize("t", ["1", "all"])
def test_histograms_are_the_servers(page, server, t):
    """The transfer-function editor's histograms: the server's answer, from one file."""
    got = page.evaluate("t => window.igavoxViewer.api.get('/api/histogram', {field: 'pressure', t})"
                        ".then((r) => r.json)", t)
    _, want = get_json(server, f"/api/histogram?field=pressure&t={t}")
    assert got == want
    assert any("/data/histograms.json?v=" in u for _, u in page.requests)


# ------------------------------------------------------------------ other hosts
def test_manifest_address_of_a_url(page):
    got = page.evaluate("""() => import("./static/site.js").then((m) => [
        m.manifestUrl("https://a.org/x/site"), m.manifestUrl("https://a.org/x/site/"),
        m.manifestUrl("https://a.org/x/site/data/manifest.json"), m.manifestUrl("../b/", "https://a.org/x/y/")])""")
    assert got == ["https://a.org/x/site/data/manifest.json"] * 3 + ["https://a.org/x/b/data/manifest.json"]


def test_a_host_that_sends_the_files_gzip_encoded(browser, site, page):  # noqa: F811
    """The browser then hands the page inflated bytes: the same picture."""
    gz = Host(site, GZIP_HOST)
    try:
        ctx, pg = open_site(browser, gz.url)
        assert pg.evaluate("window.igavoxError || null") is None
        spec = page.evaluate("window.igavoxViewer.spec")
        set_spec(pg, spec)
        set_spec(page, spec)
        np.testing.assert_array_equal(pixels(pg), pixels(page))
        assert not pg.errors, pg.errors
        ctx.close()
    finally:
        gz.stop()


def test_the_documented_cors_host_is_the_tested_one():
    doc = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs",
                       "viewer.md")
    with open(doc, encoding="utf-8") as fh:
        assert CORS_HOST.replace("port=0", "port=8001") in fh.read()


def test_url_opens_a_site_on_another_host_that_allows_it(browser, store, host, tmp_path):  # noqa: F811
    other = tmp_path / "other"
    # 2 frames, 16 bit only: told apart by that; the page opens at the bits it has
    publish(store, other, frames="1:4:2", levels=1, bits=(16,))
    cors = Host(str(other), CORS_HOST)
    plain = Host(str(other))
    try:
        ctx, pg = open_site(browser, host.url + "?url=" + cors.url)
        assert pg.evaluate("window.igavoxError || null") is None
        assert pg.evaluate("window.igavoxViewer.meta.n_frames") == 2
        assert pg.evaluate("window.igavoxViewer.state.bits") == 16
        img = pixels(pg)
        assert (img.max(-1) > 30).mean() > 0.02
        web = [(m, u) for m, u in pg.requests if u.startswith("http")]
        assert all(m == "GET" for m, _ in web) and not [u for _, u in web if "/api/" in u]
        assert any(u.startswith(cors.url + "data/field/") for _, u in web)
        assert not any(u.startswith(host.url + "data/") for _, u in web)
        ctx.close()
        # a host that sends no Access-Control-Allow-Origin: the page says so
        ctx, pg = open_site(browser, host.url + "?url=" + plain.url)
        err = pg.evaluate("window.igavoxError")
        assert "Access-Control-Allow-Origin" in err, err
        ctx.close()
    finally:
        cors.stop()
        plain.stop()


def test_plays_from_a_coarser_level_while_the_full_one_travels(browser, site, server_page, store):  # noqa: F811
    slow = Host(site, SLOW_HOST)
    try:
        ctx, pg = open_site(browser, slow.url, "&preview=2")
        assert pg.evaluate("window.igavoxError || null") is None
        pg.evaluate("window.igavoxViewer.whenDrawn()")          # frame 0: full level, fast
        # the first picture came from the coarser level, then the full one
        keys = pg.evaluate("window.igavoxViewer.cache.stats.timeline.map((t) => t.key)")
        fields = [k for k in keys if k.startswith("field/")]
        assert fields[0].endswith("/L1") and any(not k.endswith("/L1") for k in fields), keys
        st = pg.evaluate("[window.igavoxViewer.state.firstPreviewMs, window.igavoxViewer.state.firstFrameMs]")
        assert st[0] is not None and st[0] <= st[1], st
        pg.evaluate("window.igavoxViewer.setSpeed(4)")
        pg.click("[data-k=play]")
        samples = []
        for _ in range(120):
            samples.append(pg.evaluate("[window.igavoxViewer.state.drawn, window.igavoxViewer.state.drawnDiv]"))
            if len({f for f, _ in samples}) >= 3:
                break
            pg.wait_for_timeout(50)
        pg.click("[data-k=play]")
        # frames were shown before their full level came: drawn from level 1
        assert len({f for f, _ in samples}) >= 3, samples
        assert any(f not in (0, None) and div == 2 for f, div in samples), samples
        # paused: refined to the full level, the server page's picture
        drawn(pg)
        assert pg.evaluate("window.igavoxViewer.state.drawnDiv") == 1
        spec = pg.evaluate("window.igavoxViewer.spec")
        set_spec(server_page, spec)
        d = np.abs(pixels(pg).astype(int) - pixels(server_page).astype(int))
        assert d.mean() <= 2 and (d.max(-1) <= 8).mean() >= 0.99, d.mean()
        assert not pg.errors, pg.errors
        ctx.close()
    finally:
        slow.stop()


def test_server_page_with_fallback_draws_the_same(browser, server, server_page, store):  # noqa: F811
    """``igavox view``'s page with ``?fallback=1`` (a site's level of detail) ends on the
    same full picture as without."""
    ctx, pg = open_viewer(browser, server, "&fallback=1&preview=2")
    spec = resolved(store, {"frame": 1}).to_dict()
    set_spec(pg, spec)
    set_spec(server_page, spec)
    assert pg.evaluate("window.igavoxViewer.state.drawnDiv") == 1
    np.testing.assert_array_equal(pixels(pg), pixels(server_page))
    assert not pg.errors, pg.errors
    ctx.close()
