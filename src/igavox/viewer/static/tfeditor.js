// The transfer-function editor: the field's histogram (GET /api/histogram, over its
// global range, of the frame shown or of all frames) with the opacity curve drawn over
// it on a 2D canvas. The curve is the view spec's `opacity` as control points [[x,
// weight], ...] over the view's range: drag a point, click to add one, double-click
// or right-click a point to remove it. A preset becomes its points (the server's
// meta.presets.opacity_points) at the first edit. The rendering mode (volume or
// isosurface), the iso value and the threshold band are here too: every edit goes
// into the spec, so `igavox render` with the saved view draws the same.

const PAD = 6, HIT = 7;

function el(tag, attrs = {}, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  e.append(...kids);
  return e;
}

export function createTFEditor(viewer, { width = 220, height = 96 } = {}) {
  const meta = viewer.meta, api = viewer.api;
  const canvas = el("canvas", { class: "igv-tfe", width, height, "data-k": "tfCurve",
    title: "opacity over the range, on the field's histogram: drag a point, click to add, double-click or right-click to remove" });
  canvas.style.cssText = `width:${width}px;height:${height}px;display:block;cursor:crosshair;background:#111`;
  const allFrames = el("input", { type: "checkbox", "data-k": "histAll", title: "histogram over all frames (else the frame shown)" });
  const logScale = el("input", { type: "checkbox", "data-k": "histLog", title: "histogram counts on a log scale" });
  logScale.checked = true;
  const mode = el("select", { "data-k": "mode", title: "volume: the field as a translucent volume; iso: the shaded surface where the field equals the iso value" },
    el("option", { value: "field" }, "volume"), el("option", { value: "iso" }, "isosurface"));
  const isoValue = el("input", { type: "number", step: "any", "data-k": "isoValue", title: "the isosurface's field value (empty: the middle of the range)" });
  const isoColor = el("select", { "data-k": "isoColor", title: "colour the isosurface by another field's value at it (its global range), or by the colormap at the iso value" },
    el("option", { value: "" }, "(iso value)"), ...meta.fields.map((f) => el("option", { value: f.name }, f.name)));
  const isoOpacity = el("input", { type: "range", min: 0, max: 1, step: 0.01, "data-k": "isoOpacity", title: "the isosurface's opacity (below 1 the surfaces behind show through)" });
  const thrOn = el("input", { type: "checkbox", "data-k": "thrOn", title: "threshold: draw only the values in the band [low, high]" });
  const thrLo = el("input", { type: "number", step: "any", "data-k": "thrLo", title: "threshold band: lowest value drawn" });
  const thrHi = el("input", { type: "number", step: "any", "data-k": "thrHi", title: "threshold band: highest value drawn" });
  const row = (t, ...c) => el("label", {}, t, ...c);
  const root = el("fieldset", { class: "igv-tfe-box" }, el("legend", {}, "transfer function"), canvas,
    row("all frames", allFrames), row("log counts", logScale),
    row("render", mode), row("iso value", isoValue), row("colour by", isoColor), row("iso opacity", isoOpacity),
    row("threshold", thrOn), row("band low", thrLo), row("band high", thrHi));

  let hist = null, histKey = null, drag = -1;
  const hists = new Map();

  const spec = () => viewer.spec;
  const range = (s) => {
    const f = meta.fields.find((x) => x.name === s.field);
    return s.range || (f ? [f.min, f.max] : [0, 1]);
  };
  function points(s) {
    const o = s.opacity;
    if (Array.isArray(o)) return o.map((p) => p.slice());
    return (meta.presets.opacity_points[o] || [[0, 1], [1, 1]]).map((p) => p.slice());
  }
  const toPx = (p) => [PAD + p[0] * (width - 2 * PAD), height - PAD - p[1] * (height - 2 * PAD)];
  const fromPx = (x, y) => [Math.min(1, Math.max(0, (x - PAD) / (width - 2 * PAD))),
    Math.min(1, Math.max(0, (height - PAD - y) / (height - 2 * PAD)))];

  async function loadHist(s) {
    if (s.mode === "labels" || !s.field) { hist = null; return; }
    const t = allFrames.checked ? "all" : String(s.frame);
    const key = `${s.field}/${t}/${meta.generation}`;
    if (key === histKey) return;
    histKey = key;
    if (!hists.has(key)) hists.set(key, api.get("/api/histogram", { field: s.field, t }).then((r) => r.json));
    try {
      const h = await hists.get(key);
      if (histKey === key) { hist = h; draw(); }
    } catch (e) { hists.delete(key); histKey = null; }
  }

  function draw() {
    const s = spec(), ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, width, height);
    const [lo, hi] = range(s);
    if (hist && hist.counts.length) {
      const c = hist.counts, n = c.length, [glo, ghi] = hist.range;
      const f = logScale.checked ? (v) => Math.log1p(v) : (v) => v;
      const top = Math.max(1e-12, ...c.map(f));
      ctx.fillStyle = "#556";
      for (let i = 0; i < n; i++) {
        const a = glo + (ghi - glo) * i / n, b = glo + (ghi - glo) * (i + 1) / n;
        const x0 = PAD + (a - lo) / (hi - lo) * (width - 2 * PAD), x1 = PAD + (b - lo) / (hi - lo) * (width - 2 * PAD);
        const hh = f(c[i]) / top * (height - 2 * PAD);
        ctx.fillRect(x0, height - PAD - hh, Math.max(1, x1 - x0), hh);
      }
    }
    if (s.threshold) {      // the band, shaded outside
      ctx.fillStyle = "rgba(0,0,0,0.55)";
      const xa = PAD + (s.threshold[0] - lo) / (hi - lo) * (width - 2 * PAD);
      const xb = PAD + (s.threshold[1] - lo) / (hi - lo) * (width - 2 * PAD);
      ctx.fillRect(0, 0, Math.max(0, xa), height); ctx.fillRect(xb, 0, Math.max(0, width - xb), height);
    }
    if (s.mode === "iso") {
      const iso = s.iso && s.iso.value != null ? s.iso.value : (lo + hi) / 2;
      const x = PAD + (iso - lo) / (hi - lo) * (width - 2 * PAD);
      ctx.strokeStyle = "#fc4"; ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, height); ctx.stroke();
      return;
    }
    const pts = points(s).map(toPx);
    ctx.strokeStyle = "#eee"; ctx.lineWidth = 1.5; ctx.beginPath();
    ctx.moveTo(0, pts[0][1]);
    for (const p of pts) ctx.lineTo(p[0], p[1]);
    ctx.lineTo(width, pts[pts.length - 1][1]); ctx.stroke();
    ctx.fillStyle = "#fff";
    for (const p of pts) { ctx.beginPath(); ctx.arc(p[0], p[1], 3.5, 0, 2 * Math.PI); ctx.fill(); }
  }

  function nearest(pts, x, y) {
    let best = -1, bd = HIT;
    pts.forEach((p, i) => { const [px, py] = toPx(p); const d = Math.hypot(px - x, py - y); if (d <= bd) { bd = d; best = i; } });
    return best;
  }
  const local = (e) => { const r = canvas.getBoundingClientRect(); return [e.clientX - r.left, e.clientY - r.top]; };
  const setPoints = (pts) => viewer.edit((s) => { s.opacity = pts.map((p) => [+p[0].toFixed(4), +p[1].toFixed(4)]); });

  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    if (spec().mode === "iso") return;
    const [x, y] = local(e), pts = points(spec());
    const i = nearest(pts, x, y);
    if (e.button === 2) { if (i >= 0 && pts.length > 2) { pts.splice(i, 1); setPoints(pts); } return; }
    if (i >= 0) { drag = i; } else {
      const p = fromPx(x, y);
      let k = pts.findIndex((q) => q[0] > p[0]); if (k < 0) k = pts.length;
      pts.splice(k, 0, p); drag = k; setPoints(pts);
    }
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (drag < 0) return;
    const pts = points(spec()), [x, y] = local(e);
    const p = fromPx(x, y);
    const a = drag > 0 ? pts[drag - 1][0] : 0, b = drag < pts.length - 1 ? pts[drag + 1][0] : 1;
    pts[drag] = [Math.min(b, Math.max(a, p[0])), p[1]];
    setPoints(pts);
  });
  canvas.addEventListener("pointerup", () => { drag = -1; });
  canvas.addEventListener("dblclick", (e) => {
    const [x, y] = local(e), pts = points(spec()), i = nearest(pts, x, y);
    if (i >= 0 && pts.length > 2) { pts.splice(i, 1); setPoints(pts); }
  });

  const num = (inp) => (inp.value.trim() === "" ? null : +inp.value);
  mode.addEventListener("change", () => viewer.edit((s) => { s.mode = mode.value; }));
  isoValue.addEventListener("change", () => viewer.edit((s) => { s.iso = { ...(s.iso || {}), value: num(isoValue) }; }));
  isoColor.addEventListener("change", () => viewer.edit((s) => {
    s.iso = { ...(s.iso || {}), color_field: isoColor.value || null, color_range: null };
  }));
  isoOpacity.addEventListener("input", () => viewer.edit((s) => { s.iso = { ...(s.iso || {}), opacity: +isoOpacity.value }; }));
  const setThr = () => viewer.edit((s) => {
    const [lo, hi] = range(s), a = num(thrLo), b = num(thrHi);
    s.threshold = thrOn.checked ? [a ?? lo, Math.max(a ?? lo, b ?? hi)] : null;
  });
  for (const c of [thrOn, thrLo, thrHi]) c.addEventListener("change", setThr);
  allFrames.addEventListener("change", () => loadHist(spec()));
  logScale.addEventListener("change", draw);

  function sync(s) {
    if (s.mode !== "labels") mode.value = s.mode;
    const [lo, hi] = range(s);
    if (document.activeElement !== isoValue) isoValue.value = s.iso && s.iso.value != null ? s.iso.value : +((lo + hi) / 2).toPrecision(6);
    isoOpacity.value = s.iso && s.iso.opacity != null ? s.iso.opacity : 1;
    isoColor.value = (s.iso && s.iso.color_field) || "";
    thrOn.checked = !!s.threshold;
    if (document.activeElement !== thrLo) thrLo.value = +(s.threshold ? s.threshold[0] : lo).toPrecision(6);
    if (document.activeElement !== thrHi) thrHi.value = +(s.threshold ? s.threshold[1] : hi).toPrecision(6);
    loadHist(s);
    // (every change of the view comes here, 60 a second while the camera is dragged:
    // the curve is drawn again only when what it shows changed)
    const key = JSON.stringify([s.field, s.range, s.threshold, s.mode, s.iso, s.opacity]);
    if (key !== drawnKey) { drawnKey = key; draw(); }
  }
  let drawnKey = null;
  viewer.onChange(sync);
  sync(spec());
  return {
    root, canvas, sync,
    get histogram() { return hist; },
    // canvas pixel of control point i (tests drag it)
    pointPx(i) { return toPx(points(spec())[i]); },
  };
}
