// Volume cache: frames fetched from the data source, uploaded as 3D textures
// and kept on the GPU within a memory budget (least recently used evicted,
// the frames around the playhead protected); prefetch runs ahead of it.
// Textures: field RG8 (8 bit) or RG16F (16 bit): masked value and mask, linear
// filtering; labels R8UI / R16UI and occupancy R8UI, nearest (texelFetch).

// gl: the context, or a function returning it (the cache may start fetching before
// the context exists: uploads happen when the answers arrive); accept(meta): whether a
// payload (its X-Igavox-Meta) fits the store's metadata the viewer draws with (a
// payload of an older version of the store that no longer fits is dropped)
export function createVolumeCache(glOr, api, { budgetMB = 1024, parallel = 2, accept = () => true } = {}) {
  const ctx = typeof glOr === "function" ? glOr : () => glOr;
  const entries = new Map();      // key -> {tex, bytes, used, meta} | {promise}
  const queue = [];
  let used = 0, active = 0, clock = 0;
  const stats = { loads: 0, bytes: 0, fetchMs: 0, uploadMs: 0, lastMs: 0, errors: 0, stale: 0, timeline: [] };
  let budget = budgetMB * 1048576;
  let protect = new Set();
  let onLoad = () => {};

  const keyOf = (r) => r.kind === "field"
    ? `field/${r.field}/${r.bits}/${r.frame}${r.level ? "/L" + r.level : ""}` : `${r.kind}/${r.frame}`;

  function upload(meta, buffer) {
    const gl = ctx();
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_3D, tex);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    const [Z, Y, X] = meta.shape;
    let filter = gl.NEAREST;
    if (meta.kind === "field" && meta.dtype === "uint8") {
      gl.texImage3D(gl.TEXTURE_3D, 0, gl.RG8, X, Y, Z, 0, gl.RG, gl.UNSIGNED_BYTE, new Uint8Array(buffer));
      filter = gl.LINEAR;
    } else if (meta.kind === "field") {
      gl.texImage3D(gl.TEXTURE_3D, 0, gl.RG16F, X, Y, Z, 0, gl.RG, gl.HALF_FLOAT, new Uint16Array(buffer));
      filter = gl.LINEAR;
    } else if (meta.dtype === "uint16") {
      gl.texImage3D(gl.TEXTURE_3D, 0, gl.R16UI, X, Y, Z, 0, gl.RED_INTEGER, gl.UNSIGNED_SHORT, new Uint16Array(buffer));
    } else {
      gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8UI, X, Y, Z, 0, gl.RED_INTEGER, gl.UNSIGNED_BYTE, new Uint8Array(buffer));
    }
    gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, filter);
    gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, filter);
    for (const w of [gl.TEXTURE_WRAP_S, gl.TEXTURE_WRAP_T, gl.TEXTURE_WRAP_R]) {
      gl.texParameteri(gl.TEXTURE_3D, w, gl.CLAMP_TO_EDGE);
    }
    return tex;
  }

  function evict() {
    if (used <= budget) return;
    const gl = ctx();
    const done = [...entries.entries()].filter(([k, e]) => e.tex && !protect.has(k));
    done.sort((a, b) => a[1].used - b[1].used);
    for (const [k, e] of done) {
      if (used <= budget) break;
      gl.deleteTexture(e.tex);
      used -= e.bytes;
      entries.delete(k);
    }
  }

  function pump() {
    while (active < parallel && queue.length) {
      const { key, req, resolve, reject } = queue.shift();
      active++;
      const t0 = performance.now();
      const path = req.kind === "field" ? "/api/frame" : "/api/" + req.kind;
      const params = req.kind === "field" ? { field: req.field, t: req.frame, bits: req.bits } : { t: req.frame };
      if (req.level) params.level = req.level;      // a coarser grid (the first picture's)
      api.getBinary(path, params).then(({ meta, buffer }) => {
        if (!accept(meta)) { stats.stale++; throw new Error("a payload of an older version of the store"); }
        const t1 = performance.now();
        const tex = upload(meta, buffer);
        const t2 = performance.now();
        stats.loads++; stats.bytes += buffer.byteLength;
        stats.fetchMs += t1 - t0; stats.uploadMs += t2 - t1; stats.lastMs = t2 - t0;
        // the first loads' times (ms since navigation): where a first picture's time went
        if (stats.timeline.length < 16) stats.timeline.push({ key, start: t0, fetched: t1, uploaded: t2 });
        // (the occupancy's bytes kept too: the brick path reads which bricks hold the model)
        const e = { tex, bytes: buffer.byteLength, used: ++clock, meta,
          data: meta.kind === "occupancy" ? new Uint8Array(buffer) : null };
        entries.set(key, e);
        used += e.bytes;
        evict();
        resolve(e);
        onLoad(key);
      }).catch((err) => { stats.errors++; entries.delete(key); reject(err); })
        .finally(() => { active--; pump(); });
    }
  }

  // the entry's promise; queued (at the front when urgent) unless cached or loading
  function load(req, urgent) {
    const key = keyOf(req);
    const e = entries.get(key);
    if (e && e.tex) { e.used = ++clock; return Promise.resolve(e); }
    if (e && e.promise) {
      if (urgent) {       // move a waiting request to the front
        const i = queue.findIndex((q) => q.key === key);
        if (i > 0) queue.unshift(...queue.splice(i, 1));
      }
      return e.promise;
    }
    let item;
    const promise = new Promise((resolve, reject) => { item = { key, req, resolve, reject }; });
    promise.catch(() => {});
    entries.set(key, { promise });
    if (urgent) queue.unshift(item); else queue.push(item);
    pump();
    return promise;
  }

  return {
    keyOf, load, stats,
    // the texture when on the GPU, else null (and it is requested)
    get(req) {
      const e = entries.get(keyOf(req));
      if (e && e.tex) { e.used = ++clock; return e.tex; }
      load(req, true);
      return null;
    },
    has(req) { const e = entries.get(keyOf(req)); return !!(e && e.tex); },
    // the payload's description (X-Igavox-Meta) when on the GPU, else null
    metaOf(req) { const e = entries.get(keyOf(req)); return e && e.tex ? e.meta : null; },
    // the bytes of an occupancy volume on the GPU, else null
    dataOf(req) { const e = entries.get(keyOf(req)); return e && e.tex ? e.data : null; },
    // drop the volumes whose description keep(meta) refuses (the store changed)
    retain(keep) {
      for (const [k, e] of [...entries.entries()]) {
        if (e.tex && !keep(e.meta)) { ctx().deleteTexture(e.tex); used -= e.bytes; entries.delete(k); }
      }
    },
    prefetch(reqs) {
      protect = new Set(reqs.map(keyOf));
      for (const r of reqs) load(r, false);
    },
    setBudget(mb) { budget = mb * 1048576; evict(); },
    usage() { return { bytes: used, budget, textures: [...entries.values()].filter((e) => e.tex).length }; },
    onLoad(f) { onLoad = f; },
    clear() {
      for (const e of entries.values()) if (e.tex) ctx().deleteTexture(e.tex);
      entries.clear(); queue.length = 0; used = 0;
    },
  };
}
