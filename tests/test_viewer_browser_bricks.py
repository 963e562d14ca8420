"""The viewer's brick path in headless Chromium (SwiftShader's WebGL2): level-0 bricks
through the page table over the coarse whole-frame level (docs/viewer.md, Bricks and
the page table).

A 64^3 store with bricks of 16 forced (``?bricks=1&brick=16``): with every visible
brick in the atlas the picture must be the whole-frame level-0 picture; with no
room for bricks it must be the whole-frame path's own coarse fallback (level 1,
its level-0 frames refused by the test); zoomed in, only bricks on screen are
fetched and the refined picture still equals the whole-frame one; the atlas never
exceeds its budget.
"""

from __future__ import annotations

import base64
import json
import os
import re

import numpy as np
import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(the 'test' extra)")

CHROMIUM = "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is absent (apt-get install chromium); browser tests need it",
                allow_module_level=True)

from igavox.grid import VoxelGrid  # noqa: E402
from igavox.store import FieldSpec, StoreSpec, VoxelStore  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402

W, H = 256, 192
N = 64
B = 16
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]
GRID = VoxelGrid(origin=(0.0, 0.0, 0.0), spacing=1.0, shape=(N, N, N))


def make_store(path):
    """A ball of radius 26 voxels off the centre, field ``f`` varying fast (so that the
    coarse level differs from level 0), two frames."""
    spec = StoreSpec(grid=GRID, frame_indices=(0, 1), times=(0.0, 1.0),
                     fields=(FieldSpec(name="f", units="1", source_field="f"),),
                     parameters={"resolution": N}, input_checksum="sha256:test")
    store = VoxelStore.create_or_resume(path, spec)
    c = np.arange(N) + 0.5
    Z, Y, X = np.meshgrid(c, c, c, indexing="ij")
    for i in range(2):
        inside = (X - 30) ** 2 + (Y - 33) ** 2 + (Z - 31) ** 2 <= 26 ** 2
        labels = inside.astype(np.uint16)
        f = np.sin(X * 1.6 + i) * np.cos(Y / 3.0) + Z / 40.0
        store.write_frame(i, labels, {"f": np.where(inside, f, np.nan).astype(np.float32)})
    store.finalize()
    return str(path)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("bricks") / "b.zarr")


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


VIEW = {"camera": {"position": [110.0, -70.0, 90.0], "focal_point": [32.0, 32.0, 32.0],
                   "up": [0, 0, 1], "fov": 30, "projection": "perspective"}}
# a close view of one side: most of the ball off screen
ZOOM = {"camera": {"position": [32.0, -14.0, 32.0], "focal_point": [32.0, 32.0, 32.0],
                   "up": [0, 0, 1], "fov": 14, "projection": "perspective"}}


def open_viewer(browser, server, query, spec, *, block_level0=False, pattern="/api/brick?",
                block_bricks0=False):
    """The viewer's page with a view (``#view=``, the address's view), its /api/brick
    requests counted in ``page.bricks``; ``block_level0``: whole level-0 frames
    refused (the whole-frame path falls back on its coarser levels)."""
    ctx = browser.new_context(viewport={"width": 900, "height": 700})
    pg = ctx.new_page()
    pg.errors, pg.bricks = [], []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.on("request", lambda r: pg.bricks.append(r.url) if pattern in r.url else None)
    if block_level0:
        def refuse(route):
            if "level=" in route.request.url:
                route.continue_()
            else:
                route.abort()
        ctx.route(re.compile(r".*/api/frame\?.*"), refuse)
    if block_bricks0:          # level-0 bricks refused: the intermediate level stays
        ctx.route(re.compile(r".*/api/brick\?.*level=0.*"), lambda route: route.abort())
    from urllib.parse import quote
    pg.goto(server.url + f"?width={W}&height={H}&{query}#view=" + quote(json.dumps(spec)))
    pg.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=60000)
    assert pg.evaluate("window.igavoxError || null") is None
    return ctx, pg


def settled(pg, expr="!v.state.coarse", timeout=120000):
    """Wait for the picture to be drawn in full resolution of the current spec and
    ``expr`` (JS, ``v`` the viewer) to hold."""
    pg.wait_for_function(f"""() => {{ const v = window.igavoxViewer;
        return v.state.tfReady && !v.state.dirty && v.state.drawn === v.spec.frame
          && v.state.drawnScale === 1 && ({expr}); }}""", timeout=timeout, polling=100)


