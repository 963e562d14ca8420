// Jupyter entry (anywidget): the same viewer, its data through widget messages.
// Python bundles this module with the others into one ES module (widget.py).
import { widgetApi } from "./api.js";
import { startViewer } from "./viewer.js";

export default {
  async render({ model, el }) {
    const api = widgetApi(model);
    const viewer = await startViewer(el, api, { ...(model.get("options") || {}), spec: model.get("spec_json") });
    let timer = null;
    viewer.onChange((s) => {       // the live spec, at most ten times a second
      clearTimeout(timer);
      timer = setTimeout(() => { model.set("spec_json", s); model.save_changes(); }, 100);
    });
    model.on("change:spec_json", () => {
      const s = model.get("spec_json");
      if (JSON.stringify(s) !== JSON.stringify(viewer.spec)) viewer.setSpec(s);
    });
    el.igavoxViewer = viewer;
    return () => viewer.destroy();
  },
};
