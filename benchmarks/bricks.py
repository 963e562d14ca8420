"""Benchmark: the viewer's brick path against whole frames (docs/viewer.md, Bricks and
the page table), in headless Chromium on SwiftShader, over `igavox view`'s server.

Per mode (``bricks``: ``?bricks=1``; ``whole``: ``?bricks=0``) one fresh page of the
store's first view, and prints one JSON document with:

* ``preview_s``, ``first_full_s``: the page's times (from the navigation) of the
  quarter-resolution preview and of the first full-resolution picture (on the
  brick path drawn from the coarse level, its bricks still to come);
  ``refined_s``: the wall time from ``page.goto`` until the picture is final (every
  visible brick in; whole frames: the level-0 frame drawn);
* ``first_picture_bytes``: the bytes the page received (as sent: gzip) until then,
  by kind (``frame``, ``brick``, ``labels``, ``occupancy``; the prefetch of the
  frames ahead included), and the bricks asked for;
* ``per_played_frame_bytes``: after playing once through the other frames, the
  bytes received for each of them (prefetched or played) per frame, and the
  playback's seconds and waits;
* ``gpu``: the viewer's GPU bytes (``viewer.usage()``).

    python benchmarks/bricks.py --store /tmp/bricks/h256.zarr --size 640x480
    # the store: igavox voxelize demo:heart -r 256 --frames 0:4 -o /tmp/bricks/h256.zarr
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from urllib.parse import parse_qs, urlparse

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]


def _kind(url: str):
    u = urlparse(url)
    q = parse_qs(u.query)
    name = u.path.rsplit("/", 1)[-1]
    if name not in ("frame", "brick", "labels", "occupancy"):
        return None, None
    return name, int(q.get("t", ["-1"])[0])


def run_mode(browser, server, mode: str, size, timeout_s: float, query: str = "") -> dict:
    W, H = size
    ctx = browser.new_context(viewport={"width": W + 300, "height": H + 200})
    pg = ctx.new_page()
    got = []        # (wall s, kind, frame, bytes)
    t0 = time.monotonic()

    def finished(req):
        kind, frame = _kind(req.url)
        if kind:
            try:
                n = req.sizes()["responseBodySize"]
            except Exception:
                n = 0
            got.append((time.monotonic() - t0, kind, frame, n))
    pg.on("requestfinished", finished)
    pg.goto(server.url + f"?width={W}&height={H}&bricks={1 if mode == 'bricks' else 0}{query}")
    pg.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=timeout_s * 1000)
    # polled: when a full-resolution picture of each field grid (drawnDiv) came first
    by_div = {}
    while True:
        s = pg.evaluate("""() => { const v = window.igavoxViewer, s = v.state; return [s.drawCount,
            s.dirty, s.coarse, s.drawnScale, s.drawnDiv]; }""")
        if s[0] >= 1 and s[3] == 1:
            by_div.setdefault(str(s[4]), round(time.monotonic() - t0, 2))
        if s[0] >= 1 and not s[1] and not s[2] and s[3] == 1:
            break
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError(f"{mode}: no final picture in {timeout_s} s")
        time.sleep(0.25)
    refined = time.monotonic() - t0
    st = pg.evaluate("""() => { const v = window.igavoxViewer, s = v.state; return {
        preview: s.firstPreviewMs, full: s.firstFrameMs, marks: s.marks, plan: s.bricks,
        missing: s.bricksMissing, usage: v.usage(), nframes: v.meta.n_frames,
        stats: v.bricks ? v.bricks.pool.stats : null }; }""")
    # the first full-resolution picture: the first drawCount >= 1 (the page's own
    # firstFrameMs marks the final one only)
    first = {}
    for _, kind, _, n in got:
        first[kind] = first.get(kind, 0) + n
    n_first = len(got)
    times = [g[0] for g in got if g[1] == "brick"]
    bricks_asked = len(times)
    draws = pg.evaluate("() => window.igavoxViewer.state.drawCount")
    # playing once through the other frames, looping (the refiner off: full pictures)
    start = pg.evaluate("""() => { const v = window.igavoxViewer; window.seen = new Set();
        v.onChange((s) => window.seen.add(s.frame)); v.setRefine(false);
        v.edit((s) => { s.loop = true; }, { tables: false }); v.play(); return v.state.frame; }""")
    tp = time.monotonic()
    nf = st["nframes"]
    pg.wait_for_function(f"() => [...window.seen].filter((f) => f !== {start}).length >= {nf - 1}",
                         timeout=timeout_s * 1000, polling=50)
    played_s = time.monotonic() - tp
    pg.evaluate("() => window.igavoxViewer.pause()")
    play = pg.evaluate("() => ({ stalls: window.igavoxViewer.state.stalls })")
    per = {}            # every byte of the other frames, prefetched or played
    for _, kind, frame, n in got:
        if frame != start:
            per[kind] = per.get(kind, 0) + n
    ctx.close()
    return {
        "mode": mode, "query": query, "size": [W, H], "plan": st["plan"],
        "preview_s": round(st["preview"] / 1e3, 2) if st["preview"] else None,
        "refined_s": round(refined, 2),
        "full_resolution_by_grid_s": by_div,
        "final_picture_page_s": round(st["full"] / 1e3, 2) if st["full"] else None,
        "first_picture_bytes": {k: v for k, v in sorted(first.items())},
        "first_picture_total_MB": round(sum(first.values()) / 1e6, 2),
        "bricks_asked": bricks_asked,
        "bricks_first_last_s": [round(min(times), 2), round(max(times), 2)] if times else None,
        "draws_until_final": draws,
        "per_played_frame_bytes": {k: round(v / max(nf - 1, 1)) for k, v in sorted(per.items())},
        "per_played_frame_MB": round(sum(per.values()) / max(nf - 1, 1) / 1e6, 2),
        "playback": {"frames": nf - 1, "seconds": round(played_s, 2), "stalls": play["stalls"]},
        "gpu_MB": round(st["usage"]["bytes"] / 1e6, 1),
        "brick_stats": st["stats"],
        "marks_s": {k: round((v - st["marks"]["start"]) / 1e3, 2) for k, v in st["marks"].items()
                    if isinstance(v, (int, float))},
        "volumes_s": [(round(t, 2), k, f) for t, k, f, _ in got[:8]],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", default="/tmp/bricks/h256.zarr")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--modes", default="bricks,whole")
    ap.add_argument("--timeout", type=float, default=600)
    ap.add_argument("--query", default="", help="more of the page's options, e.g. '&brick=64'")
    a = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from igavox.viewer.server import ViewerServer
    size = tuple(int(x) for x in a.size.split("x"))
    out = {"store": a.store, "results": []}
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        for mode in a.modes.split(","):
            with ViewerServer(a.store, warm=False) as srv:     # a cold server each
                out["results"].append(run_mode(b, srv, mode, size, a.timeout, a.query))
        b.close()
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