def pixels(pg) -> np.ndarray:
    b64 = pg.evaluate("""() => { const p = window.igavoxViewer.pixels(); let s = "";
        for (let i = 0; i < p.length; i += 8192) s += String.fromCharCode(...p.subarray(i, i + 8192));
        return btoa(s); }""")
    return np.frombuffer(base64.b64decode(b64), np.uint8).reshape(H, W, 4)[..., :3].astype(int)


def picture(browser, server, query, spec, expr="!v.state.coarse", **kw):
    ctx, pg = open_viewer(browser, server, query, spec, **kw)
    try:
        settled(pg, expr)
        img = pixels(pg)
        info = pg.evaluate("""() => { const v = window.igavoxViewer; return {
            usage: v.usage(), plan: v.state.bricks, missing: v.state.bricksMissing,
            div: v.state.drawnDiv, stats: v.bricks ? v.bricks.pool.stats : null }; }""")
        info["requests"] = list(pg.bricks)
        assert not pg.errors, pg.errors
        return img, info
    finally:
        ctx.close()


def lit(img):
    return (np.abs(img - img[0, 0]).max(-1) > 10).mean()


@pytest.fixture(scope="module")
def whole(browser, server):
    """The whole-frame level-0 pictures of both views (the brick path off)."""
    return {name: picture(browser, server, "bricks=0", spec)[0]
            for name, spec in (("view", VIEW), ("zoom", ZOOM))}


def test_all_visible_bricks_give_the_full_resolution_picture(browser, server, whole):
    img, info = picture(browser, server, f"bricks=1&brick={B}&brickmb=4", VIEW)
    assert info["plan"] == {"size": B, "level": 1, "counts": [4, 4, 4]}
    assert info["missing"] == 0 and info["div"] == 1
    assert 0.1 < lit(img) < 0.95
    d = np.abs(img - whole["view"]).max(-1)
    assert d.max() <= 12 and (d > 3).mean() < 0.002, (d.max(), (d > 3).mean())
    # every occupied brick is on screen, each asked for once; the empty ones never
    occupied = nearest_occupied(VIEW["camera"]["position"])
    assert 8 < len(occupied) < 64
    assert sorted(fetched(info)) == sorted(occupied)
    u = info["usage"]
    assert u["bricks"]["bytes"] <= 4 << 20 and u["bytes"] <= u["budget"]


_LEVEL1 = {}


def level1(browser, server):
    """The whole-frame path's picture from its level-1 fallback (level-0 frames refused)."""
    if "img" not in _LEVEL1:
        _LEVEL1["img"] = picture(browser, server, "bricks=0&fallback=1", VIEW,
                                 expr="v.state.drawnDiv === 2 && v.state.drawCount >= 1",
                                 block_level0=True)[0]
    return _LEVEL1["img"]


def test_missing_bricks_give_the_coarse_picture(browser, server, whole):
    """No room for a single brick (brickmb below one brick's bytes): the coarse level
    throughout, what the whole-frame path draws from its level 1 fallback."""
    img, info = picture(browser, server, f"bricks=1&brick={B}&brickmb=0.005", VIEW,
                        expr="v.state.drawCount >= 1")
    assert info["usage"]["bricks"]["slots"] == 0 and info["requests"] == []
    assert info["div"] == 2 and info["missing"] > 0
    d = np.abs(img - level1(browser, server)).max(-1)
    # (empty bricks are exactly empty on the brick path; the coarse texture's filter
    # reaches a voxel into them: the ball's rim may differ)
    assert (d > 12).mean() < 0.01, (d > 12).mean()
    coarse_vs_full = (np.abs(img - whole["view"]).max(-1) > 12).mean()
    assert coarse_vs_full > 0.05, coarse_vs_full


