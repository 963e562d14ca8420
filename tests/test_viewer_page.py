"""The viewer page's tools in headless Chromium: the isosurface view against the offline
renderer, the transfer-function editor, the linked slice views, the address's view
state, the help overlay.

The isosurface picture is compared with igavox.render's of the same spec and the same
quantized field (tests/test_viewer_browser.py does so for the volume views); slices
with the store's own values at the plane; the editor's edits with the spec they make.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(the 'test' extra)")
if not os.path.exists("/usr/bin/chromium"):
    pytest.skip("/usr/bin/chromium is absent; browser tests need it", allow_module_level=True)

from _viewer_store import make_store  # noqa: E402
import igavox  # noqa: E402
# browser: the module-scoped headless Chromium fixture of the viewer's browser tests
from test_viewer_browser import (H, W, browser, drawn, open_viewer, pixels,  # noqa: E402,F401
                                 resolved, set_spec)
from igavox.store import VoxelStore  # noqa: E402
from igavox.view import ViewSpec  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402

IMG = os.path.join(os.path.dirname(__file__), "..", "docs", "img")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("page") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def page(browser, server):
    ctx, pg = open_viewer(browser, server)
    yield pg
    assert not pg.errors, pg.errors
    ctx.close()


def reference(store, spec: ViewSpec) -> np.ndarray:
    """igavox.render's picture of the spec from the field quantized as the viewer's (8 bit)."""
    from igavox.render import raycast, to_rgb8
    from igavox.view.quantize import dequantize, quantize
    vs = VoxelStore.open(store)
    fr = vs.read_frame(spec.frame)

    def quantized(name):
        st = vs.field_stats[name]
        return dequantize(quantize(fr["fields"][name], st["min"], st["max"], bits=8),
                          st["min"], st["max"], bits=8)
    cf = spec.iso.color_field if spec.mode == "iso" else None
    return to_rgb8(raycast(spec, vs.spec.grid, field=quantized(spec.field), labels=fr["labels"],
                           color=quantized(cf) if cf else None, size=(W, H)), spec.background)


def shot(page, name):
    """The docs' screenshots, refreshed only when asked (``IGAVOX_UPDATE_DOCS=1``): a test
    run leaves the checkout as it found it."""
    if os.environ.get("IGAVOX_UPDATE_DOCS"):
        os.makedirs(IMG, exist_ok=True)
        page.screenshot(path=os.path.join(IMG, name))


# ------------------------------------------------------------------ the isosurface view
@pytest.mark.parametrize("name, d", [
    ("plane of temp", {"mode": "iso", "field": "temp", "iso": {"value": 13.0}}),
    ("curved, pressure", {"mode": "iso", "field": "pressure", "iso": {"value": 4.0},
                          "colormap": "magma", "step": 0.5}),
    ("half opaque, clipped", {"mode": "iso", "field": "pressure", "iso": {"opacity": 0.6},
                              "planes": [{"normal": "-x", "point": [1.0, 0, 0]}]}),
    ("threshold", {"field": "temp", "threshold": [9.0, 13.0], "opacity": "flat"}),
    ("coloured by temp", {"mode": "iso", "field": "pressure", "iso": {"value": 4.0,
                          "color_field": "temp"}, "colormap": "turbo", "frame": 1}),
])
def test_iso_and_threshold_match_the_offline_renderer(page, store, name, d):
    from igavox.render.raycast import resolve_color
    spec = resolve_color(resolved(store, d), VoxelStore.open(store))
    set_spec(page, spec.to_dict())
    got, ref = pixels(page), reference(store, spec)
    if name == "coloured by temp":
        shot(page, "viewer_iso.png")
    bg = np.round(np.asarray(spec.background) * 255)
    assert (np.abs(ref.astype(int) - bg).max(-1) > 10).mean() > 0.02, "the reference is empty"
    diff = np.abs(got.astype(int) - ref.astype(int))
    # (here the two agree to a pixel or two off by 1/255; the bound is the volume views')
    assert diff.mean() <= 2.0, (name, diff.mean())
    assert (diff.max(-1) <= 8).mean() >= 0.99, (name, (diff.max(-1) <= 8).mean())


# ------------------------------------------------------------------ the transfer-function editor
def _curve_box(page):
    return page.locator("[data-k=tfCurve]").bounding_box()


def test_dragging_an_opacity_point_changes_the_spec_and_the_picture(page, store):
    spec = resolved(store, {"opacity": "ramp"})
    set_spec(page, spec.to_dict())
    before = pixels(page)
    box = _curve_box(page)
    x0, y0 = page.evaluate("window.igavoxPage.tfe.pointPx(0)")     # ramp: (0, 0)
    page.mouse.move(box["x"] + x0, box["y"] + y0)
    page.mouse.down()
    page.mouse.move(box["x"] + x0 + 1, box["y"] + box["height"] / 2, steps=4)
    page.mouse.up()
    page.wait_for_function("Array.isArray(window.igavoxViewer.spec.opacity)")
    pts = page.evaluate("window.igavoxViewer.spec.opacity")
    assert len(pts) == 2 and pts[1] == [1.0, 1.0]
    # the canvas' middle row is weight 1/2 (6 px margins), x stayed at its left end
    assert pts[0][0] == pytest.approx(1 / (box["width"] - 12), abs=0.01)
    assert pts[0][1] == pytest.approx(0.5, abs=0.03)
    after = pixels(page)
    assert (np.abs(after.astype(int) - before.astype(int)).max(-1) > 8).sum() > 50
    # the edited spec is one igavox render draws the same
    live = resolved(store, page.evaluate("window.igavoxViewer.spec"))
    diff = np.abs(after.astype(int) - reference(store, live).astype(int))
    assert diff.mean() <= 2.0
    shot(page, "viewer_tf_editor.png")
    # a click adds a point, a double click on it removes it
    page.mouse.click(box["x"] + box["width"] * 0.7, box["y"] + box["height"] * 0.8)
    page.wait_for_function("window.igavoxViewer.spec.opacity.length === 3")
    x, y = page.evaluate("window.igavoxPage.tfe.pointPx(1)")
    page.mouse.dblclick(box["x"] + x, box["y"] + y)
    page.wait_for_function("window.igavoxViewer.spec.opacity.length === 2")


def test_histogram_in_the_editor_is_the_frames(page, store):
    set_spec(page, resolved(store, {"field": "pressure", "frame": 2}).to_dict())
    page.wait_for_function("(() => { const h = window.igavoxPage.tfe.histogram;"
                           " return h && h.field === 'pressure' && h.frame === 2; })()")
    h = page.evaluate("window.igavoxPage.tfe.histogram")
    v = VoxelStore.open(store).read_frame(2)["fields"]["pressure"].astype(np.float32)
    counts, _ = np.histogram(v[np.isfinite(v)], bins=len(h["counts"]), range=h["range"])
    assert h["counts"] == counts.tolist()


def test_range_boxes_follow_the_field(page, store):
    set_spec(page, resolved(store, {"field": "temp"}).to_dict())
    page.select_option("[data-k=field]", "pressure")
    page.wait_for_function("window.igavoxViewer.spec.field === 'pressure'")
    st = VoxelStore.open(store).field_stats["pressure"]
    lo, hi = page.evaluate("[+document.querySelector('[data-k=lo]').value,"
                           " +document.querySelector('[data-k=hi]').value]")
    assert lo == pytest.approx(st["min"], rel=1e-5) and hi == pytest.approx(st["max"], rel=1e-5)


# ------------------------------------------------------------------ linked section views
def trilinear_reference(values, desc):
    """The NaN-aware trilinear rule at every pixel of a section, vectorized NumPy."""
    H, W = desc["shape"]
    u, v, c, s = (np.asarray(desc[k]) for k in ("u", "v", "corner", "spacing"))
    jj, ii = np.mgrid[0:H, 0:W]
    p = c + (ii[..., None] + 0.5) * s * u - (jj[..., None] + 0.5) * s * v
    q = (p - np.asarray([-6.0, -5.0, -4.0])) / 0.5 - 0.5                 # the test grid's
    f = np.floor(q).astype(int)
    acc = np.zeros((H, W))
    wsum = np.zeros((H, W))
    Z, Y, X = values.shape
    for corner in np.ndindex(2, 2, 2):
        idx = f + np.asarray(corner)
        ok = np.all((idx >= 0) & (idx < (X, Y, Z)), axis=-1)
        x = np.full((H, W), np.nan)
        x[ok] = values[idx[ok][:, 2], idx[ok][:, 1], idx[ok][:, 0]]
        w = np.prod(np.where(np.asarray(corner, bool), q - f, 1 - (q - f)), axis=-1)
        good = ok & np.isfinite(x)
        acc[good] += (w * x)[good]
        wsum[good] += w[good]
    return np.where(wsum >= 0.5, acc / np.where(wsum > 0, wsum, 1), np.nan)


def test_sections_show_the_stores_values_and_move_with_the_probe(page, store):
    set_spec(page, resolved(store, {"field": "temp", "frame": 1, "colormap": "viridis"}).to_dict())
    page.evaluate("window.igavoxPage.slices.update(true)")
    page.wait_for_function("window.igavoxPage.slices.ready() && "
                           "window.igavoxPage.slices.desc(0).frame === 1")
    vals = VoxelStore.open(store).read_frame(1)["fields"]["temp"].astype(np.float64)
    centre = [0.0, 0.0, 0.0]            # the grid box's centre: the first probe
    for k in range(3):
        desc = page.evaluate(f"window.igavoxPage.slices.desc({k})")
        got = np.asarray(page.evaluate(f"Array.from(window.igavoxPage.slices.values({k}),"
                                       " (x) => Number.isNaN(x) ? null : x)"), float)
        got = got.reshape(desc["shape"])
        assert desc["normal"] == [1.0 * (a == k) for a in range(3)]
        np.testing.assert_allclose(desc["origin"], centre)
        ref = trilinear_reference(vals, desc)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
        np.testing.assert_allclose(got[np.isfinite(got)], ref[np.isfinite(ref)], atol=1e-4)
    # the colours are the view's table at those values
    from igavox.view import transfer_function
    tf = transfer_function(resolved(store, page.evaluate("window.igavoxViewer.spec")))
    desc = page.evaluate("window.igavoxPage.slices.desc(2)")
    got = np.asarray(page.evaluate("Array.from(window.igavoxPage.slices.values(2))"), float)
    got = got.reshape(desc["shape"])
    j, i = np.argwhere(np.isfinite(got))[len(np.argwhere(np.isfinite(got))) // 2]
    rgb = page.evaluate(f"Array.from(document.querySelector('[data-k=slice2]').getContext('2d')"
                        f".getImageData({i}, {j}, 1, 1).data)")[:3]
    x = 255 * np.clip((got[j, i] - tf.vmin) / (tf.vmax - tf.vmin), 0, 1)
    r0 = min(int(x), 254)
    expect = tf.table[r0, :3] * (1 - (x - r0)) + tf.table[r0 + 1, :3] * (x - r0)
    np.testing.assert_allclose(np.asarray(rgb) / 255, expect, atol=1.5 / 255)
    # a click on section 3 (normal z) moves the probe there: the event, then the sections
    page.evaluate("window.probeSeen = []; document.addEventListener('igavox:probe',"
                  " (e) => window.probeSeen.push(e.detail))")
    box = page.locator("[data-k=slice2]").bounding_box()
    page.mouse.click(box["x"] + 60.5, box["y"] + 50.5)
    page.wait_for_function("window.probeSeen.length === 1")
    seen = page.evaluate("window.probeSeen[0]")
    u, v, c, s = (np.asarray(desc[k]) for k in ("u", "v", "corner", "spacing"))
    # (the browser rounds the pointer to whole CSS pixels)
    np.testing.assert_allclose(seen["position"], c + 60.5 * s * u - 50.5 * s * v, atol=1.01 * s)
    assert abs(np.dot(np.asarray(seen["position"]) - np.asarray(desc["origin"]), desc["normal"])) \
        < 1e-9                                               # on the section's plane
    assert seen["source"] == "slices"
    page.wait_for_function("JSON.stringify(window.igavoxPage.slices.desc(0).origin) === "
                           "JSON.stringify(window.igavoxPage.slices.probe)")
    np.testing.assert_allclose(page.evaluate("window.igavoxPage.slices.desc(0).origin"),
                               seen["position"], atol=1e-9)
    # ... and the probe readout: what igavox.probe says is at that point in this frame
    page.wait_for_function("(() => { const h = window.igavoxViewer.probes.hover;"
                           " return h && h.record && JSON.stringify(h.point) === "
                           f"'{json.dumps(seen['position'], separators=(',', ':'))}'; }})()")
    rec = page.evaluate("window.igavoxViewer.probes.hover.record")
    want, = igavox.probe(store, seen["position"], frames=[rec["frame"]])
    assert rec["inside"] == want["inside"] and rec["patch"] == want["patch"]
    for name, value in want["fields"].items():
        assert (rec["fields"][name] is None) == (value is None)
        if value is not None:
            assert rec["fields"][name] == pytest.approx(value, rel=1e-12, abs=1e-12)
    # a pinned probe moves the sections to its point
    point = [0.5, -0.25, 0.25]
    page.evaluate(f"window.igavoxViewer.probes.pinPoint({json.dumps(point)})")
    page.wait_for_function("window.probeSeen.some((d) => d.source === 'probe')")
    page.wait_for_function(f"window.igavoxPage.slices.desc(0).origin[1] === {point[1]}")
    page.evaluate("window.igavoxViewer.probes.unpin(window.igavoxViewer.probes.pins[0].id)")
    # a probe from elsewhere (another module dispatching the event) moves them too
    page.evaluate("document.dispatchEvent(new CustomEvent('igavox:probe',"
                  " {detail: {position: [1.0, 0.5, -0.5], source: 'test'}}))")
    page.wait_for_function("window.igavoxPage.slices.desc(1).origin[1] === 0.5")
    shot(page, "viewer_sections.png")


def test_an_oblique_plane_is_its_section(page, store):
    set_spec(page, resolved(store, {"field": "pressure", "planes": [
        {"normal": [0.3, -0.5, 0.8], "point": [0.5, -0.3, 0.7], "mode": "clip"}]}).to_dict())
    page.wait_for_function("(() => { const d = window.igavoxPage.slices.desc(0);"
                           " return d && d.field === 'pressure' && Math.abs(d.normal[2] - 0.8 /"
                           " Math.hypot(0.3, 0.5, 0.8)) < 1e-9; })()")
    desc = page.evaluate("window.igavoxPage.slices.desc(0)")
    got = np.asarray(page.evaluate("Array.from(window.igavoxPage.slices.values(0),"
                                   " (x) => Number.isNaN(x) ? null : x)"), float)
    got = got.reshape(desc["shape"])
    vals = VoxelStore.open(store).read_frame(0)["fields"]["pressure"].astype(np.float64)
    ref = trilinear_reference(vals, desc)
    assert np.isfinite(ref).sum() > 100
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got[np.isfinite(got)], ref[np.isfinite(ref)], atol=1e-3)


# ------------------------------------------------------------------ the address, help, buttons
def test_the_address_holds_the_view(browser, server, page, store):
    spec = resolved(store, {"mode": "iso", "field": "pressure", "iso": {"value": 3.0},
                            "colormap": "magma", "opacity": [[0, 0.2], [0.5, 0.9], [1, 0.4]],
                            "threshold": [1.0, 9.0], "frame": 2,
                            "planes": [{"normal": "-y", "point": [0, 0.5, 0]}]})
    set_spec(page, spec.to_dict())
    page.evaluate("window.igavoxPage.url.flush()")
    url = page.evaluate("location.href")
    assert "#view=" in url
    ctx = browser.new_context(viewport={"width": 900, "height": 700})
    other = ctx.new_page()
    other.goto(url)
    other.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=60000)
    got = ViewSpec.from_dict(other.evaluate("window.igavoxViewer.spec"))
    mine = ViewSpec.from_dict(page.evaluate("window.igavoxViewer.spec"))
    assert got.replace(size=None) == mine.replace(size=None)
    assert got.mode == "iso" and got.iso.value == 3.0 and got.frame == 2
    ctx.close()


def test_help_overlay_and_tooltips(page):
    page.locator("canvas.igv-view").click()
    assert not page.evaluate("window.igavoxPage.help.open")
    page.keyboard.press("?")
    assert page.evaluate("window.igavoxPage.help.open")
    text = page.inner_text(".igv-help")
    from_js = page.evaluate("Array.from(document.querySelectorAll('.igv-help td b'),"
                            " (b) => b.textContent)")
    for key in ("space", "← / →", "Home / End", "r", "c", "?", "wheel", "ctrl + drag"):
        assert key in from_js, key
    assert "reset the camera" in text
    shot(page, "viewer_help.png")
    page.keyboard.press("Escape")
    assert not page.evaluate("window.igavoxPage.help.open")
    untitled = page.evaluate("""Array.from(document.querySelectorAll(
        '.igv input, .igv select, .igv button, .igv canvas'))
        .filter((e) => !e.closest('[title]') || !e.closest('[title]').title)
        .map((e) => e.dataset.k || e.className || e.tagName)""")
    assert untitled == [], untitled


def test_save_view_leaves_the_default_and_make_default_sets_it(page, server, store):
    import json
    import urllib.request

    def current():
        with urllib.request.urlopen(server.url + "api/view") as r:
            return json.loads(r.read())
    before = current()
    set_spec(page, resolved(store, {"colormap": "cividis"}).to_dict())
    with page.expect_download() as dl:
        page.click("[data-k=save]")
    with open(dl.value.path(), encoding="utf-8") as fh:
        assert ViewSpec.from_json(fh.read()).colormap == "cividis"
    assert current() == before
    page.click("[data-k=makeDefault]")
    page.wait_for_function("document.querySelector('.igv-status').textContent.includes('new tabs')")
    assert current()["colormap"] == "cividis"
    # reset camera keeps the colormap, reset all takes the default view
    page.evaluate("window.igavoxViewer.edit((s) => { s.camera.fov = 50; })")
    page.click("[data-k=resetCamera]")
    page.wait_for_function("window.igavoxViewer.spec.camera.fov === 30")
    assert page.evaluate("window.igavoxViewer.spec.colormap") == "cividis"


def test_reduced_pictures_while_moving_then_the_full_one(page, store):
    set_spec(page, resolved(store, {}).to_dict())
    est = page.evaluate("window.igavoxViewer.state.refineEstimateMs")
    assert est is not None and est > 0
    n = page.evaluate("window.igavoxViewer.state.drawCount")
    page.evaluate("window.igavoxViewer.edit((s) => { s.camera.fov = 31; }, {tables: false})")
    page.wait_for_function(f"window.igavoxViewer.state.drawCount > {n}")
    first = page.evaluate("window.igavoxViewer.state.drawnScale")
    expect = max(1, min(8, int(np.ceil(np.sqrt(est / 60)))))
    assert first == expect, (first, est)
    drawn(page)
    assert page.evaluate("window.igavoxViewer.state.drawnScale") == 1
    ref = reference(store, resolved(store, page.evaluate("window.igavoxViewer.spec")))
    assert np.abs(pixels(page).astype(int) - ref.astype(int)).mean() <= 2.0


def test_movie_records_one_pass_of_the_frames(page, store):
    """The movie button records the animation from the canvas: a WebM download, and the
    playback went through every frame of the spec's range once."""
    set_spec(page, resolved(store, {"fps": 10}).to_dict())
    page.evaluate("window.framesSeen = []; window.igavoxViewer.onChange((s) => "
                  "window.framesSeen.push(s.frame))")
    with page.expect_download(timeout=120000) as dl:
        page.click("[data-k=movie]")
    assert dl.value.suggested_filename.endswith("-movie.webm")
    with open(dl.value.path(), "rb") as fh:
        data = fh.read()
    # an EBML file of DocType webm, with more than its header (a few small frames of a
    # flat-coloured canvas compress to well under a kilobyte)
    assert data[:4] == b"\x1a\x45\xdf\xa3" and b"webm" in data[:64] and len(data) > 300
    seen = page.evaluate("window.framesSeen")
    assert set(range(4)) <= set(seen), seen
    assert not page.evaluate("window.igavoxPage.movie.recording")


