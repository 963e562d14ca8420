// The data source of a published site (igavox publish): the requests the viewer makes
// of the server's /api/ (api.js, httpApi) answered from the site's static files, plain
// GETs of the manifest and of pre-quantized volumes (igavox/viewer/publish.py), and
// the view's tables computed here (sitetables.js). What needs the server (probes,
// section views, the server's default view) is listed in `features` as absent; the
// page leaves those tools out.

import { resolveView, viewTables } from "./sitetables.js";

// the manifest's address of ?url= (a site's folder, or a manifest's .json address)
export function manifestUrl(given, from = location.href) {
  const u = new URL(given, from);
  if (u.pathname.endsWith(".json")) return u.href;
  if (!u.pathname.endsWith("/")) u.pathname += "/";
  return new URL("data/manifest.json", u).href;
}

// a gzip stream inflated (a host that sent Content-Encoding: gzip handed it over inflated)
async function inflated(buffer) {
  const b = new Uint8Array(buffer, 0, Math.min(2, buffer.byteLength));
  if (b.length < 2 || b[0] !== 0x1f || b[1] !== 0x8b) return buffer;
  const stream = new Blob([buffer]).stream().pipeThrough(new DecompressionStream("gzip"));
  return new Response(stream).arrayBuffer();
}

const wanted = (params, key) => {
  if (!params || params[key] === undefined) throw new Error(`query parameter '${key}' is missing`);
  return String(params[key]);
};

