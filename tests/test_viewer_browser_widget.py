"""The Jupyter widget's ES module in headless Chromium, over a stand-in anywidget model whose
messages Python's ViewerWidget answers: a ``.spec`` set while the viewer starts is applied."""

from __future__ import annotations

import base64

import pytest

pytest.importorskip("anywidget")
pytest.importorskip("playwright.sync_api", reason="playwright is not installed (the 'test' extra)")

from test_viewer_browser import ARGS, CHROMIUM  # noqa: E402

from _viewer_store import make_store  # noqa: E402
from igavox.viewer import widget as wmod  # noqa: E402
from playwright import sync_api  # noqa: E402

# the stand-in for anywidget's model: traits, change events and custom messages
MODEL = """
(spec) => {
  const handlers = {}, values = { spec_json: spec, options: { width: 128, height: 96 } };
  const fire = (ev, ...a) => (handlers[ev] || []).forEach((f) => f(...a));
  const model = {
    get: (k) => values[k],
    set: (k, v) => { values[k] = v; },
    save_changes: () => {},
    on: (ev, f) => { (handlers[ev] = handlers[ev] || []).push(f); },
    off: (ev, f) => { handlers[ev] = (handlers[ev] || []).filter((g) => g !== f); },
    send: async (msg) => {
      const r = await window.pyHandle(msg);
      const bufs = r.b64.map((s) => Uint8Array.from(atob(s), (c) => c.charCodeAt(0)));
      fire("msg:custom", r.reply, bufs);
    },
  };
  window.fakeModel = { model, values, fire };
}
"""


def test_spec_set_while_starting_is_applied(tmp_path):
    store = make_store(tmp_path / "s.zarr")
    w = wmod.view(store, width=128, height=96)
    esm = w._esm.replace("export default {", "window.igavoxWidget = {", 1)

    def handle(msg):
        reply, bufs = w.handle(msg)
        return {"reply": reply, "b64": [base64.b64encode(b).decode() for b in bufs]}

    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = b.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.expose_function("pyHandle", handle)
            page.set_content("<div id='el'></div>")
            page.add_script_tag(content=esm, type="module")
            page.wait_for_function("window.igavoxWidget")
            page.evaluate(MODEL, w.spec_json)
            # render, and set the trait before its first await is over (Python's .spec =)
            later = dict(w.spec_json, colormap="magma", frame=2)
            page.evaluate("""(later) => {
                const { model, values, fire } = window.fakeModel;
                const el = document.getElementById("el");
                window.rendered = window.igavoxWidget.render({ model, el });
                values.spec_json = later; fire("change:spec_json");
            }""", later)
            page.wait_for_function("document.getElementById('el').igavoxViewer", timeout=60000)
            spec = page.evaluate("document.getElementById('el').igavoxViewer.spec")
            assert spec["colormap"] == "magma" and spec["frame"] == 2
            assert not errors, errors
        finally:
            b.close()