def test_fps_readout_counts_slow_pictures(page, store):
    """Pictures 2.5 s apart read as 0.4 per second (frames per wall second over the
    pictures of the last 5 s, at least two), not as 0."""
    set_spec(page, resolved(store, {}).to_dict())
    page.evaluate("""async () => { const v = window.igavoxViewer;
        const pause = (ms) => new Promise((r) => setTimeout(r, ms));
        await pause(5200);             // the earlier pictures leave the window
        v.redraw(); await v.whenDrawn(); await pause(2500);
        v.redraw(); await v.whenDrawn(); }""")
    fps = page.evaluate("window.igavoxViewer.state.fps")
    assert 0.2 < fps < 0.45, fps
    assert f"{fps:.1f} fps" in page.inner_text(".igv-over")


def test_the_canvas_follows_the_window(browser, server):
    ctx = browser.new_context(viewport={"width": 900, "height": 600})
    pg = ctx.new_page()
    pg.goto(server.url + "?refine=1")
    pg.wait_for_function("window.igavoxPage || window.igavoxError", timeout=60000)
    w0 = pg.evaluate("document.querySelector('canvas.igv-view').clientWidth")
    pg.set_viewport_size({"width": 1100, "height": 500})
    pg.wait_for_function(f"document.querySelector('canvas.igv-view').clientWidth !== {w0}")
    w1, h1 = pg.evaluate("[document.querySelector('canvas.igv-view').clientWidth,"
                         " document.querySelector('canvas.igv-view').clientHeight]")
    assert w1 == w0 + 200 and h1 == 490, (w0, w1, h1)
    assert pg.evaluate("window.igavoxViewer.resolvedSpec()")["size"] == [w1, h1]
    ctx.close()


