"""The WebGL2 viewer in headless Chromium (Playwright, SwiftShader's WebGL2).

The viewer's picture is compared with the offline renderer's (igavox.render,
the same view spec, the same 8-bit quantized field) and with what the scene
must show (patch colours from cmap's glasbey table where each patch projects).
Small canvases (256 x 192) and a small store keep SwiftShader fast enough.
"""

from __future__ import annotations

import base64
import os

import numpy as np
import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(the 'test' extra)")

CHROMIUM = "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is absent (apt-get install chromium); browser tests need it",
                allow_module_level=True)

from _viewer_store import make_store  # noqa: E402
from igavox.store import VoxelStore  # noqa: E402
from igavox.view import ViewSpec, resolve  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402

W, H = 256, 192
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("browser") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def open_viewer(browser, server, query=""):
    """A new browser context with the viewer's page loaded; ``page.errors`` collects
    the page's uncaught errors."""
    ctx = browser.new_context(accept_downloads=True, viewport={"width": 900, "height": 700})
    pg = ctx.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.goto(server.url + f"?width={W}&height={H}{query}")
    pg.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=60000)
    assert pg.evaluate("window.igavoxError || null") is None
    return ctx, pg


@pytest.fixture(scope="module")
def page(browser, server):
    ctx, pg = open_viewer(browser, server)
    yield pg
    assert not pg.errors, pg.errors
    ctx.close()


def drawn(page):
    page.evaluate("window.igavoxViewer.whenDrawn()")


def pixels(page) -> np.ndarray:
    """The viewer's canvas, (H, W, 3) uint8, rows top to bottom."""
    drawn(page)
    b64 = page.evaluate("""() => { const p = window.igavoxViewer.pixels(); let s = "";
        for (let i = 0; i < p.length; i += 8192) s += String.fromCharCode(...p.subarray(i, i + 8192));
        return btoa(s); }""")
    return np.frombuffer(base64.b64decode(b64), np.uint8).reshape(H, W, 4)[..., :3].copy()


def set_spec(page, spec: dict):
    page.evaluate("s => window.igavoxViewer.setSpec(s)", spec)
    drawn(page)


def resolved(store, d) -> ViewSpec:
    return resolve(ViewSpec.from_dict(d), VoxelStore.open(store), size=(W, H))


def reference(store, spec: ViewSpec, bits: int = 8) -> np.ndarray:
    """The offline renderer's picture of the same spec from the same quantized field."""
    from igavox.render import raycast, to_rgb8
    from igavox.view.quantize import dequantize, quantize
    vs = VoxelStore.open(store)
    fr = vs.read_frame(spec.frame)
    field = None
    if spec.mode == "field":
        st = vs.field_stats[spec.field]
        lo, hi = st["min"], st["max"]
        field = dequantize(quantize(fr["fields"][spec.field], lo, hi, bits=bits), lo, hi,
                           bits=bits)
    return to_rgb8(raycast(spec, vs.spec.grid, field=field, labels=fr["labels"], size=(W, H)),
                   spec.background)


def differs(a, b, min_pixels=50):
    changed = (np.abs(a.astype(int) - b.astype(int)).max(-1) > 8).sum()
    return changed >= min_pixels


CAMERA = {"position": [0.5, -40.0, 0.0], "focal_point": [0.5, 0.0, 0.0], "up": [0, 0, 1],
          "fov": 30}


@pytest.fixture()
def default(page, store):
    spec = resolved(store, {})
    set_spec(page, spec.to_dict())
    return spec


# ------------------------------------------------------------------ pictures
def test_draws_a_non_empty_image(page, default):
    img = pixels(page)
    bg = np.round(np.asarray(default.background) * 255)
    lit = (np.abs(img - bg).max(-1) > 10).mean()
    assert 0.02 < lit < 0.9, lit
    first = page.evaluate("window.igavoxViewer.state.firstFrameMs")
    preview = page.evaluate("window.igavoxViewer.state.firstPreviewMs")
    assert first < 60000
    # the quarter-resolution preview came first; what is read now is the full picture
    assert preview is not None and preview <= first, (preview, first)