def test_zoomed_in_only_bricks_on_screen_are_fetched(browser, server, whole):
    img, info = picture(browser, server, f"bricks=1&brick={B}&brickmb=4", ZOOM)
    n = len(info["requests"])
    assert info["missing"] == 0 and 0 < n < 28, n
    d = np.abs(img - whole["zoom"]).max(-1)
    assert d.max() <= 12 and (d > 3).mean() < 0.002, (d.max(), (d > 3).mean())
    # every fetched brick's box meets the view's frustum (checked here in numpy)
    cam = ZOOM["camera"]
    eye, fp = np.array(cam["position"]), np.array(cam["focal_point"])
    fwd = (fp - eye) / np.linalg.norm(fp - eye)
    right = np.cross(fwd, cam["up"])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    th = np.tan(np.radians(cam["fov"]) / 2)
    for url in info["requests"]:
        z, y, x = map(int, re.search(r"b=(\d+)%2C(\d+)%2C(\d+)", url).groups())
        corners = np.array([[(x + i) * B, (y + j) * B, (z + k) * B]
                            for i in (0, 1) for j in (0, 1) for k in (0, 1)], float) - eye
        f, r, u = corners @ fwd, corners @ right, corners @ up
        slack = 2 * np.abs(f).max() * 0.02 + 1
        assert (r <= f * th * W / H + slack).any() and (r >= -f * th * W / H - slack).any()
        assert (u <= f * th + slack).any() and (u >= -f * th - slack).any()


def test_a_small_atlas_holds_the_nearest_bricks_within_its_budget(browser, server):
    """An atlas of 8 bricks: the 8 nearest visible ones are fetched, never more bricks
    than slots are resident, the bytes stay within the budget; the rest draws coarse."""
    per = (B + 2) ** 3 * 2
    mb = 8.5 * per / 1048576
    img, info = picture(browser, server, f"bricks=1&brick={B}&brickmb={mb}", VIEW,
                        expr="v.bricks.pool.pending === 0 && v.bricks.pool.stats.loads >= 8"
                        " && v.state.drawCount >= 2")
    u = info["usage"]["bricks"]
    assert u["slots"] == 8 and u["resident"] <= 8 and u["bytes"] == 8 * per
    assert u["bytes"] <= u["budget"] and info["usage"]["bytes"] <= info["usage"]["budget"]
    assert len(info["requests"]) == 8 and info["stats"]["errors"] == 0
    # the nearest 8 of the occupied bricks (their centres' distance from the eye)
    assert set(fetched(info)) == set(nearest_occupied(VIEW["camera"]["position"])[:8])
    assert info["missing"] > 0 and info["div"] == 2


def fetched(info):
    """The bricks (z, y, x) the page asked the server for."""
    return [tuple(map(int, re.search(r"b=(\d+)%2C(\d+)%2C(\d+)", r).groups()))
            for r in info["requests"]]


