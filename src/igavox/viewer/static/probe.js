// Probes on the canvas: hovering shows what is under the cursor (the patch, its
// parametric coordinates xi and the values), a click pins a probe there, drawn as a
// marker that moves with the material point, with its value over time in a small chart
// (playhead on it) and its series as CSV.
//
// What is under the cursor is asked of the server (POST /api/pick): the ray through
// the pixel, computed here from the camera as the shader does, and the live view
// spec; the server samples it every half voxel in the float field and the labels,
// under the same transfer function and label tables the picture uses, and answers
// the first sample drawn with an opacity above zero and its probe record
// (igavox.probe). The page keeps no CPU copy of the volumes for this (a 256R frame is
// 34 MB), and the values are the store's floats, not the 8-bit codes on the GPU.
// A pinned probe's series comes from /api/probe/series (follow=1: the material point
// found in the first frame, where the server can follow it; else the fixed point), of
// the charted field only (a store's chunk is a whole frame: each field of each frame
// is a frame decoded on the server); another field shown is asked for when charted.

import { PROBE_EVENT } from "./slices.js";
import { basis, dot, sub } from "./camera.js";
import { drawChart } from "./chart.js";

const COLORS = ["#ff5a5a", "#5af", "#fc4", "#6e6", "#e7f", "#4ee", "#fa6", "#ccc"];
const CSS = `
.igv-probe-hover { position: absolute; left: 8px; bottom: 8px; max-width: 70%; pointer-events: none;
  background: rgba(0,0,0,.6); padding: 3px 6px; border-radius: 3px; white-space: pre; font: 11px monospace; }
.igv-probe-marks { position: absolute; left: 0; top: 0; pointer-events: none; }
.igv-probe-item { margin: 4px 0; }
.igv-probe-item canvas { display: block; margin-top: 2px; }
.igv-probe-head { display: flex; justify-content: space-between; align-items: center; gap: 4px; }
`;

const num = (v) => (v === null || v === undefined ? "–" : String(+(+v).toPrecision(6)));

// the ray through canvas pixel position (px, py) (canvas pixels, y down) of a spec's camera
export function rayAt(cam, W, H, px, py) {
  const b = basis(cam), aspect = W / H;
  const nx = px / W * 2 - 1, ny = 1 - py / H * 2;
  if (cam.projection === "orthographic") {
    const s = cam.ortho_scale || 1;
    const o = [0, 1, 2].map((j) => cam.position[j] + b.right[j] * nx * s * aspect + b.up[j] * ny * s);
    return { origin: o, direction: b.fwd };
  }
  const t = Math.tan(cam.fov * Math.PI / 360);
  const d = [0, 1, 2].map((j) => b.fwd[j] + b.right[j] * nx * t * aspect + b.up[j] * ny * t);
  return { origin: cam.position.slice(), direction: d };
}

// canvas pixel position of a world point (null behind the camera)
export function project(cam, W, H, p) {
  const b = basis(cam), v = sub(p, cam.position), aspect = W / H;
  const z = dot(v, b.fwd);
  let nx, ny;
  if (cam.projection === "orthographic") {
    const s = cam.ortho_scale || 1;
    nx = dot(v, b.right) / (s * aspect); ny = dot(v, b.up) / s;
  } else {
    if (z <= 0) return null;
    const t = Math.tan(cam.fov * Math.PI / 360);
    nx = dot(v, b.right) / (z * t * aspect); ny = dot(v, b.up) / (z * t);
  }
  return [(nx + 1) / 2 * W, (1 - ny) / 2 * H];
}

// the readout of a probe record (what is under the cursor)
function describe(rec, meta) {
  if (!rec) return "nothing drawn under the cursor";
  const units = Object.fromEntries(meta.fields.map((f) => [f.name, f.units]));
  const lines = [`(${rec.position.map(num).join(", ")})  t = ${num(rec.time)} ${meta.time_unit}`,
    rec.inside ? `patch ${rec.patch}` + (rec.xi ? `  xi (${rec.xi.map((v) => (+v).toFixed(4)).join(", ")})` : "")
      : "outside the model"];
  for (const [k, v] of Object.entries(rec.fields)) {
    const ex = rec.exact && k in rec.exact ? `  (exact ${num(rec.exact[k])})` : "";
    lines.push(`${k} = ${num(v)} ${units[k] || ""}${ex}`);
  }
  return lines.join("\n");
}

// the CSV of a probe's series: one row per frame
export function seriesCSV(records) {
  if (!records.length) return "";
  const names = Object.keys(records[0].fields), exact = "exact" in records[0];
  const head = ["frame", "time", "inside", "patch", "xi_u", "xi_v", "xi_w", "x", "y", "z",
    ...names, ...(exact ? names.map((n) => n + "_exact") : [])];
  const cell = (v) => (v === null || v === undefined ? "" : String(v));
  const rows = records.map((r) => [r.frame, r.time, r.inside ? 1 : 0, r.patch,
    ...(r.xi || [null, null, null]), ...(r.position || [null, null, null]),
    ...names.map((n) => r.fields[n]), ...(exact ? names.map((n) => r.exact[n]) : [])].map(cell).join(","));
  return [head.join(","), ...rows].join("\n") + "\n";
}

