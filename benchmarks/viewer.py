"""Benchmark: the viewer's server and its WebGL2 ray caster in headless Chromium.

Prints one JSON document:

* ``server``: per payload kind (field 8 bit, field 16 bit, labels, occupancy)
  the seconds to read, quantize and gzip one frame (cold cache, median over
  the frames), the bytes sent (gzip) and raw, and bytes per voxel; and the
  seconds for the three payloads of one frame that the first picture needs;
* ``first_frame``: seconds from opening the page to the first picture on
  screen (the preview: a quarter of the resolution, twice the step) and to the
  full picture, as the page measures them (``performance.now()``, from the
  navigation) and as the test harness does (wall, from ``page.goto``), with the
  page's marks (metadata, view, WebGL context, tables) and the first loads'
  times; each of ``--first-runs`` fresh browsers, the server started
  ``--server-lead`` seconds before (it prepares the first frame meanwhile;
  ``--cold`` turns that off); and, interleaved with those loads in the same
  fresh-browser conditions, the browser's own floor: a page that only creates a
  WebGL2 context and draws one triangle (``browser_floor_s``), so that the
  viewer's share of the first picture (``preview_over_floor_s``) is known;
* ``probe``: milliseconds per answer of ``/api/pick`` (the hover: the first drawn sample
  along the ray through the picture's centre, and its record; the first one reads
  the frame), ``/api/probe`` (one frame) and ``/api/probe/series`` (every frame;
  ``follow=1`` too where the server can follow), over HTTP, median of
  ``--probe-repeats``; with ``--model`` the exact values and point inversion;
* ``viewer``: milliseconds per drawn frame (median of redraws, the GPU
  waited for) at each canvas size, and playback frames per second once cached
  (full resolution: refinement off);
* ``interaction`` (``--interaction``): with progressive refinement on, pictures
  per wall second while the camera is dragged (an orbit step every 16 ms, as
  pointer events come) and while playing at the spec's fps (frames cached), the
  scales drawn, the frames advanced per second and the waits; at each of
  ``--interaction-sizes`` (default 256x192 and 1020x790, the page's size in a
  1280x800 window); with ``--trace`` a traced drag's time per picture, split
  between the GPU process (the WebGL draw, the compositor's frame) and the
  page's thread, and the page's floor (frames per second when a frame only
  clears the canvas): see ``viewer_trace.py``;
* ``histogram``: ``GET /api/histogram`` latency, cold (the frame read) and
  cached, of one frame and over all frames, and ``GET /api/slice`` of one plane.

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


def probe_figures(path: str, repeats: int, model_path: str | None) -> dict:
    import http.client

    import numpy as np

    from igavox.view.defaults import camera_basis
    from igavox.view.spec import Camera
    from igavox.viewer.server import ViewerServer
    model = None
    if model_path:
        from igavox.cli._common import load_model
        model = load_model(model_path, argparse.Namespace(reader_options=[], field_files=[],
                                                          format=None))
    out = {"exact": model is not None, "repeats": repeats}
    with ViewerServer(path, model=model, warm=False) as srv:
        def ask(method, url, body=None):
            c = http.client.HTTPConnection(srv.host, srv.port, timeout=600)
            t = time.perf_counter()
            c.request(method, url, body=None if body is None else json.dumps(body))
            r = c.getresponse()
            data = r.read()
            dt = (time.perf_counter() - t) * 1e3
            c.close()
            if r.status != 200:
                raise SystemExit(f"{url}: {r.status} {data[:200]!r}")
            return dt, json.loads(data)
        _, view = ask("GET", "/api/view?width=256&height=192")
        cam = Camera.from_dict(view["camera"])
        body = {"view": view, "t": view["frame"], "origin": list(cam.position),
                "direction": [float(v) for v in camera_basis(cam)[0]]}
        cold, hit = ask("POST", "/api/pick", body)
        if hit["point"] is None:
            raise SystemExit("the ray through the picture's centre hits nothing")
        out["pick_cold_ms"] = cold
        out["pick_ms"] = statistics.median(ask("POST", "/api/pick", body)[0]
                                           for _ in range(repeats))
        p = hit["point"]
        q = f"x={p[0]!r}&y={p[1]!r}&z={p[2]!r}"
        out["point"] = p
        out["probe_ms"] = statistics.median(ask("GET", f"/api/probe?t={view['frame']}&{q}")[0]
                                            for _ in range(repeats))
        runs = [ask("GET", f"/api/probe/series?{q}") for _ in range(repeats)]
        out["series_ms"] = statistics.median(r[0] for r in runs)
        out["series_frames"] = len(runs[0][1]["records"])
        try:
            out["series_follow_ms"] = statistics.median(
                ask("GET", f"/api/probe/series?{q}&follow=1")[0] for _ in range(repeats))
        except SystemExit as exc:     # neither a model nor stored xi: no following
            out["series_follow_ms"] = None
            out["series_follow_refused"] = str(exc)[:200]
    return out


#: the browser's own floor: a page that only creates a WebGL2 context and draws one
#: triangle (a trivial shader), read back; no server, no data
_FLOOR_PAGE = """<!doctype html><html><body><canvas id="c" width="%d" height="%d"></canvas><script>
const m = { start: performance.now() };
const gl = document.getElementById("c").getContext("webgl2");
m.context = performance.now();
const prog = gl.createProgram();
for (const [type, src] of [[gl.VERTEX_SHADER, `#version 300 es
void main() { vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0); }`], [gl.FRAGMENT_SHADER, `#version 300 es
precision highp float; out vec4 o; void main() { o = vec4(gl_FragCoord.xy / 256.0, 0.5, 1.0); }`]]) {
  const sh = gl.createShader(type); gl.shaderSource(sh, src); gl.compileShader(sh);
  gl.attachShader(prog, sh);
}
gl.linkProgram(prog); gl.useProgram(prog); gl.drawArrays(gl.TRIANGLES, 0, 3);
gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
m.drawn = performance.now();
window.floorMarks = m;
</script></body></html>"""


def _floor(p, size) -> dict:
    """Marks (ms since the navigation) of the floor page in a fresh browser."""
    b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    page = b.new_page(viewport={"width": size[0] + 300, "height": size[1] + 40})
    page.route("http://floor.invalid/", lambda r: r.fulfill(
        body=_FLOOR_PAGE % size, content_type="text/html"))
    page.goto("http://floor.invalid/")
    page.wait_for_function("window.floorMarks", timeout=300000)
    m = page.evaluate("window.floorMarks")
    b.close()
    return {k: round(v) for k, v in m.items()}


def first_frames(path: str, size, runs: int, lead: float, warm: bool) -> dict:
    """The first picture of ``runs`` page loads, each in a fresh browser (its GPU side
    starts with the page, as for a user opening the printed URL in a new browser)."""
    from playwright.sync_api import sync_playwright
    from igavox.viewer.server import ViewerServer
    w, h = size
    loads, floors = [], []
    with sync_playwright() as p:
        for _ in range(runs):
            with ViewerServer(path, **({} if warm else {"warm": False})) as srv:
                time.sleep(lead)
                b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                page = b.new_page(viewport={"width": w + 300, "height": h + 40})
                t = time.perf_counter()
                page.goto(f"{srv.url}?width={w}&height={h}")
                page.wait_for_function("window.igavoxError || (window.igavoxViewer && "
                                       "window.igavoxViewer.state.firstPreviewMs !== null)",
                                       timeout=300000)
                err = page.evaluate("window.igavoxError || null")
                if err:
                    raise SystemExit(f"viewer failed: {err}")
                wall_preview = time.perf_counter() - t
                page.evaluate("window.igavoxViewer.whenDrawn()")
                wall = time.perf_counter() - t
                st = page.evaluate("""() => { const v = window.igavoxViewer;
                    return { marks: v.state.marks || {},
                             loads: (v.cache.stats.timeline || []).slice(0, 4) }; }""")
                m = {k: round(v) for k, v in st["marks"].items()}
                # (no marks: a viewer before them; its in-page times started later)
                loads.append({"preview_s": m.get("preview", wall_preview * 1000) / 1000,
                              "full_s": m.get("full", wall * 1000) / 1000,
                              "preview_s_wall": wall_preview, "full_s_wall": wall, "marks_ms": m,
                              "loads_ms": [{k: (round(v) if k != "key" else v)
                                            for k, v in e.items()} for e in st["loads"]]})
                b.close()
            # the browser floor in the same conditions, interleaved with the viewer's loads
            floors.append(_floor(p, size))
    pv = [x["preview_s"] for x in loads]
    fl = [f["drawn"] / 1000 for f in floors]
    return {"size": [w, h], "runs": loads, "preview_s_median": statistics.median(pv),
            "preview_s_max": max(pv),
            "full_s_median": statistics.median(x["full_s"] for x in loads),
            "browser_floor_s_median": statistics.median(fl), "browser_floor_s_max": max(fl),
            "browser_floor_runs_ms": floors,
            "preview_over_floor_s_median": round(statistics.median(
                x["preview_s"] - f for x, f in zip(loads, fl)), 3),
            "server_lead_s": lead, "server_warm": warm,
            "note": "in-page times from the navigation (performance.now), a fresh browser each"}


def browser_figures(path: str, sizes, redraws: int) -> dict:
    from playwright.sync_api import sync_playwright
    from igavox.viewer.server import ViewerServer
    out = {"sizes": {}}
    with ViewerServer(path) as srv, sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        out["chromium"] = b.version
        for k, (w, h) in enumerate(sizes):
            page = b.new_page(viewport={"width": w + 300, "height": h + 40})
            page.goto(f"{srv.url}?width={w}&height={h}")
            page.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=300000)
            err = page.evaluate("window.igavoxError || null")
            if err:
                raise SystemExit(f"viewer failed: {err}")
            page.evaluate("window.igavoxViewer.whenDrawn()")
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
                if (v.setRefine) v.setRefine(false);     // full pictures: the ray caster's rate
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


def interaction_figures(path: str, sizes, seconds: float, trace: bool = False) -> dict:
    """Refinement on: pictures per second while dragging and while playing (see doc);
    trace: then a traced drag's time per picture (viewer_trace.py)."""
    from playwright.sync_api import sync_playwright
    from igavox.viewer.server import ViewerServer
    out = {}
    with ViewerServer(path) as srv, sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        for w, h in sizes:
            page = b.new_page(viewport={"width": w + 500, "height": h + 40})
            page.goto(f"{srv.url}?width={w}&height={h}")
            page.wait_for_function("window.igavoxViewer || window.igavoxError", timeout=600000)
            page.evaluate("window.igavoxViewer.whenDrawn()")
            r = page.evaluate("""async (secs) => { const v = window.igavoxViewer;
                const run = async (ms, during) => {
                  const c0 = v.state.drawCount, t0 = performance.now(), scales = {};
                  let last = c0;
                  await new Promise((res) => { const id = setInterval(() => { during();
                    if (v.state.drawCount !== last) { last = v.state.drawCount;
                      scales[v.state.drawnScale] = (scales[v.state.drawnScale] || 0) + 1; }
                    if (performance.now() - t0 > ms) { clearInterval(id); res(); } }, 16); });
                  const dt = performance.now() - t0;
                  return { pictures_per_s: 1000 * (v.state.drawCount - c0) / dt, scales, readout_fps: v.state.fps }; };
                const drag = await run(secs * 1000, () => v.edit((s) => {
                  const c = s.camera, a = 0.02, d = c.position.map((x, j) => x - c.focal_point[j]);
                  const x = d[0] * Math.cos(a) - d[1] * Math.sin(a), y = d[0] * Math.sin(a) + d[1] * Math.cos(a);
                  c.position = [c.focal_point[0] + x, c.focal_point[1] + y, c.position[2]]; }, { tables: false }));
                await v.whenDrawn();
                const list = []; for (let i = 0; i < v.meta.n_frames; i++) if (v.meta.done[i]) list.push(i);
                for (const f of list) { v.setFrame(f); await v.whenDrawn(); }
                v.setFrame(list[0]); await v.whenDrawn();
                const f0 = v.state.stalls; let moves = 0, lf = v.state.frame;
                v.play();
                const play = await run(secs * 1000, () => { if (v.state.frame !== lf) { lf = v.state.frame; moves++; } });
                v.pause();
                play.frames_advanced_per_s = 1000 * moves / (secs * 1000); play.waits = v.state.stalls - f0;
                play.spec_fps = v.spec.fps;
                await v.whenDrawn();
                return { drag, play, full_ms_estimate: v.state.refineEstimateMs }; }""", seconds)
            if trace:
                from viewer_trace import traced_drag
                r["trace"] = traced_drag(b, page, seconds)
            out[f"{w}x{h}"] = r
            page.close()
        b.close()
    return out