def nearest_occupied(eye, level=0):
    """The occupied bricks (z, y, x) of frame 0, nearest to ``eye`` first (level 1:
    bricks of B voxels of the grid coarser by 2)."""
    from igavox.viewer.bricks import occupied_bricks
    from igavox.viewer.payloads import occupancy
    c = np.arange(N) + 0.5
    Z, Y, X = np.meshgrid(c, c, c, indexing="ij")
    labels = ((X - 30) ** 2 + (Y - 33) ** 2 + (Z - 31) ** 2 <= 26 ** 2).astype(np.uint8)
    E = B << level
    n = -(-N // E)
    occ = occupied_bricks(occupancy(labels), E, (n, n, n))
    out = []
    for b in zip(*np.nonzero(occ)):
        mid = [(k * E + min((k + 1) * E, N)) / 2 for k in b]        # z, y, x
        out.append((np.linalg.norm(np.array(mid[::-1]) - eye), tuple(int(k) for k in b)))
    return [b for _, b in sorted(out)]


def test_a_published_site_draws_its_bricks(browser, store, tmp_path, whole):
    """The site's static brick files through the same path: the whole-frame picture."""
    from igavox.viewer.publish import publish
    from test_publish_browser import Host
    publish(store, tmp_path / "site", frames="0:1", levels=2, bricks=B)
    host = Host(tmp_path / "site")
    try:
        img, info = picture(browser, host, f"bricks=1&brickmb=4", VIEW,
                            pattern="/data/brick/")
    finally:
        host.stop()
    assert info["plan"] == {"size": B, "level": 1, "counts": [4, 4, 4]}
    assert info["missing"] == 0 and info["div"] == 1 and info["stats"]["errors"] == 0
    assert len(info["requests"]) == len(nearest_occupied(VIEW["camera"]["position"]))
    d = np.abs(img - whole["view"]).max(-1)
    assert d.max() <= 12 and (d > 3).mean() < 0.002, (d.max(), (d > 3).mean())


def test_playing_draws_coarse_and_a_new_view_evicts_the_old_bricks(browser, server, whole):
    """An atlas of 20 slots: the overview fetches its 20 nearest bricks; playing (the
    frames' bricks cannot all fit) asks for none and plays the coarse level; paused
    on the zoomed view, the old view's bricks make room (least recently used first)
    and the picture is the whole frame's."""
    per = (B + 2) ** 3 * 2
    mb = 20.5 * per / 1048576
    ctx, pg = open_viewer(browser, server, f"bricks=1&brick={B}&brickmb={mb}", VIEW)
    try:
        settled(pg, "v.bricks.pool.pending === 0 && v.bricks.pool.stats.loads >= 20 "
                    "&& v.state.drawCount >= 2")
        assert len(pg.bricks) == 20
        pg.evaluate("() => { const v = window.igavoxViewer; window.seen = [];"
                    " v.onChange((s) => window.seen.push([s.frame, v.state.drawnDiv]));"
                    " v.edit((s) => { s.loop = true; }, { tables: false }); v.play(); }")
        pg.wait_for_function("() => new Set(window.seen.map((x) => x[0])).size >= 2",
                             timeout=120000, polling=100)
        pg.evaluate("() => window.igavoxViewer.pause()")
        assert len(pg.bricks) == 20, "playing asks for no bricks that cannot all fit"
        pg.evaluate("() => window.igavoxViewer.setFrame(0)")
        pg.evaluate("s => window.igavoxViewer.edit((x) => { x.camera = s.camera; })", ZOOM)
        settled(pg)
        img = pixels(pg)
        st = pg.evaluate("""() => { const v = window.igavoxViewer; return {
            u: v.bricks.usage(), stats: v.bricks.pool.stats, missing: v.state.bricksMissing }; }""")
        assert not pg.errors, pg.errors
    finally:
        ctx.close()
    assert st["missing"] == 0 and st["u"]["resident"] <= 20 and st["u"]["slots"] == 20
    # the zoomed view's bricks not fetched before took the slots of the overview's
    zoom_new = len(pg.bricks) - 20
    assert 0 < zoom_new and st["stats"]["evictions"] == zoom_new
    d = np.abs(img - whole["zoom"]).max(-1)
    assert d.max() <= 12 and (d > 3).mean() < 0.002, (d.max(), (d > 3).mean())


def test_level1_bricks_stand_between_a_coarse_level_2_and_level_0(browser, server, whole):
    """Coarse level 2 (``?coarse=2``): the visible level-1 bricks are asked for first,
    then level 0's; all in, the picture is the whole level-0 one; with level-0 bricks
    refused, it is the whole-frame path's level-1 picture."""
    img, info = picture(browser, server, f"bricks=1&brick={B}&brickmb=4&coarse=2", VIEW)
    assert info["plan"]["level"] == 2 and info["missing"] == 0 and info["div"] == 1
    levels = [int(re.search(r"level=(\d)", u).group(1)) for u in info["requests"]]
    n1 = len(nearest_occupied(VIEW["camera"]["position"], level=1))
    assert levels[:n1] == [1] * n1 and levels[n1:] == [0] * (len(levels) - n1), levels
    assert len(levels) - n1 == len(nearest_occupied(VIEW["camera"]["position"]))
    d = np.abs(img - whole["view"]).max(-1)
    assert d.max() <= 12 and (d > 3).mean() < 0.002, (d.max(), (d > 3).mean())
    img1, info1 = picture(browser, server, f"bricks=1&brick={B}&brickmb=4&coarse=2", VIEW,
                          expr="v.bricks.pool.pending === 0 && v.state.drawnDiv === 2",
                          block_bricks0=True)
    assert info1["missing"] > 0 and info1["stats"]["loads"] == n1
    d = np.abs(img1 - level1(browser, server)).max(-1)
    assert (d > 4).mean() < 0.01, (d > 4).mean()
    # (and not the coarse level 2's picture, which no brick refines)
    img2, _ = picture(browser, server, f"bricks=1&brick={B}&brickmb=0.005&coarse=2", VIEW,
                      expr="v.state.drawCount >= 1")
    assert (np.abs(img1 - img2).max(-1) > 4).mean() > 0.03
