"""Where a picture's time goes while the camera is dragged: a Chromium performance
trace of the viewer's page, summed per picture (``benchmarks/viewer.py --interaction
--trace``).

The figures, per picture drawn during the traced drag (milliseconds):

* ``gpu_webgl_ms``: the GPU process executing the page's WebGL work, which the
  viewer's one-pixel ``readPixels`` after each draw waits for (the ray casting;
  also any volume uploads queued before it);
* ``gpu_composite_ms``: the GPU process executing the compositor's frame (the
  whole page drawn and, in headless Chromium, read back: ``SwapBuffers``);
* ``gpu_other_ms``: the rest of the GPU process' main thread (2D canvases'
  raster, shared images, command decoding);
* ``main_wait_ms``: the page's thread blocked on the GPU process (``readPixels``,
  a 2D canvas' rate limiter, a canvas resize); ``main_script_ms``,
  ``main_style_layout_ms``, ``main_paint_ms``: its own work;
* ``canvas2d_frames_per_picture``: 2D canvases finalized per picture (each one
  is rastered in the GPU process and composited again).

And ``floor_frames_per_s``: the frames per second of the same page at rest when
each animation frame only clears the viewer's canvas (no ray casting at all): the
browser's own floor for a page of that size, composite included.
"""

from __future__ import annotations

import collections
import json

#: trace categories: the renderer's timeline, the GPU process and the compositor
CATEGORIES = ["devtools.timeline", "disabled-by-default-devtools.timeline", "v8.execute",
              "blink", "cc", "gpu", "viz", "gpu.angle", "toplevel"]

#: an orbit step every 16 ms for secs seconds (as pointer events come)
DRAG = """async (secs) => { const v = window.igavoxViewer; const c0 = v.state.drawCount, t0 = performance.now();
  await new Promise((res) => { const id = setInterval(() => { v.edit((s) => {
      const c = s.camera, a = 0.02, d = c.position.map((x, j) => x - c.focal_point[j]);
      const x = d[0] * Math.cos(a) - d[1] * Math.sin(a), y = d[0] * Math.sin(a) + d[1] * Math.cos(a);
      c.position = [c.focal_point[0] + x, c.focal_point[1] + y, c.position[2]]; }, { tables: false });
    if (performance.now() - t0 > secs * 1000) { clearInterval(id); res(); } }, 16); });
  return { pictures: v.state.drawCount - c0, ms: performance.now() - t0, scale: v.state.drawnScale }; }"""

#: animation frames that only clear the canvas (at the reduced size the drag left)
FLOOR = """async (secs) => { const gl = window.igavoxViewer.gl; let n = 0; const t0 = performance.now();
  await new Promise((res) => { const f = () => { gl.clearColor(Math.random(), 0.5, 0.5, 1);
    gl.clear(gl.COLOR_BUFFER_BIT); gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4)); n++;
    if (performance.now() - t0 < secs * 1000) requestAnimationFrame(f); else res(); };
    requestAnimationFrame(f); });
  return 1000 * n / (performance.now() - t0); }"""

_WAITS = ("CommandBufferProxyImpl::WaitForGetOffset", "CommandBufferProxyImpl::WaitForToken")
_STYLE = ("UpdateLayoutTree", "Layout", "LocalFrameView::performLayout", "Document::UpdateStyleAndLayout")
_PAINT = ("Paint", "PrePaint", "Layerize", "PaintArtifactCompositor::Update")


def _threads(events):
    names = {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "thread_name":
            names[(e["pid"], e["tid"])] = e["args"]["name"]
    by = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            by[(e["pid"], e["tid"])].append(e)
    return names, by


def _self_times(events):
    """Self time (us) per event name, and the chain of names enclosing each event."""
    events = sorted(events, key=lambda e: (e["ts"], -e["dur"]))
    own, stack, chains = collections.Counter(), [], []
    for e in events:
        while stack and stack[-1]["ts"] + stack[-1]["dur"] <= e["ts"]:
            stack.pop()
        if stack:
            own[stack[-1]["name"]] -= e["dur"]
        own[e["name"]] += e["dur"]
        chains.append((e, [s["name"] for s in stack]))
        stack.append(e)
    return own, chains


def breakdown(raw: bytes, pictures: int) -> dict:
    """The trace's time per picture (see the module's doc)."""
    names, by = _threads(json.loads(raw)["traceEvents"])
    pictures = max(1, pictures)
    out = {}
    gpu = [k for k, n in names.items() if n == "CrGpuMain" and k in by]
    if gpu:
        own, chains = _self_times(by[gpu[0]])
        webgl = composite = 0.0
        for e, chain in chains:
            if e["name"] != "ContextVk::finishImpl":
                continue
            if any("SwapBuffers" in c for c in chain):
                composite += e["dur"]
            elif any("PutChanged" in c for c in chain):
                webgl += e["dur"]
        busy = sum(e["dur"] for e, chain in chains if not chain)
        out["gpu_webgl_ms"] = webgl / 1e3 / pictures
        out["gpu_composite_ms"] = composite / 1e3 / pictures
        out["gpu_other_ms"] = max(0.0, busy - webgl - composite) / 1e3 / pictures
    main = [k for k, n in names.items() if n == "CrRendererMain" and k in by]
    if main:
        evs = max((by[k] for k in main), key=len)       # the page's (not an idle one)
        own, chains = _self_times(evs)
        out["main_wait_ms"] = sum(own[n] for n in _WAITS) / 1e3 / pictures
        out["main_script_ms"] = (own["FunctionCall"] + own["v8.callFunction"] + own["EvaluateScript"]
                                 + own["V8.Execute"]) / 1e3 / pictures
        out["main_style_layout_ms"] = sum(own[n] for n in _STYLE) / 1e3 / pictures
        out["main_paint_ms"] = sum(own[n] for n in _PAINT) / 1e3 / pictures
        out["canvas2d_frames_per_picture"] = sum(
            1 for e in evs if e["name"] == "CanvasRenderingContext2D::FinalizeFrame") / pictures
    return {k: round(v, 1) for k, v in out.items()}


def traced_drag(browser, page, seconds: float) -> dict:
    """A traced drag of ``seconds`` on the viewer's page, then the floor (module doc)."""
    page.evaluate(DRAG, 1.0)             # the reduced scale settled, not the first one
    browser.start_tracing(page=page, categories=CATEGORIES)
    r = page.evaluate(DRAG, seconds)
    raw = browser.stop_tracing()
    res = {"pictures_per_s": 1000 * r["pictures"] / r["ms"], "scale": r["scale"],
           **breakdown(raw, r["pictures"])}
    # at rest (the full picture drawn: the viewer draws nothing more), the canvas
    # cleared in each frame; it holds no picture after this, the last thing done here
    page.evaluate("window.igavoxViewer.whenDrawn()")
    res["floor_frames_per_s"] = page.evaluate(FLOOR, min(3.0, seconds))
    return res
