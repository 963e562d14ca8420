// The panel's controls bound to the viewer: each control edits the view spec (or
// the playback) through the viewer, sync() puts the spec back into the controls,
// readout() writes the overlay; the keyboard and the mouse on the canvas
// (pointer.js) act through the same viewer calls. The fallbacks of empty or
// invalid entries and the step's bounds are the server's (meta.defaults,
// meta.choices).

import { LABELS } from "./panel.js";
import { bindPointer } from "./pointer.js";

function parseList(text) {     // "0, 2-4" -> [0, 2, 3, 4]
  const out = [];
  for (const part of text.split(",").map((s) => s.trim()).filter(Boolean)) {
    const m = part.match(/^(\d+)(?:-(\d+))?$/);
    if (!m) continue;
    const a = +m[1], b = m[2] === undefined ? a : +m[2];
    for (let i = a; i <= b && out.length < 100000; i++) out.push(i);
  }
  return out;
}

// the centre and the half widths of the grid's box
function box(grid) {
  const hw = grid.shape.map((n) => n * grid.spacing / 2);
  return { hw, c: grid.origin.map((o, j) => o + hw[j]) };
}

// plane i's controls <- its spec: the named axis of its normal, its position across the box
function showPlane(q, p, i, grid, normals) {
  q[`p${i}on`].checked = !!(p && p.enabled);
  if (!p) return;
  const ax = Object.keys(normals).find((a) => normals[a].every((v, j) => v === p.normal[j]));
  if (ax) q[`p${i}n`].value = ax;
  q[`p${i}m`].value = p.mode; q[`p${i}o`].value = p.opacity;
  const { hw, c } = box(grid);
  const ext = Math.abs(p.normal[0]) * hw[0] + Math.abs(p.normal[1]) * hw[1] + Math.abs(p.normal[2]) * hw[2];
  const d = p.point.reduce((s, v, j) => s + (v - c[j]) * p.normal[j], 0);
  q[`p${i}d`].value = ext > 0 ? d / ext : 0;
}

// plane i's spec <- its controls
function planeFrom(q, i, grid, normals) {
  const { hw, c } = box(grid);
  const n = normals[q[`p${i}n`].value].slice(), j = n.findIndex((v) => v !== 0);
  const point = c.slice(); point[j] = c[j] + n[j] * (+q[`p${i}d`].value) * hw[j];
  return { enabled: q[`p${i}on`].checked, normal: n, point, mode: q[`p${i}m`].value, opacity: +q[`p${i}o`].value };
}