def test_first_picture_from_a_coarse_field_then_the_full_one(browser, server, store):
    """``?preview=2``: the first picture samples the field on the grid 2x coarser per
    axis (level 1, an eighth of the bytes); the full picture then uses the full field
    and equals the offline renderer's as in every other view."""
    ctx, pg = open_viewer(browser, server, "&preview=2")
    drawn(pg)
    st = pg.evaluate("({p: window.igavoxViewer.state.firstPreviewMs,"
                     " f: window.igavoxViewer.state.firstFrameMs,"
                     " keys: window.igavoxViewer.cache.stats.timeline.map((t) => t.key)})")
    assert st["p"] is not None and st["p"] <= st["f"], st
    coarse = [k for k in st["keys"] if k.startswith("field/") and k.endswith("/L1")]
    full = [k for k in st["keys"] if k.startswith("field/") and not k.endswith("/L1")]
    assert coarse and full and st["keys"].index(coarse[0]) < st["keys"].index(full[0]), st
    spec = resolved(store, pg.evaluate("window.igavoxViewer.spec"))
    d = np.abs(pixels(pg).astype(int) - reference(store, spec).astype(int))
    assert d.mean() <= 2 and (d.max(-1) <= 8).mean() >= 0.99, (d.mean(), (d.max(-1) <= 8).mean())
    assert not pg.errors, pg.errors
    ctx.close()


def test_menus_are_pythons_lists(page, default):
    """The menus list what igavox.view owns, in its order, as the server sends it: a
    copy in the page's code that drifted from Python fails here."""
    from igavox.view.quantize import BITS
    from igavox.view.spec import (AXES, COLORMAP_PRESETS, OPACITY_PRESETS, PLANE_MODES,
                                  PROJECTIONS)

    def menu(key):
        return page.evaluate("k => [...document.querySelectorAll(`select[data-k=${k}] option`)]"
                             ".map((o) => o.value)", key)
    assert menu("colormap") == list(COLORMAP_PRESETS)
    assert menu("opacity") == list(OPACITY_PRESETS)
    assert menu("projection") == list(PROJECTIONS)
    assert menu("bits") == [str(b) for b in BITS]
    for i in range(3):
        assert menu(f"p{i}n") == list(AXES) and menu(f"p{i}m") == list(PLANE_MODES)
    # the default view's presets are there to be shown
    shown = page.evaluate("['colormap', 'opacity', 'projection'].map("
                          "(k) => document.querySelector(`select[data-k=${k}]`).value)")
    assert shown == [default.colormap, default.opacity, default.camera.projection]


def test_frame_change_by_keyboard(page, default):
    a = pixels(page)
    page.locator("canvas.igv-view").click()
    page.keyboard.press("ArrowRight")
    assert page.evaluate("window.igavoxViewer.state.frame") == 1
    b = pixels(page)
    assert differs(a, b)
    page.keyboard.press("ArrowLeft")
    assert page.evaluate("window.igavoxViewer.state.frame") == 0
    np.testing.assert_array_equal(pixels(page), a)


def test_section_plane_by_its_controls(page, default):
    a = pixels(page)
    page.check("[data-k=p0on]")                  # plane 1 on: clip at x = centre
    drawn(page)
    b = pixels(page)
    assert page.evaluate("window.igavoxViewer.spec.planes[0].enabled")
    assert differs(a, b)
    page.fill("[data-k=p0d]", "0.5")             # move it (the slider)
    page.dispatch_event("[data-k=p0d]", "input")
    c = pixels(page)
    assert differs(b, c)
    page.uncheck("[data-k=p0on]")
    np.testing.assert_array_equal(pixels(page), a)


