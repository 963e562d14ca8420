// Controls around the canvas: playback, view, planes, labels, readouts, mouse
// and keyboard. Every control edits the view spec through the viewer; sync()
// puts the spec back into the controls.

import { orbit, pan, zoom } from "./camera.js";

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

export function parseList(text) {     // "0, 2-4" -> [0, 2, 3, 4]
  const out = [];
  for (const part of text.split(",").map((s) => s.trim()).filter(Boolean)) {
    const m = part.match(/^(\d+)(?:-(\d+))?$/);
    if (!m) continue;
    const a = +m[1], b = m[2] === undefined ? a : +m[2];
    for (let i = a; i <= b && out.length < 100000; i++) out.push(i);
  }
  return out;
}

// The viewer's canvas, sized from the options or the room around el: made before the
// metadata arrives, so that WebGL starts while the first requests are in flight.
export function makeCanvas(el, opts) {
  const W = opts.width || Math.max(320, (el.clientWidth || window.innerWidth) - 260);
  const H = opts.height || Math.max(240, Math.min(window.innerHeight || 600, 900) - 10);
  const canvas = h("canvas", { class: "igv-view", width: W, height: H });
  canvas.style.width = W + "px"; canvas.style.height = H + "px";
  return canvas;
}

export function buildUI(el, meta, opts, canvas) {
  const over = h("div", { class: "igv-over" });
  const colorbar = h("div", { class: "igv-cb" });
  const status = h("div", { class: "igv-status" });
  const q = {};      // controls by key
  const inp = (k, attrs) => (q[k] = h("input", { "data-k": k, ...attrs }));
  const sel = (k, o) => (q[k] = select(k, o));
  const btn = (k, text) => (q[k] = h("button", { "data-k": k }, text));
  const fieldNames = meta.fields.map((f) => f.name).concat(["labels (patches)"]);
  const planeSet = [0, 1, 2].map((i) => h("fieldset", {}, h("legend", {}, `plane ${i + 1}`),
    row("on", inp(`p${i}on`, { type: "checkbox" })),
    row("normal", sel(`p${i}n`, ["x", "y", "z", "-x", "-y", "-z"])),
    row("mode", sel(`p${i}m`, ["clip", "slice"])),
    row("position", inp(`p${i}d`, { type: "range", min: -1, max: 1, step: 0.001, value: 0 })),
    row("slice opacity", inp(`p${i}o`, { type: "range", min: 0, max: 1, step: 0.01, value: 1 }))));
  const side = h("div", { class: "igv-side" },
    h("fieldset", {}, h("legend", {}, "playback"),
      h("div", {}, btn("play", "play"), " ", btn("prev", "<"), btn("next", ">")),
      row("frame", inp("frame", { type: "range", min: 0, max: Math.max(0, meta.n_frames - 1), step: 1 })),
      row("speed", sel("speed", ["0.25", "0.5", "1", "2", "4"])),
      row("fps", inp("fps", { type: "number", min: 0.1, max: 120, step: 0.5 })),
      row("stride", inp("stride", { type: "number", min: 1, step: 1 })),
      row("loop", inp("loop", { type: "checkbox" })),
      row("bits", sel("bits", ["8", "16"]))),
    h("fieldset", {}, h("legend", {}, "volume"),
      row("show", sel("field", fieldNames)),
      row("colormap", sel("colormap", ["viridis", "magma", "inferno", "plasma", "cividis", "coolwarm", "turbo", "gray"])),
      row("range low", inp("lo", { type: "number", step: "any" })),
      row("range high", inp("hi", { type: "number", step: "any" })),
      h("div", {}, btn("rangeReset", "global range")),
      row("opacity", sel("opacity", ["ramp", "ramp_down", "flat", "tent", "valley"])),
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
      row("projection", sel("projection", ["perspective", "orthographic"])),
      h("div", {}, btn("reset", "reset view"), " ", btn("shot", "PNG"), " ", btn("save", "save view"))),
    status);
  const root = h("div", { class: "igv", tabindex: 0 }, h("style", {}, CSS),
    h("div", { class: "igv-main" }, canvas, over, colorbar), side);
  el.appendChild(root);
  q.speed.value = "1";
  let densityBase = null;    // the density slider scales the default density by 10^x
  let viewer = null;
  const off = [];

  function sync(spec, st, force) {
    q.play.textContent = st.playing ? "pause" : "play";
    q.frame.value = spec.frame;
    q.fps.value = spec.fps; q.stride.value = spec.frames.stride; q.loop.checked = spec.loop;
    q.bits.value = String(st.bits);
    q.field.value = spec.mode === "labels" ? "labels (patches)" : spec.field;
    if (typeof spec.colormap === "string") q.colormap.value = spec.colormap;
    if (spec.range) { q.lo.value = +spec.range[0].toPrecision(6); q.hi.value = +spec.range[1].toPrecision(6); }
    if (typeof spec.opacity === "string") q.opacity.value = spec.opacity;
    if (densityBase === null && spec.density) densityBase = spec.density;
    if (densityBase && spec.density) q.density.value = Math.log10(spec.density / densityBase);
    q.step.value = spec.step; q.shading.checked = spec.shading.enabled; q.volume.checked = spec.volume;
    q.background.value = "#" + spec.background.map((c) => Math.round(c * 255).toString(16).padStart(2, "0")).join("");
    q.labelOpacity.value = spec.labels.opacity;
    if (force || document.activeElement !== q.hidden) q.hidden.value = spec.labels.hidden.join(", ");
    if (force || document.activeElement !== q.highlight) q.highlight.value = spec.labels.highlight.join(", ");
    q.projection.value = spec.camera.projection;
    const g = meta.grid, hw = g.shape.map((n) => n * g.spacing / 2);
    const c = g.origin.map((o, i) => o + hw[i]);
    for (let i = 0; i < 3; i++) {
      const p = spec.planes[i];
      q[`p${i}on`].checked = !!(p && p.enabled);
      if (!p) continue;
      const ax = ["x", "y", "z", "-x", "-y", "-z"].find((a, j) => p.normal[j % 3] === (j < 3 ? 1 : -1) &&
        p.normal.filter((v) => v === 0).length === 2);
      if (ax) q[`p${i}n`].value = ax;
      q[`p${i}m`].value = p.mode; q[`p${i}o`].value = p.opacity;
      const ext = Math.abs(p.normal[0]) * hw[0] + Math.abs(p.normal[1]) * hw[1] + Math.abs(p.normal[2]) * hw[2];
      const d = p.point.reduce((s, v, j) => s + (v - c[j]) * p.normal[j], 0);
      q[`p${i}d`].value = ext > 0 ? d / ext : 0;
    }
  }

  function planeFrom(spec, i) {
    const g = meta.grid, hw = g.shape.map((n) => n * g.spacing / 2);
    const c = g.origin.map((o, j) => o + hw[j]);
    const axis = q[`p${i}n`].value, j = "xyz".indexOf(axis.slice(-1)), sgn = axis[0] === "-" ? -1 : 1;
    const n = [0, 0, 0]; n[j] = sgn;
    const point = c.slice(); point[j] = c[j] + sgn * (+q[`p${i}d`].value) * hw[j];
    return { enabled: q[`p${i}on`].checked, normal: n, point, mode: q[`p${i}m`].value, opacity: +q[`p${i}o`].value };
  }

  function readout(spec, st, cache) {
    const t = meta.times[st.frame];
    const u = cache.usage();
    over.textContent = `t = ${t === undefined ? "?" : +t.toPrecision(6)} ${meta.time_unit}   frame ${st.frame} / ${meta.n_frames - 1}` +
      `   ${st.fps.toFixed(1)} fps   ${u.textures} textures, ${(u.bytes / 1048576).toFixed(0)} MB` +
      (st.playing && st.stalls ? `   waits ${st.stalls}` : "");
    if (st.error) status.textContent = st.error;
  }

  function bind(v) {
    viewer = v;
    const on = (k, ev, f) => q[k].addEventListener(ev, f);
    on("play", "click", () => v.toggle());
    on("prev", "click", () => v.step(-1));
    on("next", "click", () => v.step(1));
    on("frame", "input", () => v.setFrame(+q.frame.value));
    on("speed", "change", () => v.setSpeed(+q.speed.value));
    on("fps", "change", () => v.edit((s) => { s.fps = Math.max(0.1, +q.fps.value || 10); }, { tables: false }));
    on("stride", "change", () => v.edit((s) => { s.frames.stride = Math.max(1, Math.round(+q.stride.value) || 1); }, { tables: false }));
    on("loop", "change", () => v.edit((s) => { s.loop = q.loop.checked; }, { tables: false }));
    on("bits", "change", () => v.setBits(+q.bits.value));
    on("field", "change", () => v.edit((s) => {
      if (q.field.value === "labels (patches)") { s.mode = "labels"; return; }
      s.mode = "field";
      if (s.field !== q.field.value) { s.field = q.field.value; s.range = null; }
    }));
    on("colormap", "change", () => v.edit((s) => { s.colormap = q.colormap.value; }));
    const setRange = () => v.edit((s) => { const a = +q.lo.value, b = +q.hi.value; if (b > a) s.range = [a, b]; });
    on("lo", "change", setRange); on("hi", "change", setRange);
    on("rangeReset", "click", () => v.edit((s) => { s.range = null; }));
    on("opacity", "change", () => v.edit((s) => { s.opacity = q.opacity.value; }));
    on("density", "input", () => v.edit((s) => { s.density = densityBase * Math.pow(10, +q.density.value); }));
    on("step", "change", () => v.edit((s) => { s.step = Math.min(64, Math.max(0.01, +q.step.value || 1)); }, { tables: false }));
    on("shading", "change", () => v.edit((s) => { s.shading.enabled = q.shading.checked; }, { tables: false }));
    on("volume", "change", () => v.edit((s) => { s.volume = q.volume.checked; }, { tables: false }));
    on("background", "input", () => v.edit((s) => {
      const x = q.background.value; s.background = [1, 3, 5].map((i) => parseInt(x.slice(i, i + 2), 16) / 255);
    }, { tables: false }));
    on("labelOpacity", "input", () => v.edit((s) => { s.labels.opacity = +q.labelOpacity.value; }));
    on("hidden", "change", () => v.edit((s) => { s.labels.hidden = parseList(q.hidden.value); }));
    on("highlight", "change", () => v.edit((s) => { s.labels.highlight = parseList(q.highlight.value); }));
    for (let i = 0; i < 3; i++) {
      for (const k of ["on", "n", "m", "d", "o"]) {
        on(`p${i}${k}`, k === "d" || k === "o" ? "input" : "change", () => v.edit((s) => {
          const planes = s.planes.slice();
          while (planes.length <= i) planes.push({ enabled: false, normal: [1, 0, 0], point: [0, 0, 0], mode: "clip", opacity: 1 });
          planes[i] = planeFrom(s, i);
          s.planes = planes;
        }, { tables: false }));
      }
    }
    on("projection", "change", () => v.edit((s) => { s.camera.projection = q.projection.value; }, { tables: false }));
    on("reset", "click", () => v.resetView());
    on("shot", "click", () => v.screenshot());
    on("save", "click", () => v.saveView().catch((e) => { status.textContent = e.message; }));

    // mouse: drag orbits, shift / right drag pans, wheel zooms, ctrl drag moves plane 1
    let drag = null;
    canvas.addEventListener("contextmenu", (e) => e.preventDefault());
    canvas.addEventListener("pointerdown", (e) => {
      drag = { x: e.clientX, y: e.clientY, mode: e.ctrlKey ? "plane" : (e.shiftKey || e.button === 2) ? "pan" : "orbit" };
      canvas.setPointerCapture(e.pointerId);
    });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = (e.clientX - drag.x) / canvas.height, dy = (e.clientY - drag.y) / canvas.height;
      drag.x = e.clientX; drag.y = e.clientY;
      if (drag.mode === "plane") {
        if (!v.spec.planes.length) return;
        q.p0d.value = Math.max(-1, Math.min(1, +q.p0d.value - 2 * dy));
        q.p0d.dispatchEvent(new Event("input"));
        return;
      }
      v.edit((s) => {
        s.camera = drag.mode === "pan" ? pan(s.camera, dx, -dy) : orbit(s.camera, dx * Math.PI, dy * Math.PI);
      }, { tables: false });
    });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      v.edit((s) => { s.camera = zoom(s.camera, Math.pow(1.1, -Math.sign(e.deltaY))); }, { tables: false });
    }, { passive: false });
    // keyboard: space plays, arrows step, Home / End, r resets the view
    const key = (e) => {
      if (e.target && ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName) && e.target.type !== "range") return;
      if (e.key === " ") v.toggle();
      else if (e.key === "ArrowRight") v.step(1);
      else if (e.key === "ArrowLeft") v.step(-1);
      else if (e.key === "Home") v.setFrame(0);
      else if (e.key === "End") v.setFrame(meta.n_frames - 1);
      else if (e.key === "r") v.resetView();
      else return;
      e.preventDefault();
    };
    const target = opts.keyboardTarget === "document" ? document : root;
    target.addEventListener("keydown", key);
    off.push(() => target.removeEventListener("keydown", key));
  }

  // the server's preset names (igavox.view.spec), so the menus follow the Python side
  function presets(p) {
    for (const [k, names] of [["colormap", p.colormaps], ["opacity", p.opacity]]) {
      const cur = q[k].value;
      q[k].replaceChildren(...names.map((o) => h("option", { value: o }, o)));
      q[k].value = cur;
    }
  }

  return {
    canvas, colorbar, sync, readout, bind, presets,
    status: (m) => { status.textContent = m; },
    destroy: () => { off.forEach((f) => f()); root.remove(); },
  };
}
