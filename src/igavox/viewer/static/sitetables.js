// What the server computes for a view, computed in the page of a published site
// (site.js): a view's store-dependent defaults (igavox.view.defaults.resolve: the field,
// its range, the frame's density, the camera framing the grid's box, the planes' points)
// and its tables (igavox.view.tables: the transfer function, the label colours, the
// colour bar's ticks). The colormaps are data from the site (cmap's tables,
// written by igavox publish), never typed in here.

// igavox.view's numbers (the manifest's constants): the default camera's direction
// from the focal point, the framing margin, the default size, the highlight dimming
const rad = (d) => d * Math.PI / 180;
// rows of every table (the shader's too; a site of another size is refused)
const TABLE = 256;

const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => Math.hypot(a[0], a[1], a[2]);
const unit = (a) => { const n = norm(a); return a.map((x) => x / n); };
const isObj = (o) => o && typeof o === "object" && !Array.isArray(o);

// defaults under a partial spec, one level of nested objects deep (as ViewSpec reads it)
function merged(defaults, spec) {
  const out = JSON.parse(JSON.stringify(defaults));
  for (const [k, v] of Object.entries(spec || {})) {
    out[k] = isObj(v) && isObj(out[k]) ? { ...out[k], ...v } : v;
  }
  return out;
}

function box(grid) {
  const lo = grid.origin.slice(), hi = lo.map((o, j) => o + grid.shape[j] * grid.spacing);
  return { lo, hi, centre: lo.map((l, j) => (l + hi[j]) / 2) };
}

// the camera's focal point, position and ortho scale filled in so the box fills the image
function frameCamera(cam, grid, aspect, K) {
  const { lo, hi, centre } = box(grid);
  const focal = cam.focal_point == null ? centre : cam.focal_point.slice();
  const corners = [];
  for (const x of [lo[0], hi[0]]) for (const y of [lo[1], hi[1]]) for (const z of [lo[2], hi[2]]) corners.push([x - focal[0], y - focal[1], z - focal[2]]);
  let pos = cam.position;
  if (pos == null) {
    let d = K.direction;
    if (Math.abs(dot(d, cam.up)) > 0.99) d = unit(Math.abs(cam.up[0]) < 0.9 ? cross(cam.up, [1, 0, 0]) : cross(cam.up, [0, 1, 0]));
    pos = focal.map((c, j) => c + d[j]);
  }
  const f = unit(focal.map((c, j) => c - pos[j]));
  const r = cross(f, cam.up);
  if (norm(r) < 1e-9) throw new Error("camera.up: parallel to the view direction");
  const right = unit(r), up = cross(right, f);
  const xs = corners.map((c) => dot(c, right)), ys = corners.map((c) => dot(c, up)), zs = corners.map((c) => dot(c, f));
  const out = { ...cam, focal_point: focal };
  if (cam.position == null) {
    let dist;
    if (cam.projection === "perspective") {
      const ty = Math.tan(rad(cam.fov) / 2);
      dist = Math.max(...ys.map((y, i) => Math.abs(y) / ty - zs[i]), ...xs.map((x, i) => Math.abs(x) / (ty * aspect) - zs[i]));
    } else {
      dist = 2 * Math.max(...corners.map(norm));
    }
    out.position = focal.map((c, j) => c - f[j] * dist * K.margin);
  } else {
    out.position = cam.position.slice();
  }
  if (cam.ortho_scale == null) out.ortho_scale = Math.max(...ys.map(Math.abs), ...xs.map((x) => Math.abs(x) / aspect)) * K.margin;
  return out;
}

// a view with every store-dependent default filled in (resolve()), for a size [w, h]
export function resolveView(manifest, view, size) {
  const meta = manifest.meta, d = meta.defaults;
  const s = merged(d.view, view);
  s.planes = (s.planes || []).map((p) => merged(d.plane, p));
  const names = meta.fields.map((f) => f.name);
  if (!Number.isInteger(s.frame) || s.frame < 0 || s.frame >= meta.n_frames) {
    throw new Error(`view spec: frame: ${s.frame} out of range (the store has ${meta.n_frames} frames)`);
  }
  if (!meta.choices.mode.includes(s.mode)) throw new Error(`view spec: mode: ${s.mode} is not one of ${meta.choices.mode.join(", ")}`);
  if (s.field == null) { if (names.length) s.field = names[0]; else s.mode = "labels"; }
  else if (!names.includes(s.field)) throw new Error(`view spec: field: no field '${s.field}' (the store has ${names.join(", ") || "no fields"})`);
  const field = meta.fields.find((f) => f.name === s.field);
  if (s.range == null && field) s.range = [field.min, field.max];
  if (s.density == null) s.density = manifest.density[s.frame];
  const [w, h] = size || s.size || manifest.constants.size;
  s.camera = frameCamera(s.camera, meta.grid, w / h, manifest.constants);
  const { centre } = box(meta.grid);
  s.planes = s.planes.map((p) => ({ ...p, point: p.point == null ? centre.slice() : p.point }));
  const cf = s.iso && s.iso.color_field;
  if (cf) {
    const c = meta.fields.find((f) => f.name === cf);
    if (!c) throw new Error(`view spec: iso.color_field: no field '${cf}' (the store has ${names.join(", ")})`);
    if (s.iso.color_range == null) s.iso = { ...s.iso, color_range: [c.min, c.max] };
  }
  return s;
}

