"""Probes in the page (headless Chromium): the hover readout is igavox.probe's record at
the first drawn sample under the cursor, a pinned probe charts one point per frame and its
marker follows the material point, and a server that is gone shows a banner while the page
backs off."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

pytest.importorskip("aiohttp")
pytest.importorskip("playwright.sync_api", reason="playwright is not installed (the 'test' extra)")

# browser: the module-scoped headless Chromium fixture of the viewer's browser tests
from test_viewer_browser import H, W, browser, drawn, open_viewer  # noqa: E402,F401

import igavox  # noqa: E402
from _probe_models import SHIFT, cube_store  # noqa: E402
from _viewer_store import make_store  # noqa: E402
from igavox.view.defaults import camera_basis  # noqa: E402
from igavox.view.spec import Camera  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402


CAMERA = {"position": [0.5, -40.0, 0.3], "focal_point": [0.5, 0.0, 0.0], "up": [0, 0, 1],
          "projection": "perspective", "fov": 30.0}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("bprobe") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store).start()
    yield srv
    srv.stop()


def set_spec(page, spec):
    page.evaluate("s => { const v = window.igavoxViewer; v.setSpec({...v.spec, ...s}); }", spec)
    drawn(page)


def ray(cam, px, py):
    """The ray through canvas pixel (px, py), written out from docs/view.md's camera."""
    c = Camera.from_dict(cam)
    f, r, u = camera_basis(c)
    t = math.tan(math.radians(c.fov) / 2)
    nx, ny = px / W * 2 - 1, 1 - py / H * 2
    return np.asarray(c.position), f + r * nx * t * W / H + u * ny * t


def project(cam, p):
    c = Camera.from_dict(cam)
    f, r, u = camera_basis(c)
    v = np.asarray(p) - np.asarray(c.position)
    t = math.tan(math.radians(c.fov) / 2)
    z = v @ f
    return np.array([((v @ r) / (z * t * W / H) + 1) / 2 * W, (1 - (v @ u) / (z * t)) / 2 * H])


def test_hover_readout_is_the_probe_record(browser, server, store):
    ctx, page = open_viewer(browser, server)
    try:
        set_spec(page, {"camera": CAMERA, "frame": 2})
        for px, py in ((W / 2 + 20, H / 2), (W / 2 - 30, H / 2 + 10), (5, 5)):
            hit = page.evaluate("([x, y]) => window.igavoxViewer.probes.hoverAt(x, y)", [px, py])
            if px == 5:          # a corner pixel: the ray misses the model
                assert hit["point"] is None and hit["record"] is None
                assert "nothing drawn" in page.locator(".igv-probe-hover").inner_text()
                continue
            assert hit["frame"] == 2 and hit["record"] and hit["record"]["inside"], (px, py, hit)
            o, d = ray(CAMERA, px, py)
            off = np.asarray(hit["point"]) - o
            assert np.linalg.norm(np.cross(off, d / np.linalg.norm(d))) < 1e-6   # on the ray
            want = json.loads(json.dumps(igavox.probe(store, hit["point"], frames=[2])[0]))
            assert hit["record"] == want
            text = page.locator(".igv-probe-hover").inner_text()
            assert f"patch {want['patch']}" in text
            assert f"temp = {float(np.float32(want['fields']['temp'])):.6g}"[:10] in text
        # the real mouse: the readout of the pixel under it, asked again in another frame
        box = page.locator("canvas.igv-view").bounding_box()
        page.mouse.move(box["x"] + W / 2 + 20, box["y"] + H / 2)
        page.wait_for_function("(p => p.hover && p.hover.point && p.hover.point[0] > 1)"
                               "(window.igavoxViewer.probes)", timeout=30000)
        page.evaluate("window.igavoxViewer.setFrame(3)")
        page.wait_for_function("window.igavoxViewer.probes.hover.frame === 3", timeout=30000)
        hit = page.evaluate("window.igavoxViewer.probes.hover")
        assert hit["record"] == json.loads(json.dumps(igavox.probe(store, hit["point"],
                                                                   frames=[3])[0]))
    finally:
        ctx.close()


