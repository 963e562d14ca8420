"""Benchmark: the viewer's server and its WebGL2 ray caster in headless Chromium.

Prints one JSON document:

* ``server``: per payload kind (field 8 bit, field 16 bit, labels, occupancy)
  the seconds to read, quantize and gzip one frame (cold cache, median over
  the frames), the bytes sent (gzip) and raw, and bytes per voxel; and the
  seconds for the three payloads of one frame that the first picture needs;
* ``first_frame``: seconds from opening the page to the first drawn picture
  (page load, metadata, view, tables, the first frame's three volumes, one
  ray cast), as the browser measures it and as the test harness does;
* ``viewer``: milliseconds per drawn frame (median of redraws, the GPU
  waited for) at each canvas size, and playback frames per second once cached.

Chromium is Debian's, driven by Playwright; its WebGL2 is SwiftShader (the CPU),
so the viewer figures are those of a machine without a GPU.

    python benchmarks/viewer.py                          # /tmp/heart256.zarr
    python benchmarks/viewer.py --store heart.zarr --sizes 256x192,800x600
    # the store: igavox voxelize demo:heart -r 256 --frames 0:2 -o /tmp/heart256.zarr
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import zlib

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]


def server_figures(path: str) -> dict:
    from igavox.viewer.data import StoreSource
    src = StoreSource(path)
    meta = src.metadata()
    field = meta["fields"][0]["name"] if meta["fields"] else None
    frames = [i for i, d in enumerate(meta["done"]) if d]
    Z, Y, X = meta["array_shape"]
    kinds = {"labels": lambda s, i: s.labels_frame(i),
             "occupancy": lambda s, i: s.occupancy_frame(i)}
    if field:
        kinds = {"field_8bit": lambda s, i: s.field_frame(field, i, 8),
                 "field_16bit": lambda s, i: s.field_frame(field, i, 16), **kinds}
        src.field_frame(field, frames[0], 8)          # numba kernels loaded (not timed)
    out = {"store": path, "field": field, "array_shape": [Z, Y, X], "frames": len(frames)}
    if field:
        # what the first picture needs from the server: field (8 bit), labels, occupancy
        # of one frame, in one source (the labels are decoded once for all three)
        first = StoreSource(path)
        t = time.perf_counter()
        for i in frames[-1:]:
            for k in ("field_8bit", "labels", "occupancy"):
                zlib.compress(kinds[k](first, i)[0].tobytes(), 1, wbits=31)
        out["first_frame_payloads_s"] = time.perf_counter() - t
    for name, make in kinds.items():
        secs, gz, raw = [], [], []
        for i in frames:
            s = StoreSource(path)                  # cold: nothing decoded yet
            t = time.perf_counter()
            arr, _ = make(s, i)
            data = arr.tobytes()
            z = zlib.compress(data, 1, wbits=31)     # what the server sends
            secs.append(time.perf_counter() - t)
            gz.append(len(z))
            raw.append(len(data))
        out[name] = {"s_per_frame": statistics.median(secs), "bytes_gzip": int(statistics.median(gz)),
                     "bytes_raw": int(statistics.median(raw)),
                     "gzip_bytes_per_voxel": statistics.median(gz) / (X * Y * Z)}
    return out


def browser_figures(path: str, sizes, redraws: int) -> dict:
    from playwright.sync_api import sync_playwright
    from igavox.viewer.server import ViewerServer
    out = {"sizes": {}}
    with ViewerServer(path) as srv, sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        out["chromium"] = b.version
        for k, (w, h) in enumerate(sizes):
            page = b.new_page(viewport={"width": w + 300, "height": h + 40})
            t = time.perf_counter()
            page.goto(f"{srv.url}?width={w}&height={h}")
            page.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=300000)
            err = page.evaluate("window.igavoxError || null")
            if err:
                raise SystemExit(f"viewer failed: {err}")
            page.evaluate("window.igavoxViewer.whenDrawn()")
            wall = time.perf_counter() - t
            if k == 0:
                st = page.evaluate("({f: window.igavoxViewer.state.firstFrameMs, "
                                   "p: window.igavoxViewer.state.firstPreviewMs})")
                out["first_frame"] = {"size": [w, h], "s_wall": wall, "s_in_page": st["f"] / 1000,
                                      "preview_s_in_page": (None if st["p"] is None
                                                            else st["p"] / 1000),
                                      "note": "cold server cache, page load included"}
            ms = page.evaluate("""async (n) => { const v = window.igavoxViewer, out = [];
                for (let i = 0; i < n; i++) { v.redraw(); await v.whenDrawn();
                  out.push(v.state.drawMs[v.state.drawMs.length - 1]); }
                return out; }""", redraws)
            # playback once every frame is cached: frames shown per second
            fps = page.evaluate("""async () => { const v = window.igavoxViewer;
                const list = []; for (let i = 0; i < v.meta.n_frames; i++) if (v.meta.done[i]) list.push(i);
                for (const f of list) { v.setFrame(f); await v.whenDrawn(); }
                v.setFrame(list[0]); await v.whenDrawn();
                v.edit((s) => { s.fps = 1000; }, { tables: false });
                const c0 = v.state.drawCount, t0 = performance.now(); v.play();
                await new Promise((r) => setTimeout(r, 4000)); v.pause();
                return { fps: 1000 * (v.state.drawCount - c0) / (performance.now() - t0),
                         stalls: v.state.stalls }; }""")
            out["sizes"][f"{w}x{h}"] = {"ms_per_frame_median": statistics.median(ms),
                                         "ms_per_frame_min": min(ms), "redraws": len(ms),
                                         "playback_fps_cached": fps["fps"],
                                         "playback_waits": fps["stalls"]}
            page.close()
        b.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", default="/tmp/heart256.zarr")
    ap.add_argument("--sizes", default="256x192,800x600")
    ap.add_argument("--redraws", type=int, default=5)
    ap.add_argument("--no-browser", action="store_true")
    a = ap.parse_args(argv)
    if not os.path.isdir(a.store):
        raise SystemExit(f"{a.store}: no store; build it with: igavox voxelize demo:heart -r 256 "
                         f"--frames 0:2 -o {a.store}")
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    import numba
    res = {"machine": {"cpu": platform.processor() or platform.machine(),
                       "cores": os.cpu_count(), "python": sys.version.split()[0],
                       "numba": numba.__version__, "webgl": "SwiftShader (CPU) in headless Chromium"},
           "server": server_figures(a.store)}
    if not a.no_browser:
        res["browser"] = browser_figures(a.store, sizes, a.redraws)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
