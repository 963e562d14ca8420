// The viewer's page elements: the canvas, the overlay and colour bar over it, and
// the side panel of controls, each found by its key (its data-k attribute). The
// menus list what the server says the view spec offers (meta.presets and
// meta.choices, from igavox.viewer.views.controls): no list the Python side owns
// is copied here, so the menus cannot drift from it.

const CSS = `
.igv { display: flex; align-items: flex-start; font: 12px sans-serif; color: #ddd; background: #222; outline: none; }
.igv-main { position: relative; }
.igv canvas.igv-view { display: block; cursor: grab; }
.igv-side { width: 250px; padding: 6px; overflow-y: auto; max-height: 100vh; box-sizing: border-box; }
.igv-side fieldset { border: 1px solid #444; margin: 0 0 6px; padding: 4px 6px; }
.igv-side legend { color: #aaa; }
.igv-side label { display: flex; justify-content: space-between; align-items: center; gap: 4px; margin: 2px 0; }
.igv-side input[type=range] { width: 120px; }
.igv-side input[type=number] { width: 70px; }
.igv-side input[type=text] { width: 110px; }
.igv-over { position: absolute; left: 8px; top: 6px; pointer-events: none; text-shadow: 0 0 3px #000; }
.igv-cb { position: absolute; right: 10px; bottom: 10px; width: 160px; pointer-events: none; text-shadow: 0 0 3px #000; }
.igv-cb-bar { width: 100%; height: 10px; display: block; image-rendering: pixelated; }
.igv-cb-ticks { position: relative; height: 14px; }
.igv-cb-ticks span { position: absolute; transform: translateX(-50%); }
.igv-status { color: #f88; }
`;

// playback speeds offered (a factor on the spec's fps; the viewer's own, not saved)
const SPEEDS = ["0.25", "0.5", "1", "2", "4"];

// the entry of the "show" menu that switches to the label view (mode "labels")
export const LABELS = "labels (patches)";

function h(tag, attrs = {}, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v; else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  e.append(...kids);
  return e;
}
const row = (text, input) => h("label", {}, text, input);
const select = (name, opts) => h("select", { "data-k": name }, ...opts.map((o) => h("option", { value: o }, o)));

// The viewer's canvas, sized from the options or the room around el: made before the
// metadata arrives, so that WebGL starts while the first requests are in flight.
export function makeCanvas(el, opts) {
  // reserve: room kept beside the canvas for other columns (the page's section views)
  const W = opts.width || Math.max(320, (el.clientWidth || window.innerWidth) - 260 - (opts.reserve || 0));
  const H = opts.height || Math.max(240, Math.min(window.innerHeight || 600, 900) - 10);
  const canvas = h("canvas", { class: "igv-view", width: W, height: H });
  canvas.style.width = W + "px"; canvas.style.height = H + "px";
  return canvas;
}

// The panel around canvas inside el: {root, canvas, controls (by key), over, colorbar, status}.
export function buildPanel(el, meta, canvas) {
  const over = h("div", { class: "igv-over" });
  const colorbar = h("div", { class: "igv-cb" });
  const status = h("div", { class: "igv-status" });
  const q = {};
  const inp = (k, attrs) => (q[k] = h("input", { "data-k": k, ...attrs }));
  const sel = (k, o) => (q[k] = select(k, o));
  const btn = (k, text) => (q[k] = h("button", { "data-k": k }, text));
  const { presets, choices } = meta;
  const fieldNames = meta.fields.map((f) => f.name).concat([LABELS]);
  const planeSet = [0, 1, 2].map((i) => h("fieldset", {}, h("legend", {}, `plane ${i + 1}`),
    row("on", inp(`p${i}on`, { type: "checkbox" })),
    row("normal", sel(`p${i}n`, Object.keys(choices.normal))),
    row("mode", sel(`p${i}m`, choices.plane_mode)),
    row("position", inp(`p${i}d`, { type: "range", min: -1, max: 1, step: 0.001, value: 0 })),
    row("slice opacity", inp(`p${i}o`, { type: "range", min: 0, max: 1, step: 0.01, value: 1 }))));
  const side = h("div", { class: "igv-side" },
    h("fieldset", {}, h("legend", {}, "playback"),
      h("div", {}, btn("play", "play"), " ", btn("prev", "<"), btn("next", ">")),
      row("frame", inp("frame", { type: "range", min: 0, max: Math.max(0, meta.n_frames - 1), step: 1 })),
      row("speed", sel("speed", SPEEDS)),
      row("fps", inp("fps", { type: "number", min: 0.1, max: 120, step: 0.5 })),
      row("stride", inp("stride", { type: "number", min: 1, step: 1 })),
      row("loop", inp("loop", { type: "checkbox" })),
      row("bits", sel("bits", choices.bits.map(String)))),
    h("fieldset", {}, h("legend", {}, "volume"),
      row("show", sel("field", fieldNames)),
      row("colormap", sel("colormap", presets.colormaps)),
      row("range low", inp("lo", { type: "number", step: "any" })),
      row("range high", inp("hi", { type: "number", step: "any" })),
      h("div", {}, btn("rangeReset", "global range")),
      row("opacity", sel("opacity", presets.opacity)),
      row("density", inp("density", { type: "range", min: -3, max: 3, step: 0.01, value: 0 })),
      row("step (voxels)", inp("step", { type: "number", min: 0.05, max: 8, step: 0.05 })),
      row("shading", inp("shading", { type: "checkbox" })),
      row("volume", inp("volume", { type: "checkbox" })),
      row("background", inp("background", { type: "color" }))),
    h("fieldset", {}, h("legend", {}, "patches"),
      row("opacity", inp("labelOpacity", { type: "range", min: 0, max: 1, step: 0.01 })),
      row("hide", inp("hidden", { type: "text", placeholder: "0, 2-4" })),
      row("highlight", inp("highlight", { type: "text", placeholder: "1" }))),
    ...planeSet,
    h("fieldset", {}, h("legend", {}, "camera"),
      row("projection", sel("projection", choices.projection)),
      h("div", {}, btn("reset", "reset view"), " ", btn("shot", "PNG"), " ", btn("save", "save view"))),
    status);
  const root = h("div", { class: "igv", tabindex: 0 }, h("style", {}, CSS),
    h("div", { class: "igv-main" }, canvas, over, colorbar), side);
  el.appendChild(root);
  q.speed.value = "1";
  return { root, canvas, controls: q, over, colorbar, status };
}