// a colormap's table: from the manifest, else from the site's colormaps.json
// (manifest.allColormaps once site.js has read it; until then an error that says so)
function colormap(manifest, name) {
  const t = typeof name === "string" ? (manifest.colormaps[name] || (manifest.allColormaps || {})[name]) : null;
  if (t) return t;
  if (!manifest.allColormaps && typeof name === "string") {
    const e = new Error(`colormap ${name}: not read yet`);
    e.colormapsNeeded = true;
    throw e;
  }
  throw new Error(`colormap ${JSON.stringify(name)}: a published site has the presets, their _r and glasbey only (igavox view has every colormap)`);
}

// opacity weights at x = i / 255: linear between the control points, flat beyond them
// (numpy.interp, points of equal x taking the later weight on their right)
function weights(manifest, opacity) {
  const pts = typeof opacity === "string" ? manifest.meta.presets.opacity_points[opacity] : opacity;
  if (!pts) throw new Error(`opacity: no preset ${JSON.stringify(opacity)}`);
  const xp = pts.map((p, k) => p[0] + k * 1e-12), wp = pts.map((p) => p[1]);
  const out = new Float64Array(TABLE);
  for (let i = 0; i < TABLE; i++) {
    const x = i / (TABLE - 1);
    if (x <= xp[0]) { out[i] = wp[0]; continue; }
    if (x >= xp[xp.length - 1]) { out[i] = wp[wp.length - 1]; continue; }
    let k = 0;
    while (xp[k + 1] < x) k++;
    out[i] = wp[k] + (wp[k + 1] - wp[k]) * (x - xp[k]) / (xp[k + 1] - xp[k]);
  }
  return out;
}

// round colour-bar ticks inside [lo, hi] (igavox.viewer.views.ticks)
export function ticks(lo, hi, n = 5) {
  if (!(Number.isFinite(lo) && Number.isFinite(hi) && hi > lo)) return [];
  const raw = (hi - lo) / Math.max(n - 1, 1), mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const first = Math.ceil(lo / step - 1e-9) * step;
  const count = Math.floor((hi - first) / step + 1e-9) + 1;
  const digits = Math.max(0, -Math.floor(Math.log10(step)) + (step / mag === 2.5 ? 1 : 0));
  const out = [];
  for (let k = 0; k < count; k++) {
    let v = first + k * step;
    if (Math.abs(v) < step * 1e-9) v = 0;
    const label = Math.abs(v) < 1e6 && (Math.abs(v) >= 1e-3 || v === 0) ? v.toFixed(digits)
      : v.toPrecision(3).replace(/e([+-])(\d)$/, "e$10$2");
    out.push({ value: v, x: (v - lo) / (hi - lo), label });
  }
  return out;
}

// the answer of the server's /api/tf for a view (igavox.viewer.views.transfer_function)
export function viewTables(manifest, view) {
  if (manifest.constants.table_size !== TABLE) throw new Error(`a site of ${manifest.constants.table_size}-row tables; this page draws ${TABLE}`);
  const meta = manifest.meta, spec = resolveView(manifest, view);
  const n = Math.max(meta.labels.max_label, 1);
  const lut = colormap(manifest, spec.labels.colormap);
  const labels = new Float32Array((n + 1) * 4), visible = new Array(n + 1).fill(1);
  const hidden = new Set(spec.labels.hidden || []), hl = new Set(spec.labels.highlight || []);
  visible[0] = 0;
  for (let p = 0; p < n; p++) {
    const row = (p % TABLE) * 3;
    labels.set([lut[row], lut[row + 1], lut[row + 2]], (p + 1) * 4);
    let a = spec.labels.opacity;
    if (hl.size && !hl.has(p)) a *= manifest.constants.highlight_dim;
    if (hidden.has(p)) { a = 0; visible[p + 1] = 0; }
    labels[(p + 1) * 4 + 3] = a;
  }
  const out = { view: spec, n_patches: n, generation: meta.generation, labels: Array.from(labels), visible };
  const f = meta.fields.find((x) => x.name === spec.field);
  if (spec.field != null && spec.range != null && f) {
    const rgb = colormap(manifest, spec.colormap), w = weights(manifest, spec.opacity);
    const [lo, hi] = spec.range, table = new Float32Array(TABLE * 4);
    for (let i = 0; i < TABLE; i++) {
      const v = lo + (hi - lo) * i / (TABLE - 1);
      const inBand = !spec.threshold || (v >= spec.threshold[0] && v <= spec.threshold[1]);
      table.set([rgb[i * 3], rgb[i * 3 + 1], rgb[i * 3 + 2], -Math.expm1(-spec.density * (inBand ? w[i] : 0))], i * 4);
    }
    Object.assign(out, { table: Array.from(table), vmin: lo, vmax: hi, ticks: ticks(lo, hi),
      title: f.units ? `${f.name} [${f.units}]` : f.name, units: f.units });
  } else {
    Object.assign(out, { table: null, vmin: null, vmax: null, ticks: [], title: "patches", units: "" });
  }
  return out;
}
