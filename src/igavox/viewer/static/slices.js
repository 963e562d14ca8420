// Linked slice views: three 2D sections of the field beside the 3D view, in the
// view's colormap and range (the tables the ray caster uses), through the probe
// point. Section k is the spec's plane k where it is on (any normal: oblique planes
// too), else the plane through the probe with normal x, y, z. The server resamples
// the plane (GET /api/slice: the store's values, NaN outside the model); each view
// draws the probe as a cross and the other two sections as lines. A click on a
// section moves the probe there: the page hears of it as the DOM event
// "igavox:probe" (detail: {position: [x, y, z] world, source}) on document, which
// any module may dispatch too (a hover readout, a pinned probe) to move the sections.

export const PROBE_EVENT = "igavox:probe";
const AXES = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];

const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];

export function createSlices(viewer, { width = 200, height = 150 } = {}) {
  const meta = viewer.meta, api = viewer.api, g = meta.grid;
  const centre = g.origin.map((o, j) => o + g.shape[j] * g.spacing / 2);
  let probe = centre.slice();
  const views = [0, 1, 2].map((k) => {
    const c = document.createElement("canvas");
    c.width = width; c.height = height; c.className = "igv-slice";
    c.dataset.k = `slice${k}`;
    c.title = `section ${k + 1}: plane ${k + 1} where it is on, else the plane through the probe across ${"xyz"[k]}; click to move the probe`;
    c.style.cssText = `display:block;margin:0 0 4px;background:#111;cursor:crosshair;width:${width}px;height:${height}px`;
    return { k, canvas: c, values: null, desc: null, seq: 0 };
  });
  const root = document.createElement("div");
  root.className = "igv-slices";
  root.style.cssText = "padding:0 4px";
  root.append(...views.map((v) => v.canvas));

  // section k's plane: {origin, normal}
  function plane(s, k) {
    const p = (s.planes || [])[k];
    if (p && p.enabled && p.point) return { origin: p.point, normal: p.normal, fromSpec: true };
    return { origin: probe, normal: AXES[k], fromSpec: false };
  }

  function colour(v, tables) {
    const t = tables.table, x = Math.min(1, Math.max(0, (v - tables.vmin) / (tables.vmax - tables.vmin)));
    const f = 255 * x, i = Math.min(Math.floor(f), 254), a = f - i;
    return [0, 1, 2].map((c) => Math.round(255 * (t[4 * i + c] * (1 - a) + t[4 * (i + 1) + c] * a)));
  }

  // world point -> section pixel (column, row), and back
  function toPx(v, p) {
    const d = v.desc, r = sub(p, d.corner);
    return [dot(r, d.u) / d.spacing, -dot(r, d.v) / d.spacing];
  }
  function toWorld(v, i, j) {
    const d = v.desc;
    return [0, 1, 2].map((a) => d.corner[a] + i * d.spacing * d.u[a] - j * d.spacing * d.v[a]);
  }

  function paint(v) {
    const ctx = v.canvas.getContext("2d"), s = viewer.spec, tables = viewer.tables();
    if (!v.values || !tables || !tables.table) return;
    const [H, W] = v.desc.shape, img = ctx.createImageData(W, H);
    for (let n = 0; n < W * H; n++) {
      const x = v.values[n];
      const c = Number.isNaN(x) ? [17, 17, 17] : colour(x, tables);
      img.data[4 * n] = c[0]; img.data[4 * n + 1] = c[1]; img.data[4 * n + 2] = c[2]; img.data[4 * n + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
    // the other sections' lines: where their planes cut this one
    ctx.lineWidth = 1;
    for (const o of views) {
      if (o === v) continue;
      const q = plane(s, o.k), n = q.normal, d = v.desc;
      // points x = corner + a u - b v with (x - q.origin).n = 0: a line in (a, b) pixels
      const c0 = dot(sub(d.corner, q.origin), n), cu = d.spacing * dot(d.u, n), cv = -d.spacing * dot(d.v, n);
      ctx.strokeStyle = ["#f55", "#5f5", "#58f"][o.k];
      ctx.beginPath();
      if (Math.abs(cv) > Math.abs(cu)) { ctx.moveTo(0, -c0 / cv); ctx.lineTo(W, -(c0 + cu * W) / cv); }
      else if (Math.abs(cu) > 1e-12) { ctx.moveTo(-c0 / cu, 0); ctx.lineTo(-(c0 + cv * H) / cu, H); }
      ctx.stroke();
    }
    const [px, py] = toPx(v, probe);      // the probe
    ctx.strokeStyle = "#fff";
    ctx.beginPath(); ctx.moveTo(px - 6, py); ctx.lineTo(px + 6, py); ctx.moveTo(px, py - 6); ctx.lineTo(px, py + 6); ctx.stroke();
  }

  async function load(v) {
    const s = viewer.spec;
    if (s.mode === "labels" || !s.field) { v.values = null; return; }
    const q = plane(s, v.k), my = ++v.seq;
    try {
      const r = await api.getBinary("/api/slice", { field: s.field, t: String(s.frame),
        origin: q.origin.join(","), normal: q.normal.join(","), size: `${width},${height}` });
      if (my !== v.seq) return;
      v.values = new Float32Array(r.buffer); v.desc = r.meta;
      paint(v);
    } catch (e) { /* the store may be changing: the next change asks again */ }
  }

  let last = "";
  function update(force) {
    const s = viewer.spec;
    const key = JSON.stringify([s.field, s.mode, s.frame, s.planes, probe]);
    if (key === last && !force) return;
    last = key;
    views.forEach(load);
  }

  function setProbe(p) { probe = p.slice(); update(); }
  const onProbe = (e) => { if (e.detail && Array.isArray(e.detail.position)) setProbe(e.detail.position); };
  document.addEventListener(PROBE_EVENT, onProbe);
  for (const v of views) {
    v.canvas.addEventListener("click", (e) => {
      if (!v.desc) return;
      const r = v.canvas.getBoundingClientRect();
      const i = (e.clientX - r.left) * width / r.width, j = (e.clientY - r.top) * height / r.height;
      document.dispatchEvent(new CustomEvent(PROBE_EVENT, { detail: { position: toWorld(v, i, j), source: "slices" } }));
    });
  }
  let timer = null, tablesSeen = null;
  viewer.onChange(() => { clearTimeout(timer); timer = setTimeout(() => update(false), 60); });
  // the tables (colormap, range) arrive after the spec's change: repaint when they do
  const watch = setInterval(() => {
    const t = viewer.tables();
    if (t !== tablesSeen) { tablesSeen = t; views.forEach(paint); }
  }, 200);
  update(true);
  return {
    root, views, setProbe, update, toWorld: (k, i, j) => toWorld(views[k], i, j),
    get probe() { return probe.slice(); },
    values: (k) => views[k].values, desc: (k) => views[k].desc,
    ready: () => views.every((v) => v.values && v.seq && v.desc),
    destroy: () => { document.removeEventListener(PROBE_EVENT, onProbe); clearInterval(watch); },
  };
}