export function siteApi(manifestAddress, fetchImpl = (...a) => fetch(...a)) {
  const stats = { requests: 0, bytes: 0 };
  async function fetched(url, init) {
    stats.requests++;
    let r;
    try { r = await (init ? fetchImpl(url, init) : fetchImpl(url)); } catch (e) {
      // a network error, or a host that did not allow this page's origin to read it
      throw new Error(`${url}: cannot read it (${e.message}); a site on another host must ` +
        "send Access-Control-Allow-Origin (docs/viewer.md, Publishing a result)");
    }
    if (!r.ok) throw new Error(`${url}: ${r.status} ${r.statusText}`);
    return r;
  }
  // the manifest revalidated with the host (a site published again in place has a new
  // one), the data files named with its id: never a cached file of another publish
  const manifestP = fetched(manifestAddress, { cache: "no-cache" }).then((r) => r.json()).then((m) => {
    if (!m || m.format !== "igavox-site") throw new Error(`${manifestAddress}: not the manifest of an igavox site`);
    return m;
  });
  manifestP.catch(() => {});
  let histograms = null, colormaps = null;
  const file = (m, rel) => { const u = new URL(rel, manifestAddress); u.searchParams.set("v", String(m.id || "")); return u.href; };

  function frameOf(m, params) {
    const t = wanted(params, "t");
    const i = /^\d+$/.test(t) ? Number(t) : NaN;
    if (!(i >= 0 && i < m.meta.n_frames)) throw new Error(`frame ${t} out of range (${m.meta.n_frames} frames)`);
    return i;
  }

  // one volume: its bytes and the description the server sends in X-Igavox-Meta
  async function volume(path, params) {
    const m = await manifestP;
    const frame = frameOf(m, params), base = { frame, identity: m.meta.frame_ids[frame], generation: m.meta.generation, time: m.meta.times[frame] };
    let rel, meta;
    if (path === "/api/frame") {
      const field = wanted(params, "field"), bits = Number(params.bits || 8), level = Number(params.level || 0);
      const k = m.meta.fields.findIndex((f) => f.name === field);
      if (k < 0) throw new Error(`no field ${field}`);
      if (!m.bits.includes(bits)) throw new Error(`${bits}-bit frames are not in this site (it has ${m.bits.join(", ")} bit)`);
      if (!(Number.isInteger(level) && level >= 0 && level < m.levels)) throw new Error(`level ${params.level} is not in this site (levels 0 to ${m.levels - 1})`);
      const v = m.volumes[field][bits][level], f = m.meta.fields[k];
      rel = m.files.field.replace("{k}", k).replace("{bits}", bits).replace("{level}", level).replace("{frame}", frame);
      meta = { ...base, kind: "field", field, bits, pad: 1, level, scale: v.scale, dtype: v.dtype, shape: v.shape, range: [f.min, f.max] };
    } else if (path === "/api/brick") {
      // a level-0 brick of the site's brick size (only the occupied ones are files)
      const field = wanted(params, "field"), bits = Number(params.bits || 8), B = m.bricks && m.bricks.size;
      const k = m.meta.fields.findIndex((f) => f.name === field);
      if (!B) throw new Error("this site has no bricks (igavox publish --bricks)");
      if (k < 0) throw new Error(`no field ${field}`);
      if (!m.bits.includes(bits)) throw new Error(`${bits}-bit bricks are not in this site`);
      const level = Number(params.level || 0), levels = m.bricks.levels || [0];
      if (!levels.includes(level) || Number(params.size || B) !== B) throw new Error(`this site's bricks are of levels ${levels.join(", ")}, ${B} voxels a side`);
      const counts = (m.bricks.counts_by_level || {})[level] || m.bricks.counts;
      const b = wanted(params, "b").split(",").map(Number);
      if (b.length !== 3 || b.some((x, a) => !(Number.isInteger(x) && x >= 0 && x < counts[a]))) throw new Error(`brick ${params.b} is outside the brick grid`);
      rel = m.files.brick.replace("{k}", k).replace("{bits}", bits).replace("{level}", level).replace("{frame}", frame).replace("{b}", b.join("_"));
      const f = m.meta.fields[k];
      meta = { ...base, kind: "brick", field, bits, level, size: B, brick: b, counts, pad: 1,
        scale: bits === 8 ? 255 / 254 : 1, dtype: bits === 8 ? "uint8" : "float16", shape: [B + 2, B + 2, B + 2, 2], range: [f.min, f.max] };
    } else if (path === "/api/labels") {
      const l = m.labels[frame];
      rel = m.files.labels.replace("{frame}", frame);
      meta = { ...base, kind: "labels", dtype: l.dtype, shape: l.shape, max_label: l.max_label };
    } else if (path === "/api/occupancy") {
      rel = m.files.occupancy.replace("{frame}", frame);
      meta = { ...base, kind: "occupancy", dtype: "uint8", shape: m.occupancy_shape, block: m.meta.occupancy_block };
    } else {
      throw new Error(`${path}: not in a published site (it needs igavox view)`);
    }
    const raw = await (await fetched(file(m, rel))).arrayBuffer();
    stats.bytes += raw.byteLength;
    const buffer = await inflated(raw);
    return { meta: { ...meta, nbytes: buffer.byteLength }, buffer };
  }

  async function histogram(params) {
    const m = await manifestP;
    histograms = histograms || fetched(file(m, m.files.histograms)).then((r) => r.json());
    const field = wanted(params, "field"), h = (await histograms)[field];
    if (!h) throw new Error(`no field ${field}`);
    const all = params.t === undefined || params.t === "all";
    const frames = all ? h.frames.map((_, i) => i).filter((i) => m.meta.done[i]) : [frameOf(m, params)];
    const counts = new Array(h.bins).fill(0);
    for (const i of frames) h.frames[i].forEach((c, j) => { counts[j] += c; });
    return { field, frame: all ? "all" : frames[0], frames: frames.length, bins: h.bins, range: h.range,
      edges: h.edges, counts, total: counts.reduce((a, b) => a + b, 0), generation: m.meta.generation };
  }

  const size = (params) => (params && params.width && params.height ? [Number(params.width), Number(params.height)] : undefined);

  async function get(path, params) {
    const m = await manifestP;
    if (path === "/api/meta") return { json: { ...m.meta, field_levels: m.levels } };
    if (path === "/api/view" || path === "/api/view/default") return { json: resolveView(m, m.first_view, size(params)) };
    if (path === "/api/histogram") return { json: await histogram(params) };
    throw new Error(`${path}: not in a published site (it needs igavox view)`);
  }

  async function send(path, body, method) {
    const m = await manifestP;
    if (path === "/api/tf" && (method || "POST") === "POST") {
      try {
        return { json: viewTables(m, body) };
      } catch (e) {
        if (!e.colormapsNeeded) throw e;
        // a colormap the manifest does not carry: every preset's table, read once
        colormaps = colormaps || fetched(file(m, m.files.colormaps)).then((r) => r.json())
          .catch((err) => { colormaps = null; throw err; });
        m.allColormaps = await colormaps;
        return { json: viewTables(m, body) };
      }
    }
    throw new Error(`${method || "POST"} ${path}: not in a published site (it needs igavox view)`);
  }

  return {
    get, send, getBinary: volume, stats, manifest: () => manifestP,
    // what the page has without a server: no probes or picks, no section views, no
    // "make default" (the server's view); the field's coarser levels to fall back on
    features: { site: true, probes: false, slices: false, makeDefault: false, fallback: true },
  };
}