// keyboard: space plays, arrows step, Home / End, r resets the view
function keyHandler(v, meta) {
  return (e) => {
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
}

// Every control's handler: what it changes in the spec or the playback.
// densityBase(): the density the slider's 0 stands for
function bindControls(q, v, meta, status, densityBase) {
  const dflt = meta.defaults.view, normals = meta.choices.normal, [stepLo, stepHi] = meta.choices.step;
  const on = (k, ev, f) => q[k].addEventListener(ev, f);
  const quick = { tables: false };      // no new tables: camera, planes, sampling, playback
  on("play", "click", () => v.toggle());
  on("prev", "click", () => v.step(-1));
  on("next", "click", () => v.step(1));
  on("frame", "input", () => v.setFrame(+q.frame.value));
  on("speed", "change", () => v.setSpeed(+q.speed.value));
  on("fps", "change", () => v.edit((s) => { s.fps = Math.max(0.1, +q.fps.value || dflt.fps); }, quick));
  on("stride", "change", () => v.edit((s) => {
    s.frames.stride = Math.max(1, Math.round(+q.stride.value) || dflt.frames.stride);
  }, quick));
  on("loop", "change", () => v.edit((s) => { s.loop = q.loop.checked; }, quick));
  on("bits", "change", () => v.setBits(+q.bits.value));
  on("field", "change", () => v.edit((s) => {
    if (q.field.value === LABELS) { s.mode = "labels"; return; }
    if (s.mode === "labels") s.mode = "field";     // the isosurface view stays one
    if (s.field !== q.field.value) { s.field = q.field.value; s.range = null; }
  }));
  on("colormap", "change", () => v.edit((s) => { s.colormap = q.colormap.value; }));
  const setRange = () => v.edit((s) => { const a = +q.lo.value, b = +q.hi.value; if (b > a) s.range = [a, b]; });
  on("lo", "change", setRange); on("hi", "change", setRange);
  on("rangeReset", "click", () => v.edit((s) => { s.range = null; }));
  on("opacity", "change", () => v.edit((s) => { s.opacity = q.opacity.value; }));
  on("density", "input", () => v.edit((s) => { s.density = densityBase() * Math.pow(10, +q.density.value); }));
  on("step", "change", () => v.edit((s) => {
    s.step = Math.min(stepHi, Math.max(stepLo, +q.step.value || dflt.step));
  }, quick));
  on("shading", "change", () => v.edit((s) => { s.shading.enabled = q.shading.checked; }, quick));
  on("volume", "change", () => v.edit((s) => { s.volume = q.volume.checked; }, quick));
  on("background", "input", () => v.edit((s) => {
    const x = q.background.value; s.background = [1, 3, 5].map((i) => parseInt(x.slice(i, i + 2), 16) / 255);
  }, quick));
  on("labelOpacity", "input", () => v.edit((s) => { s.labels.opacity = +q.labelOpacity.value; }));
  on("hidden", "change", () => v.edit((s) => { s.labels.hidden = parseList(q.hidden.value); }));
  on("highlight", "change", () => v.edit((s) => { s.labels.highlight = parseList(q.highlight.value); }));
  for (let i = 0; i < 3; i++) {
    for (const k of ["on", "n", "m", "d", "o"]) {
      on(`p${i}${k}`, k === "d" || k === "o" ? "input" : "change", () => v.edit((s) => {
        const planes = s.planes.slice();     // the planes before i, off, where there were none
        while (planes.length <= i) planes.push({ ...meta.defaults.plane, enabled: false, point: [0, 0, 0] });
        planes[i] = planeFrom(q, i, meta.grid, normals);
        s.planes = planes;
      }, quick));
    }
  }
  on("projection", "change", () => v.edit((s) => { s.camera.projection = q.projection.value; }, quick));
  on("reset", "click", () => v.resetView());
  on("shot", "click", () => v.screenshot());
  on("save", "click", () => v.saveView().catch((e) => { status.textContent = e.message; }));
}

// panel: buildPanel's answer; v: the viewer (its calls and its read-only state);
// opts.keyboardTarget "document": keys anywhere on the page, else on the panel.
export function createBinding(panel, v, meta, opts) {
  const { root, canvas, controls: q, over, status } = panel;
  let densityBase = null;    // the density slider scales the first density by 10^x
  bindControls(q, v, meta, status, () => densityBase);
  // ctrl drag on the canvas moves plane 1 as its position slider does
  bindPointer(canvas, v, (dy) => {
    if (!v.spec.planes.length) return;
    q.p0d.value = Math.max(-1, Math.min(1, +q.p0d.value - 2 * dy));
    q.p0d.dispatchEvent(new Event("input"));
  });
  const key = keyHandler(v, meta);
  const target = opts.keyboardTarget === "document" ? document : root;
  target.addEventListener("keydown", key);

  // force: overwrite the text boxes even while they have the focus (a new spec)
  function sync(spec, force) {
    const st = v.state;
    q.play.textContent = st.playing ? "pause" : "play";
    q.frame.value = spec.frame;
    q.fps.value = spec.fps; q.stride.value = spec.frames.stride; q.loop.checked = spec.loop;
    q.bits.value = String(st.bits);
    q.field.value = spec.mode === "labels" ? LABELS : spec.field;
    if (typeof spec.colormap === "string") q.colormap.value = spec.colormap;
    // no range: the field's global range (what the server resolves it to), never the last field's
    const f = meta.fields.find((x) => x.name === spec.field);
    const rg = spec.range || (f ? [f.min, f.max] : null);
    if (rg) { q.lo.value = +rg[0].toPrecision(6); q.hi.value = +rg[1].toPrecision(6); }
    if (typeof spec.opacity === "string") q.opacity.value = spec.opacity;
    if (densityBase === null && spec.density) densityBase = spec.density;
    if (densityBase && spec.density) q.density.value = Math.log10(spec.density / densityBase);
    q.step.value = spec.step; q.shading.checked = spec.shading.enabled; q.volume.checked = spec.volume;
    q.background.value = "#" + spec.background.map((c) => Math.round(c * 255).toString(16).padStart(2, "0")).join("");
    q.labelOpacity.value = spec.labels.opacity;
    if (force || document.activeElement !== q.hidden) q.hidden.value = spec.labels.hidden.join(", ");
    if (force || document.activeElement !== q.highlight) q.highlight.value = spec.labels.highlight.join(", ");
    q.projection.value = spec.camera.projection;
    for (let i = 0; i < 3; i++) showPlane(q, spec.planes[i], i, meta.grid, meta.choices.normal);
  }

  let shown = null;
  // the overlay: time, frame, drawing rate, GPU memory, playback waits; the last error
  function readout(cache) {
    const st = v.state, t = meta.times[st.frame], u = cache.usage();
    // (the brick path: the atlas' bytes too, and the bricks it holds)
    const b = v.bricks ? v.bricks.usage() : null;
    // (every animation frame: the text is replaced only when it changes, as a new text
    // over the canvas is laid out, painted and composited again)
    const text = `t = ${t === undefined ? "?" : +t.toPrecision(6)} ${meta.time_unit}   frame ${st.frame} / ${meta.n_frames - 1}` +
      `   ${st.fps.toFixed(1)} fps   ${u.textures} textures${b ? `, ${b.resident} bricks` : ""}, ` +
      `${((u.bytes + (b ? b.bytes : 0)) / 1048576).toFixed(0)} MB` +
      (st.playing && st.stalls ? `   waits ${st.stalls}` : "");
    if (text !== shown) { shown = text; over.textContent = text; }
    if (st.error) status.textContent = st.error;
  }

  return {
    sync, readout,
    status: (m) => { status.textContent = m; },
    destroy: () => { target.removeEventListener("keydown", key); root.remove(); },
  };
}
