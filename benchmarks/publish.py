"""Benchmark: ``igavox publish`` and the published viewer in headless Chromium.

Prints one JSON document, per store:

* ``publish``: seconds to publish the store (``bits``, ``levels``), per frame, and
  the site's bytes: per frame of each field level, of the labels and occupancy,
  and the manifest, histograms and the viewer's modules;
* ``viewer`` (the site served by ``python -m http.server`` on 127.0.0.1, the page
  in a fresh headless Chromium, SwiftShader's WebGL2): milliseconds from the
  navigation to the first picture (the preview) and to the full picture, as the
  page measures them, and wall seconds from ``page.goto``; the bytes fetched
  (every response's encoded body, the Resource Timing entries) that ended before
  the full picture, split into modules and data, and of the data those of the first
  view's frame and the frame-free answers (the rest: frames ahead, prefetched); then one pass of playback over
  every frame (at ``--speed`` times the spec's fps): wall seconds, frames drawn
  from a coarser level while their full one travelled, and the data bytes fetched
  per frame (all of them, over the frames; and those after the first picture,
  over the frames after the first: prefetching blurs the line between the two);
* ``server_viewer``: the same figures of ``igavox view``'s page over the store (its
  payloads gzip on the wire), for comparison.

    python benchmarks/publish.py --stores /tmp/h64.zarr,/tmp/h128.zarr
    # a site published before (igavox publish STORE -o SITE), its page only:
    python benchmarks/publish.py --stores STORE --site SITE --no-server --play-s 1800
    # the stores: igavox voxelize demo:heart -r 128 --frames 0:8 -o /tmp/h128.zarr
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]


def _size(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


def publish_figures(store: str, site: str, bits, levels: int) -> dict:
    from igavox.viewer.publish import publish
    t0 = time.perf_counter()
    out = publish(store, site, bits=bits, levels=levels)
    dt = time.perf_counter() - t0
    return site_figures(site, seconds=dt, files=out["files"], nbytes=out["bytes"])


def site_figures(site: str, *, seconds=None, files=None, nbytes=None) -> dict:
    """What a published site holds, per frame (``seconds``: the publish's, when timed)."""
    with open(os.path.join(site, "data", "manifest.json")) as fh:
        m = json.load(fh)
    n = m["meta"]["n_frames"]
    if files is None:
        files = sum(len(fs) for _, _, fs in os.walk(site))
        nbytes = _size(site)
    per = {}
    for k, f in enumerate(m["meta"]["fields"]):
        for b in m["bits"]:
            for level in range(m["levels"]):
                d = os.path.join(site, "data", "field", str(k), str(b), str(level))
                per[f"field {f['name']} {b} bit level {level}"] = _size(d) / n
    for kind in ("labels", "occupancy"):
        per[kind] = _size(os.path.join(site, "data", kind)) / n
    if m.get("bricks"):
        per["bricks"] = _size(os.path.join(site, "data", "brick")) / n
    return {"frames": n, "grid": m["meta"]["array_shape"], "seconds": seconds,
            "seconds_per_frame": None if seconds is None else seconds / n, "files": files,
            "bytes": nbytes, "bytes_per_frame": per,
            "manifest_bytes": os.path.getsize(os.path.join(site, "data", "manifest.json")),
            "histograms_bytes": os.path.getsize(os.path.join(site, "data", "histograms.json")),
            "modules_bytes": _size(os.path.join(site, "static"))
            + os.path.getsize(os.path.join(site, "index.html"))}


_RESOURCES = """() => performance.getEntriesByType("resource").map((e) => ({
    name: e.name, end: e.responseEnd, bytes: e.encodedBodySize}))"""


def viewer_figures(site: str, size, speed: float, play_s: float = 120) -> dict:
    """The published page, from ``python -m http.server`` over the site."""
    host = subprocess.Popen([sys.executable, "-u", "-m", "http.server", "0", "--bind",
                             "127.0.0.1"], cwd=site, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        port = int(host.stdout.readline().split(" port ")[1].split()[0])
        return _page_figures(f"http://127.0.0.1:{port}/", size, speed, play_s=play_s)
    finally:
        host.terminate()
        host.wait(10)


def server_figures(store: str, size, speed: float, play_s: float = 120) -> dict:
    """The same figures of ``igavox view``'s page (gzip on the wire), for comparison."""
    from igavox.viewer.server import ViewerServer
    srv = ViewerServer(store).start()
    try:
        time.sleep(2.0)          # as a user would: the server warms the first frame meanwhile
        return _page_figures(srv.url, size, speed, data="/api/", play_s=play_s)
    finally:
        srv.stop()


def _frame_of(url: str):
    """The frame a data request is of (a site's ``.../N.gz``, the server's ``t=N``), or None."""
    m = re.search(r"/(\d+)\.gz(\?|$)", url) or re.search(r"[?&]t=(\d+)", url)
    return int(m.group(1)) if m else None


def _page_figures(base: str, size, speed: float, data: str = "/data/",
                  play_s: float = 120) -> dict:
    from playwright.sync_api import sync_playwright
    url = f"{base}?width={size[0]}&height={size[1]}"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = b.new_page(viewport={"width": size[0] + 400, "height": size[1] + 300})
        # Resource Timing keeps 250 entries by default: a long pass over bricked frames
        # fetches thousands of files, and the bytes must count them all
        pg.add_init_script("performance.setResourceTimingBufferSize(1000000)")
        t0 = time.perf_counter()
        pg.goto(url)
        pg.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=300000)
        err = pg.evaluate("window.igavoxError || null")
        if err:
            raise RuntimeError(err)
        pg.evaluate("window.igavoxViewer.whenDrawn()")
        wall = time.perf_counter() - t0
        st = pg.evaluate("({p: window.igavoxViewer.state.firstPreviewMs, "
                         "f: window.igavoxViewer.state.firstFrameMs, "
                         "full: window.igavoxViewer.state.marks.full, "
                         "n: window.igavoxViewer.meta.n_frames, "
                         "frame: window.igavoxViewer.state.frame})")
        res = pg.evaluate(_RESOURCES)
        first = [r for r in res if r["end"] <= st["full"]]
        first_data = sum(r["bytes"] for r in first if data in r["name"])
        first_mod = sum(r["bytes"] for r in first if data not in r["name"])
        # of those, the first view's frame's volumes and the frame-free answers (the
        # rest: the frames ahead, prefetched meanwhile)
        own = sum(r["bytes"] for r in first if data in r["name"]
                  and _frame_of(r["name"]) in (None, st["frame"]))
        # one pass over every frame
        pg.evaluate("window.igavoxViewer.setSpeed(%r)" % speed)
        t1 = time.perf_counter()
        pg.click("[data-k=play]")
        shown, coarse = {st["frame"]}, set()
        while len(shown) < st["n"] and time.perf_counter() - t1 < play_s:
            f, div = pg.evaluate("[window.igavoxViewer.state.drawn, "
                                 "window.igavoxViewer.state.drawnDiv]")
            shown.add(f)
            if div > 1:
                coarse.add(f)
            pg.wait_for_timeout(20)
        played = time.perf_counter() - t1
        waits = pg.evaluate("window.igavoxViewer.state.stalls")
        pg.click("[data-k=play]")
        res2 = pg.evaluate(_RESOURCES)
        data2 = sum(r["bytes"] for r in res2 if data in r["name"])
        b.close()
    n = st["n"]
    return {"size": list(size), "first_preview_ms": st["p"], "first_picture_ms": st["f"],
            "first_picture_wall_s": wall, "first_picture_bytes": {
                "modules": first_mod, "data": first_data, "data_of_its_frame": own},
            "playback": {"frames": n, "frames_shown": len(shown), "wall_s": played,
                         "speed": speed, "frames_drawn_coarse": len(coarse),
                         "waits": waits,
                         "data_bytes_after_first_picture_per_frame":
                             (data2 - first_data) / max(n - 1, 1),
                         "data_bytes_per_frame": data2 / n}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stores", default="/tmp/h64.zarr,/tmp/h128.zarr")
    ap.add_argument("--size", default="256x192")
    ap.add_argument("--bits", default="8")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--site", help="measure this published site (of --stores' one store) "
                    "instead of publishing one")
    ap.add_argument("--no-server", action="store_true", help="leave out igavox view's page")
    ap.add_argument("--play-s", type=float, default=120,
                    help="the longest pass of playback measured, seconds")
    a = ap.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _machine import machine_info
    size = tuple(int(x) for x in a.size.split("x"))
    out = {"machine": machine_info(), "stores": {}}
    for store in a.stores.split(","):
        tmp = tempfile.mkdtemp(prefix="igavox-publish-bench-")
        try:
            if a.site:
                site = a.site
                r = {"publish": site_figures(site)}
            else:
                site = os.path.join(tmp, "site")
                r = {"publish": publish_figures(store, site, tuple(
                    int(b) for b in a.bits.split(",")), a.levels)}
            if not a.no_browser and os.path.exists(CHROMIUM):
                r["viewer"] = viewer_figures(site, size, a.speed, a.play_s)
                if not a.no_server:
                    r["server_viewer"] = server_figures(store, size, a.speed, a.play_s)
            out["stores"][store] = r
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
