// Jupyter entry (anywidget): the same viewer, its data through widget messages.
// Python bundles this module with the others into one ES module (widget.py).
import { widgetApi } from "./api.js";
import { startViewer } from "./viewer.js";

const same = (a, b) => JSON.stringify(a) === JSON.stringify(b);

export default {
  async render({ model, el }) {
    const api = widgetApi(model);
    // a .spec set in Python while the viewer starts is kept and applied once it runs
    let viewer = null, pending = null;
    const onSpec = () => {
      const s = model.get("spec_json");
      if (!viewer) { pending = s; return; }
      if (!same(s, viewer.spec)) viewer.setSpec(s);
    };
    model.on("change:spec_json", onSpec);
    const first = model.get("spec_json");
    viewer = await startViewer(el, api, { ...(model.get("options") || {}), spec: first });
    if (pending && !same(pending, first)) viewer.setSpec(pending);
    let timer = null;
    viewer.onChange((s) => {       // the live spec, at most ten times a second
      clearTimeout(timer);
      timer = setTimeout(() => { model.set("spec_json", s); model.save_changes(); }, 100);
    });
    el.igavoxViewer = viewer;
    return () => { model.off("change:spec_json", onSpec); viewer.destroy(); };
  },
};
