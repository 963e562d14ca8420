"""The WebGL2 viewer follows its store: a page open while the store is regridded
(``igavox voxelize --overwrite``) takes the new metadata and volumes together and
draws what the offline renderer draws of the new store (headless Chromium, as
tests/test_viewer_browser.py)."""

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

from test_viewer_follows_store import COARSE, SCALE, write_store  # noqa: E402
from igavox.store import VoxelStore  # noqa: E402
from igavox.view import ViewSpec, resolve  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402

W, H = 256, 192
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]


def pixels(page) -> np.ndarray:
    page.evaluate("window.igavoxViewer.whenDrawn()")
    b64 = page.evaluate("""() => { const p = window.igavoxViewer.pixels(); let s = "";
        for (let i = 0; i < p.length; i += 8192) s += String.fromCharCode(...p.subarray(i, i + 8192));
        return btoa(s); }""")
    return np.frombuffer(base64.b64decode(b64), np.uint8).reshape(H, W, 4)[..., :3].copy()


def reference(path, spec: ViewSpec) -> np.ndarray:
    """The offline renderer's picture from the store's 8-bit quantized field."""
    from igavox.render import raycast, to_rgb8
    from igavox.view.quantize import dequantize, quantize
    vs = VoxelStore.open(path)
    fr = vs.read_frame(spec.frame)
    st = vs.field_stats[spec.field]
    lo, hi = st["min"], st["max"]
    field = dequantize(quantize(fr["fields"][spec.field], lo, hi, bits=8), lo, hi, bits=8)
    return to_rgb8(raycast(spec, vs.spec.grid, field=field, labels=fr["labels"], size=(W, H)),
                   spec.background)


def test_an_open_page_follows_a_regridded_store(tmp_path):
    path = tmp_path / "s.zarr"
    write_store(path)
    with ViewerServer(path) as srv, sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 900, "height": 700})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(srv.url + f"?width={W}&height={H}")
            page.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=60000)
            assert page.evaluate("window.igavoxError || null") is None
            before = pixels(page)
            g0 = page.evaluate("window.igavoxViewer.meta.generation")
            write_store(path, COARSE, SCALE, overwrite=True)
            # the page asks for the metadata again every 2 s
            page.wait_for_function(f"window.igavoxViewer.meta.generation > {g0}",
                                   timeout=15000)
            assert page.evaluate("window.igavoxViewer.meta.array_shape") == [8, 10, 12]
            spec = resolve(ViewSpec(frame=1), VoxelStore.open(path), size=(W, H))
            page.evaluate("s => window.igavoxViewer.setSpec(s)", spec.to_dict())
            got = pixels(page)
            field = page.evaluate("""() => { const v = window.igavoxViewer;
                return v.cache.metaOf({ kind: "field", field: "temp", frame: 1, bits: 8 }); }""")
            assert field["shape"] == [10, 12, 14, 2] and field["range"] == list(spec.range)
            ref = reference(path, spec)
            diff = np.abs(got.astype(int) - ref.astype(int))
            assert (np.abs(ref.astype(int) - before.astype(int)).max(-1) > 10).mean() > 0.02
            assert diff.mean() <= 2.0, diff.mean()
            assert (diff.max(-1) <= 8).mean() >= 0.99
            assert not errors, errors
        finally:
            browser.close()