def test_pinned_probe_charts_every_frame(browser, server, store):
    ctx, page = open_viewer(browser, server)
    try:
        set_spec(page, {"camera": CAMERA, "frame": 0})
        box = page.locator("canvas.igv-view").bounding_box()
        page.mouse.move(box["x"] + W / 2 + 30, box["y"] + H / 2)
        page.mouse.down()
        page.mouse.up()
        page.wait_for_function("window.igavoxViewer.probes.pins.length === 1", timeout=30000)
        pin = page.evaluate("window.igavoxViewer.probes.pins[0]")
        assert pin["points"] == 4 and [r["frame"] for r in pin["records"]] == [0, 1, 2, 3]
        # the charted field's series (the view's field)
        assert pin["records"] == json.loads(json.dumps(igavox.probe(store, pin["point"],
                                                                    fields=["temp"])))
        # another field shown: its series is asked for
        set_spec(page, {"field": "pressure", "range": None})
        page.wait_for_function("'pressure' in window.igavoxViewer.probes.pins[0].records[0]"
                               ".fields", timeout=30000)
        pin = page.evaluate("window.igavoxViewer.probes.pins[0]")
        assert pin["records"] == json.loads(json.dumps(igavox.probe(store, pin["point"],
                                                                    fields=["pressure"])))
        assert pin["points"] == 4
        csv = page.evaluate("window.igavoxViewer.probes.csv(1)").strip().splitlines()
        assert len(csv) == 5 and csv[0].startswith("frame,time,inside,patch")
        # a second probe; removing the first leaves one
        page.evaluate("window.igavoxViewer.probes.pin(%d, %d)" % (W / 2 - 50, H / 2))
        page.wait_for_function("window.igavoxViewer.probes.pins.length === 2", timeout=30000)
        assert page.locator(".igv-probe-item canvas").count() == 2
        page.evaluate("window.igavoxViewer.probes.unpin(1)")
        assert page.evaluate("window.igavoxViewer.probes.pins.length") == 1
    finally:
        ctx.close()


def test_marker_follows_the_material_point(browser, tmp_path_factory):
    m, path, _ = cube_store(tmp_path_factory.mktemp("bprobe"), resolution=16)
    cam = {"position": [0.8, -8.0, 0.6], "focal_point": [0.8, 0.5, 0.6], "up": [0, 0, 1],
           "projection": "perspective", "fov": 30.0}
    with ViewerServer(path, model=m) as srv:
        ctx, page = open_viewer(browser, srv)
        try:
            set_spec(page, {"camera": cam, "frame": 0})
            p0 = [0.45, 0.5, 0.55]
            page.evaluate("p => window.igavoxViewer.probes.pinPoint(p)", p0)
            pin = page.evaluate("window.igavoxViewer.probes.pins[0]")
            assert pin["follow"] and pin["points"] == 3
            for t in range(3):
                page.evaluate("t => window.igavoxViewer.setFrame(t)", t)
                want = project(cam, np.asarray(p0) + t * SHIFT)
                # the markers are redrawn when the page has taken the frame change in
                t_end = time.monotonic() + 20
                while True:
                    mark = page.evaluate("window.igavoxViewer.probes.pins[0].marker")
                    if (mark is not None and np.allclose(mark, want, atol=1e-6)
                            or time.monotonic() > t_end):
                        break
                    page.wait_for_timeout(50)
                np.testing.assert_allclose(mark, want, atol=1e-6)
        finally:
            ctx.close()


def test_server_gone_shows_a_banner_and_backs_off(browser, tmp_path):
    path = make_store(tmp_path / "s.zarr")
    srv = ViewerServer(path).start()
    ctx, page = open_viewer(browser, srv)
    try:
        drawn(page)
        sent = []
        page.on("request", lambda r: sent.append(r.url))
        srv.stop()
        page.evaluate("window.igavoxViewer.setBits(16)")     # every frame asked again: fails
        page.wait_for_timeout(1000)
        start = len(sent)
        page.wait_for_timeout(4000)
        n = len(sent) - start
        # 0.5 s, 1 s, 2 s...: a handful of tries in 4 s, not thousands
        assert n <= 6, (n, sent[start:start + 20])
        page.wait_for_selector(".igv-banner", state="visible", timeout=10000)
        banner = page.locator(".igv-banner")
        assert "not answering" in banner.inner_text()
        bb = banner.bounding_box()
        assert bb["y"] == 0 and bb["height"] > 10
        stats = page.evaluate("window.igavoxHealth")
        assert stats["refused"] > 0
    finally:
        ctx.close()