def test_colormap_field_and_camera_change_the_picture(page, default):
    a = pixels(page)
    page.select_option("[data-k=colormap]", "magma")
    page.wait_for_function("window.igavoxViewer.spec.colormap === 'magma'")
    b = pixels(page)
    assert differs(a, b)
    page.select_option("[data-k=field]", "pressure")
    page.wait_for_function("window.igavoxViewer.spec.field === 'pressure'")
    c = pixels(page)
    assert differs(b, c)
    box = page.locator("canvas.igv-view").bounding_box()
    x, y = box["x"] + W / 2, box["y"] + H / 2
    before = page.evaluate("window.igavoxViewer.spec.camera.position")
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 60, y + 20, steps=3)
    page.mouse.up()
    d = pixels(page)
    assert page.evaluate("window.igavoxViewer.spec.camera.position") != before
    assert differs(c, d)
    page.mouse.wheel(0, -200)                     # zoom in
    assert differs(d, pixels(page))


def test_playback_advances_frames(page, default):
    page.evaluate("window.igavoxViewer.setFrame(0)")
    page.click("[data-k=play]")
    seen = set()
    for _ in range(100):
        seen.add(page.evaluate("window.igavoxViewer.state.frame"))
        if len(seen) >= 3:
            break
        page.wait_for_timeout(200)
    page.click("[data-k=play]")                   # pause
    assert len(seen) >= 3, seen
    assert not page.evaluate("window.igavoxViewer.state.playing")
    f = page.evaluate("window.igavoxViewer.state.frame")
    page.wait_for_timeout(500)
    assert page.evaluate("window.igavoxViewer.state.frame") == f


def _project(spec: ViewSpec, p):
    """Pixel (column, row) of world point p (perspective), from docs/view.md rule 2."""
    c = spec.camera
    eye = np.asarray(c.position)
    f = np.asarray(c.focal_point) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, c.up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    v = np.asarray(p) - eye
    t = np.tan(np.radians(c.fov) / 2)
    sx, sy = (v @ r) / (v @ f) / (t * W / H), (v @ u) / (v @ f) / t
    return int(round((sx + 1) / 2 * W - 0.5)), int(round((1 - sy) / 2 * H - 0.5))


def test_label_view_shows_each_patch_colour_where_it_is(page, store):
    from cmap import Colormap
    glasbey = Colormap("glasbey").lut(256)[:, :3]
    spec = resolved(store, {"mode": "labels", "camera": CAMERA, "labels": {"opacity": 0.8}})
    set_spec(page, spec.to_dict())
    img = pixels(page)
    for patch, centre in ((0, (-2.0, -1.5, 0.0)), (1, (3.0, 0.0, 0.0))):
        i, j = _project(spec, centre)
        got = img[j - 1:j + 2, i - 1:i + 2].reshape(-1, 3).mean(0) / 255
        np.testing.assert_allclose(got, glasbey[patch], atol=0.04, err_msg=f"patch {patch}")
    # hiding patch 0 leaves the background where it was, patch 1 untouched
    page.fill("[data-k=hidden]", "0")
    page.dispatch_event("[data-k=hidden]", "change")
    page.wait_for_function("window.igavoxViewer.spec.labels.hidden.length === 1")
    img2 = pixels(page)
    i, j = _project(spec, (-2.0, -1.5, 0.0))
    assert img2[j, i].max() <= 3
    i, j = _project(spec, (3.0, 0.0, 0.0))
    np.testing.assert_allclose(img2[j, i] / 255, glasbey[1], atol=0.04)


@pytest.mark.parametrize("name, d", [
    ("field with planes", {"frame": 1, "colormap": "plasma", "step": 0.5,
                           "planes": [{"normal": "-x", "point": [1.0, 0, 0], "mode": "clip"},
                                      {"normal": "y", "point": [0, 0.5, 0], "mode": "slice",
                                       "opacity": 0.8}]}),
    ("labels", {"mode": "labels", "labels": {"opacity": 0.3, "highlight": [1]},
                "camera": CAMERA}),
    ("orthographic", {"camera": {"projection": "orthographic"}, "colormap": "magma",
                      "frame": 2, "opacity": "tent", "background": [0.1, 0.1, 0.2]}),
    ("shading, hidden patch", {"field": "pressure", "shading": {"enabled": True},
                               "labels": {"hidden": [1]}, "density": 0.6}),
    ("shaded labels", {"mode": "labels", "shading": {"enabled": True},
                       "labels": {"opacity": 0.2}}),
])
def test_viewer_matches_the_offline_renderer(page, store, name, d):
    spec = resolved(store, d)
    set_spec(page, spec.to_dict())
    got, ref = pixels(page), reference(store, spec)
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert (np.abs(ref.astype(int) - np.round(np.asarray(spec.background) * 255)).max(-1)
            > 10).mean() > 0.02, "the reference is not empty"
    assert diff.mean() <= 2.0, (name, diff.mean())
    assert (diff.max(-1) <= 8).mean() >= 0.99, (name, (diff.max(-1) <= 8).mean())


