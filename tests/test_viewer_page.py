"""The viewer page's tools in headless Chromium: the isosurface view against the offline
renderer, the transfer-function editor, the linked slice views, the address's view
state, the help overlay.

The isosurface picture is compared with igavox.render's of the same spec and the same
quantized field (tests/test_viewer_browser.py does so for the volume views); slices
with the store's own values at the plane; the editor's edits with the spec they make.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(the 'test' extra)")
if not os.path.exists("/usr/bin/chromium"):
    pytest.skip("/usr/bin/chromium is absent; browser tests need it", allow_module_level=True)

from _viewer_store import make_store  # noqa: E402
from test_viewer_browser import (ARGS, CHROMIUM, H, W, drawn, open_viewer, pixels,  # noqa: E402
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
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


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
    st = vs.field_stats[spec.field]
    field = dequantize(quantize(fr["fields"][spec.field], st["min"], st["max"], bits=8),
                       st["min"], st["max"], bits=8)
    return to_rgb8(raycast(spec, vs.spec.grid, field=field, labels=fr["labels"], size=(W, H)),
                   spec.background)


def shot(page, name):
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
])
def test_iso_and_threshold_match_the_offline_renderer(page, store, name, d):
    spec = resolved(store, d)
    set_spec(page, spec.to_dict())
    got, ref = pixels(page), reference(store, spec)
    bg = np.round(np.asarray(spec.background) * 255)
    assert (np.abs(ref.astype(int) - bg).max(-1) > 10).mean() > 0.02, "the reference is empty"
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert diff.mean() <= 2.0, (name, diff.mean())
    assert (diff.max(-1) <= 8).mean() >= 0.98, (name, (diff.max(-1) <= 8).mean())