def test_a_large_picture_may_be_reduced_further(page):
    """The coarsest scale is 8, or what keeps 48 pixels on the picture's shorter side."""
    got = page.evaluate("""async () => { const { createRefiner } = await import("./static/refine.js");
        const out = {};
        for (const [w, h] of [[256, 192], [1020, 790], [1600, 1200]]) {
          const r = createRefiner(); r.drew(1, 1e7); r.changed(performance.now());
          out[`${w}x${h}`] = r.scale(performance.now(), undefined, [w, h]); }
        return out; }""")
    assert got == {"256x192": 8, "1020x790": 790 // 48, "1600x1200": 1200 // 48}


def test_a_camera_edit_draws_on_no_2d_canvas(page, store):
    """Moving the camera redraws the picture only: no 2D canvas (the probes' markers
    without pins, the transfer-function curve) is cleared or drawn again."""
    set_spec(page, resolved(store, {}).to_dict())
    page.evaluate("""() => { const p = window.igavoxViewer.probes;     // (earlier tests' pins)
        while (p.pins.length) p.unpin(p.pins[0].id); }""")
    assert page.evaluate("window.igavoxViewer.probes.pins.length") == 0
    calls = page.evaluate("""() => { const P = CanvasRenderingContext2D.prototype, n = { c: 0 };
        const keep = {};
        for (const k of ["clearRect", "fillRect", "stroke", "fill"]) {
          keep[k] = P[k]; P[k] = function (...a) { n.c++; return keep[k].apply(this, a); }; }
        for (let i = 0; i < 5; i++) window.igavoxViewer.edit((s) => { s.camera.fov = 30 + i; }, { tables: false });
        for (const k in keep) P[k] = keep[k];
        return n.c; }""")
    assert calls == 0
    # an edit of what the curve shows draws it again (the count above can be non-zero)
    calls = page.evaluate("""() => { const P = CanvasRenderingContext2D.prototype, keep = P.clearRect;
        let n = 0; P.clearRect = function (...a) { n++; return keep.apply(this, a); };
        window.igavoxViewer.edit((s) => { s.opacity = [[0, 0], [1, 0.5]]; }, { tables: false });
        P.clearRect = keep; return n; }""")
    assert calls >= 1
    drawn(page)