def test_16_bit_frames_match_the_offline_renderer(page, store):
    spec = resolved(store, {"frame": 3, "colormap": "turbo", "step": 0.7,
                            "planes": [{"normal": "z", "point": [0, 0, -0.3], "mode": "slice"}]})
    page.select_option("[data-k=bits]", "16")
    try:
        set_spec(page, spec.to_dict())
        got = pixels(page)
    finally:
        page.select_option("[data-k=bits]", "8")
    diff = np.abs(got.astype(int) - reference(store, spec, bits=16).astype(int))
    assert diff.mean() <= 2.0 and (diff.max(-1) <= 8).mean() >= 0.99, diff.mean()


def test_png_screenshot_and_save_view(page, store, default):
    with page.expect_download() as dl:
        page.click("[data-k=shot]")
    from PIL import Image
    png = np.asarray(Image.open(dl.value.path()).convert("RGB"))
    np.testing.assert_array_equal(png, pixels(page))
    assert dl.value.suggested_filename.endswith(".png")
    with page.expect_download() as dl:
        page.click("[data-k=save]")
    with open(dl.value.path(), encoding="utf-8") as fh:
        saved = ViewSpec.from_json(fh.read())          # what igavox render --view reads
    live = ViewSpec.from_dict(page.evaluate("window.igavoxViewer.spec"))
    assert saved.camera == live.camera and saved.field == live.field
    assert saved.size == (W, H)
    np.testing.assert_allclose(reference(store, saved), reference(store, live), atol=0)


def test_widget_bundle_runs_the_viewer_over_widget_messages(browser, store):
    """The anywidget ES module (the viewer's own code, bundled) with a stand-in model
    whose messages go to the real Python handler of the widget."""
    pytest.importorskip("anywidget")
    import igavox.viewer.widget as wmod
    w = wmod.view(store, width=W, height=H)
    ctx = browser.new_context()
    pg = ctx.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))

    def handle(content):
        reply, buffers = w.handle(content)
        return {"reply": reply, "buffer": base64.b64encode(buffers[0]).decode()
                if buffers else None}
    pg.expose_function("pyHandle", handle)
    pg.set_content("<div id='w'></div>")
    pg.evaluate("""async ([esm, spec, options]) => {
      const url = URL.createObjectURL(new Blob([esm], {type: "text/javascript"}));
      const mod = await import(url);
      const traits = {spec_json: spec, options}, handlers = {};
      window.setCount = 0;
      const model = {
        get: (k) => traits[k],
        set: (k, v) => { traits[k] = v; window.setCount++; window.lastSpec = v; },
        save_changes: () => {},
        on: (ev, f) => { handlers[ev] = f; },
        send: async (msg) => {
          const r = await window.pyHandle(msg);
          const bufs = r.buffer ? [Uint8Array.from(atob(r.buffer), (c) => c.charCodeAt(0))] : [];
          setTimeout(() => handlers["msg:custom"](r.reply, bufs), 0);
        },
      };
      const el = document.getElementById("w");
      await mod.default.render({model, el});
      window.igavoxViewer = el.igavoxViewer;
    }""", [w._esm, w.spec_json, w.options])
    drawn(pg)
    img = pixels(pg)
    assert (img.max(-1) > 10).mean() > 0.02
    pg.evaluate("window.igavoxViewer.edit(s => { s.colormap = 'turbo'; })")
    pg.wait_for_function("window.lastSpec && window.lastSpec.colormap === 'turbo'")
    w.spec_json = pg.evaluate("window.lastSpec")     # what the comm would sync
    assert w.spec.colormap == "turbo"
    assert not errors, errors
    ctx.close()