// v: the viewer (spec, meta, api, canvas, onChange); panel: buildPanel's answer
export function createProbes(v, panel) {
  const { canvas, root } = panel;
  const meta = v.meta, api = v.api, main = canvas.parentElement;
  const style = document.createElement("style");
  style.textContent = CSS;
  const hoverBox = document.createElement("div");
  hoverBox.className = "igv-probe-hover"; hoverBox.style.display = "none";
  const marks = document.createElement("canvas");
  marks.className = "igv-probe-marks";
  marks.style.display = "none";
  marks.title = "the pinned probes' markers, where their material points are in this frame";
  main.append(style, marks, hoverBox);
  const list = document.createElement("fieldset");
  list.innerHTML = "<legend>probes</legend><div class='igv-probe-help'>hover: what is under the cursor; click: pin a probe</div>";
  const side = root.querySelector(".igv-side");
  side.insertBefore(list, side.lastElementChild);      // before the status line

  const pins = [];
  let hover = null, asking = false, wanted = null, down = null, nextId = 1, last = null;

  function pixel(e) {
    const r = canvas.getBoundingClientRect();
    const [W, H] = v.size;
    return [(e.clientX - r.left) * W / r.width, (e.clientY - r.top) * H / r.height];
  }

  async function pick(px, py) {
    const spec = v.spec;
    const [W, H] = v.size;
    const ray = rayAt(spec.camera, W, H, px, py);
    return (await api.send("/api/pick", { view: spec, t: spec.frame, ...ray })).json;
  }

  // at most one pick in flight: the latest position waits for it
  async function askHover() {
    if (asking || !wanted) return;
    const [px, py] = wanted; wanted = null; asking = true;
    try {
      hover = await pick(px, py);
      hoverBox.textContent = describe(hover.record, meta);
      hoverBox.style.display = "";
    } catch (e) {
      hoverBox.textContent = e.message; hoverBox.style.display = "";
    } finally {
      asking = false;
      if (wanted) askHover();
    }
  }

  canvas.addEventListener("pointermove", (e) => {
    if (e.buttons) return;              // a drag orbits, pans or moves a plane
    wanted = last = pixel(e); askHover();
  });
  canvas.addEventListener("pointerleave", () => { wanted = last = null; hoverBox.style.display = "none"; });
  canvas.addEventListener("pointerdown", (e) => { down = e.button === 0 && !e.ctrlKey && !e.shiftKey ? pixel(e) : null; });
  canvas.addEventListener("pointerup", (e) => {
    if (!down) return;
    const p = pixel(e), moved = Math.hypot(p[0] - down[0], p[1] - down[1]);
    down = null;
    if (moved < 4) pin(p[0], p[1]).catch((err) => { hoverBox.textContent = err.message; });
  });

  async function series(point, field) {
    const q = { x: point[0], y: point[1], z: point[2] };
    if (field) q.fields = field;
    try {
      return { follow: true, ...(await api.get("/api/probe/series", { ...q, follow: 1 })).json };
    } catch (e) {        // the server cannot follow a material point here: the fixed point
      return { follow: false, ...(await api.get("/api/probe/series", q)).json };
    }
  }

  // pin the probe under canvas pixel (px, py); resolves to it (null: nothing drawn there)
  async function pin(px, py) {
    const hit = await pick(px, py);
    if (!hit.point) return null;
    return pinPoint(hit.point);
  }

  async function pinPoint(point) {
    const s = await series(point, charted(v.spec));
    const p = { id: nextId++, point, follow: s.follow, exact: !!s.exact, records: s.records,
      color: COLORS[(nextId - 2) % COLORS.length], points: 0 };
    p.el = document.createElement("div");
    p.el.className = "igv-probe-item";
    const head = document.createElement("div");
    head.className = "igv-probe-head";
    const title = document.createElement("span");
    title.style.color = p.color;
    title.textContent = `probe ${p.id} (${point.map((c) => (+c).toPrecision(4)).join(", ")})${p.follow ? " follows" : ""}`;
    const csv = document.createElement("button");
    csv.textContent = "CSV";
    csv.title = "download this probe's series (one row per frame) as CSV";
    csv.addEventListener("click", () => download(p));
    const del = document.createElement("button");
    del.textContent = "×";
    del.title = "remove this probe";
    del.addEventListener("click", () => unpin(p.id));
    const tools = document.createElement("span");
    tools.append(csv, del);
    head.append(title, tools);
    p.chart = document.createElement("canvas");
    p.chart.width = 230; p.chart.height = 80;
    p.chart.title = "the charted field at this probe over time; the vertical line is the frame shown";
    p.el.append(head, p.chart);
    list.appendChild(p.el);
    pins.push(p);
    redraw();
    // the section views (and any other module) move to the pinned point
    document.dispatchEvent(new CustomEvent(PROBE_EVENT, { detail: { position: point, source: "probe" } }));
    return p;
  }

  // a click on a section view moves the probe: the readout shows what is at that point
  async function probeAt(point) {
    const q = { t: v.spec.frame, x: point[0], y: point[1], z: point[2] };
    hover = { point, record: (await api.get("/api/probe", q)).json };
    hoverBox.textContent = describe(hover.record, meta);
    hoverBox.style.display = "";
    return hover;
  }
  const onProbe = (e) => {
    const d = e.detail || {};
    if (d.source !== "probe" && Array.isArray(d.position)) {
      probeAt(d.position).catch((err) => { hoverBox.textContent = err.message; });
    }
  };
  document.addEventListener(PROBE_EVENT, onProbe);

  function unpin(id) {
    const i = pins.findIndex((p) => p.id === id);
    if (i < 0) return;
    pins[i].el.remove(); pins.splice(i, 1); redraw();
  }

  function download(p) {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([seriesCSV(p.records)], { type: "text/csv" }));
    a.download = `${meta.name.replace(/\.zarr$/, "")}-probe${p.id}.csv`;
    a.click();
  }

  // the charted field: the view's, else the first; its exact value where the server has the model
  function charted(spec) {
    return spec.mode === "field" && spec.field ? spec.field : (meta.fields[0] || {}).name;
  }

  // the markers' layer: full size over a reduced picture too. Every change of the view
  // calls redraw (60 a second while dragging), so the layer is resized only when the
  // picture's size changes and cleared only when it holds markers: resizing a canvas
  // reallocates it, and a 2D canvas touched in a frame is uploaded and composited
  // again over the whole picture (traced at 1020x790 on SwiftShader, the page waited
  // longer for that per picture than for the reduced picture's draw)
  let marked = false, layout = "";
  function redraw() {
    if (!pins.length && !marked) return;
    const spec = v.spec, r = canvas.getBoundingClientRect();
    const [W, H] = v.size;
    if (marks.width !== W || marks.height !== H) { marks.width = W; marks.height = H; }
    const css = r.width + "px " + r.height + "px";
    if (css !== layout) { layout = css; marks.style.width = r.width + "px"; marks.style.height = r.height + "px"; }
    const ctx = marks.getContext("2d");
    ctx.clearRect(0, 0, marks.width, marks.height);
    marked = pins.length > 0;
    // (no layer at all without markers: an empty one is blended over the whole picture
    // at every composite all the same)
    marks.style.display = marked ? "" : "none";
    const field = charted(spec);
    for (const p of pins) {
      const rec = p.records.find((x) => x.frame === spec.frame);
      p.at = rec && rec.position ? project(spec.camera, W, H, rec.position) : null;
      if (p.at) {
        ctx.strokeStyle = p.color; ctx.lineWidth = 2;
        ctx.beginPath(); ctx.arc(p.at[0], p.at[1], 5, 0, 2 * Math.PI); ctx.stroke();
        ctx.fillStyle = p.color; ctx.font = "11px sans-serif"; ctx.fillText(String(p.id), p.at[0] + 7, p.at[1] - 5);
      }
      if (field && p.records.length && !(field in p.records[0].fields) && !p.loading) {
        p.loading = true;           // another field is shown: its series
        series(p.point, field).then((s) => { p.records = s.records; p.exact = !!s.exact; })
          .catch(() => {}).finally(() => { p.loading = false; redraw(); });
      }
      const ys = p.records.map((x) => {
        const ex = x.exact ? x.exact[field] : undefined;
        return ex !== undefined && ex !== null ? ex : (field in x.fields ? x.fields[field] : null);
      });
      const now = p.records.find((x) => x.frame === spec.frame);
      p.points = drawChart(p.chart, p.records.map((x) => x.time), ys, now ? now.time : null,
        { color: p.color, label: field + (p.exact ? " (exact)" : "") });
    }
  }
  // another frame, camera or view: the readout under the resting cursor is asked again
  v.onChange(() => { redraw(); if (last) { wanted = last; askHover(); } });

  return {
    get hover() { return hover; },
    get pins() {
      return pins.map((p) => ({ id: p.id, point: p.point, follow: p.follow, records: p.records,
        points: p.points, marker: p.at }));
    },
    pin, pinPoint, unpin, redraw, probeAt,
    destroy: () => document.removeEventListener(PROBE_EVENT, onProbe),
    csv: (id) => seriesCSV((pins.find((p) => p.id === id) || { records: [] }).records),
    // the hover readout of canvas pixel (px, py), as a pointer move there gives
    async hoverAt(px, py) { wanted = [px, py]; await askHover(); return hover; },
  };
}