def histogram_figures(path: str) -> dict:
    import urllib.request
    from igavox.viewer.server import ViewerServer
    out = {}
    with ViewerServer(path, warm=False) as srv:
        meta = json.loads(urllib.request.urlopen(srv.url + "api/meta").read())
        field = meta["fields"][0]["name"]
        g = meta["grid"]
        c = ",".join(str(o + n * g["spacing"] / 2) for o, n in zip(g["origin"], g["shape"]))

        def timed(q):
            t = time.perf_counter()
            urllib.request.urlopen(srv.url + q).read()
            return time.perf_counter() - t
        out["frame_cold_s"] = timed(f"api/histogram?field={field}&t=0")
        out["frame_cached_s"] = statistics.median(timed(f"api/histogram?field={field}&t=0")
                                                  for _ in range(10))
        out["all_frames_cold_s"] = timed(f"api/histogram?field={field}")
        out["all_frames_cached_s"] = statistics.median(timed(f"api/histogram?field={field}")
                                                       for _ in range(10))
        out["frames"] = sum(meta["done"])
        out["slice_200x150_s"] = statistics.median(
            timed(f"api/slice?field={field}&t=0&origin={c}&normal=0.3,0.2,1&size=200,150")
            for _ in range(5))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", default="/tmp/heart256.zarr")
    ap.add_argument("--sizes", default="256x192,800x600")
    ap.add_argument("--redraws", type=int, default=5)
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--first-runs", type=int, default=5, help="page loads timed for the first "
                    "picture (a fresh browser and server each)")
    ap.add_argument("--server-lead", type=float, default=2.0,
                    help="seconds between starting the server and opening the page")
    ap.add_argument("--cold", action="store_true",
                    help="the server does not prepare the first frame when it starts")
    ap.add_argument("--first-only", action="store_true", help="only the first-picture figures")
    ap.add_argument("--probe-only", action="store_true", help="only the probe figures")
    ap.add_argument("--probe-repeats", type=int, default=5)
    ap.add_argument("--model", default=None, help="the store's model (file or demo:NAME): "
                    "exact probes")
    ap.add_argument("--interaction", action="store_true",
                    help="only the refinement figures (dragging, playing) and the histogram's")
    ap.add_argument("--interaction-sizes", default="256x192,1020x790")
    ap.add_argument("--interaction-seconds", type=float, default=6.0)
    ap.add_argument("--trace", action="store_true", help="with --interaction: a traced drag "
                    "too, its time per picture (GPU process, page thread) and the page's floor")
    a = ap.parse_args(argv)
    if not os.path.isdir(a.store):
        raise SystemExit(f"{a.store}: no store; build it with: igavox voxelize demo:heart -r 256 "
                         f"--frames 0:2 -o {a.store}")
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    import numba
    res = {"machine": {"cpu": platform.processor() or platform.machine(),
                       "cores": os.cpu_count(), "python": sys.version.split()[0],
                       "numba": numba.__version__, "webgl": "SwiftShader (CPU) in headless Chromium",
                       "load_average_before": list(os.getloadavg())}}
    if a.interaction:
        res["histogram"] = histogram_figures(a.store)
        isz = [tuple(int(v) for v in s.split("x")) for s in a.interaction_sizes.split(",")]
        res["interaction"] = interaction_figures(a.store, isz, a.interaction_seconds,
                                                 a.trace)
        res["machine"]["load_average_after"] = list(os.getloadavg())
        print(json.dumps(res, indent=1))
        return 0
    if not a.first_only and not a.probe_only:
        res["server"] = server_figures(a.store)
    if not a.first_only:
        res["probe"] = probe_figures(a.store, a.probe_repeats, a.model)
    if not a.no_browser and not a.probe_only:
        res["first_frame"] = first_frames(a.store, sizes[0], a.first_runs, a.server_lead,
                                          not a.cold)
        if not a.first_only:
            res["browser"] = browser_figures(a.store, sizes, a.redraws)
    res["machine"]["load_average_after"] = list(os.getloadavg())
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
