// The brick pool: level-0 field bricks (B^3 voxels and a one-voxel apron, the bytes
// of /api/brick or of a site's brick files) in one 3D atlas texture of a fixed
// number of slots (the GPU budget), least recently used slots reused, and the page
// table of the frame drawn: per brick of the grid which slot holds it, or that it
// is empty, or that the coarse whole-frame level stands in (docs/viewer.md, Bricks
// and the page table). The shader samples through the page table (shader.js).
// Which bricks to fetch (what is on screen) is visible.js's; when, viewer.js's.

const STATE_COARSE = 0, STATE_ATLAS = 1, STATE_EMPTY = 2;

// glOr: the context or a function returning it; api: the data source (getBinary);
// size: B; counts: bricks per axis [z, y, x] of level 0; levels: {level: counts} of
// the levels bricks are fetched of (default {0: counts}; a level-L brick is B voxels
// of that level's grid, in the same slot size); budgetBytes: the atlas' bytes at most;
// bits: 8 (RG8 texels, 2 bytes) or 16 (RG16F, 4 bytes); accept(meta) as volume.js's
export function createBrickPool(glOr, api, { size, counts, levels = null, budgetBytes, bits = 8, parallel = 6, accept = () => true }) {
  const ctx = typeof glOr === "function" ? glOr : () => glOr;
  const S = size + 2;                                  // a slot's edge in texels
  const texel = bits === 8 ? 2 : 4;
  const brickBytes = S * S * S * texel;
  const grids = levels || { 0: counts };
  const dims = (level) => grids[level];
  const nOf = (level) => grids[level][0] * grids[level][1] * grids[level][2];
  let atlas = null, grid = null;                       // slots per axis [x, y, z]
  let nSlots = 0;
  const slotKey = [], slotUsed = [];                   // per slot: the brick's key, its last use
  const resident = new Map();                          // key -> slot
  const inflight = new Map();                          // key -> promise
  let queue = [], protect = new Set(), active = 0, clock = 0, version = 0;
  let onLoad = () => {};
  const stats = { loads: 0, bytes: 0, requests: 0, errors: 0, stale: 0, evictions: 0, uploadMs: 0 };
  const pages = {};       // level -> {key, version, tex, data}
  for (const l of Object.keys(grids)) pages[l] = { key: null, version: -1, tex: null, data: new Uint8Array(nOf(l) * 4) };

  const keyOf = (field, frame, flat, level = 0) => `${field}/${bits}/${level}/${frame}/${flat}`;

  // the slot grid within the budget and the largest 3D texture: the most slots
  function layout(gl) {
    const n = Math.floor(budgetBytes / brickBytes);
    const most = Math.floor(gl.getParameter(gl.MAX_3D_TEXTURE_SIZE) / S);
    let best = [0, 0, 0], got = 0;
    for (let gx = 1; gx <= Math.min(most, n); gx++) {
      const gy = Math.min(most, Math.floor(n / gx)), gz = Math.min(most, Math.floor(n / (gx * gy)));
      if (gx * gy * gz > got) { got = gx * gy * gz; best = [gx, gy, gz]; }
    }
    return best;
  }

  function ensureAtlas() {
    if (atlas || grid) return nSlots > 0;
    const gl = ctx();
    grid = layout(gl);
    nSlots = grid[0] * grid[1] * grid[2];
    if (!nSlots) return false;
    atlas = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_3D, atlas);
    gl.texStorage3D(gl.TEXTURE_3D, 1, bits === 8 ? gl.RG8 : gl.RG16F, grid[0] * S, grid[1] * S, grid[2] * S);
    for (const [p, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
      [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_R, gl.CLAMP_TO_EDGE]]) {
      gl.texParameteri(gl.TEXTURE_3D, p, v);
    }
    for (let i = 0; i < nSlots; i++) { slotKey.push(null); slotUsed.push(0); }
    return true;
  }

  // a free slot, else the least recently used one not protected (-1: none)
  function takeSlot() {
    let best = -1;
    for (let i = 0; i < nSlots; i++) {
      const k = slotKey[i];
      if (k === null) return i;
      if (!protect.has(k) && (best < 0 || slotUsed[i] < slotUsed[best])) best = i;
    }
    if (best >= 0) { resident.delete(slotKey[best]); slotKey[best] = null; stats.evictions++; }
    return best;
  }

  function upload(key, meta, buffer) {
    if (!ensureAtlas()) return false;
    const slot = takeSlot();
    if (slot < 0) return false;
    const gl = ctx(), t0 = performance.now();
    const sx = slot % grid[0], sy = Math.floor(slot / grid[0]) % grid[1], sz = Math.floor(slot / (grid[0] * grid[1]));
    gl.bindTexture(gl.TEXTURE_3D, atlas);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    const data = bits === 8 ? new Uint8Array(buffer) : new Uint16Array(buffer);
    gl.texSubImage3D(gl.TEXTURE_3D, 0, sx * S, sy * S, sz * S, S, S, S, gl.RG,
      bits === 8 ? gl.UNSIGNED_BYTE : gl.HALF_FLOAT, data);
    stats.uploadMs += performance.now() - t0;
    slotKey[slot] = key; slotUsed[slot] = ++clock;
    resident.set(key, slot);
    version++;
    return true;
  }

  function pump() {
    while (active < parallel && queue.length) {
      const r = queue.shift();
      if (resident.has(r.key) || inflight.has(r.key)) continue;
      active++; stats.requests++;
      const [bz, by, bx] = r.b;
      const p = api.getBinary("/api/brick", { field: r.field, t: r.frame, bits, level: r.level, size, b: `${bz},${by},${bx}` })
        .then(({ meta, buffer }) => {
          if (!accept(meta)) { stats.stale++; return; }
          if (buffer.byteLength !== brickBytes) throw new Error(`a brick of ${buffer.byteLength} bytes, not ${brickBytes}`);
          stats.loads++; stats.bytes += buffer.byteLength;
          if (upload(r.key, meta, buffer)) onLoad(r.key);
        })
        .catch(() => { stats.errors++; })
        .finally(() => { inflight.delete(r.key); active--; pump(); });
      inflight.set(r.key, p);
    }
  }

  const flatOf = (b, level = 0) => { const [, ny, nx] = dims(level); return (b[0] * ny + b[1]) * nx + b[2]; };
  const keyOfItem = (field, { frame, b, level = 0 }) => keyOf(field, frame, flatOf(b, level), level);

  return {
    size, counts, keyOf, stats, flatOf,
    // the slots the budget gives (0 before the first brick arrives: the atlas is made then)
    get slots() { if (!grid) ensureAtlas(); return nSlots; },
    // Fetch these bricks (items {frame, b: [z, y, x], level (0)}, the most wanted first): the
    // waiting queue is replaced, and bricks not among them are no longer protected
    // from eviction. At most as many as the atlas has slots are wanted; the count.
    want(field, items) {
      const keep = items.slice(0, this.slots);
      const reqs = keep.map((it) => ({ key: keyOfItem(field, it), field, frame: it.frame, b: it.b, level: it.level || 0 }));
      protect = new Set(reqs.map((r) => r.key));
      queue = reqs.filter((r) => !resident.has(r.key) && !inflight.has(r.key));
      for (const k of protect) { const s = resident.get(k); if (s !== undefined) slotUsed[s] = ++clock; }
      pump();
      return keep.length;
    },
    // how many of these bricks (items as want's; the first `slots` only, unless all)
    // are not in the atlas
    missing(field, items, all = false) {
      let n = 0;
      for (const it of all ? items : items.slice(0, this.slots)) if (!resident.has(keyOfItem(field, it))) n++;
      return n;
    },
    has: (field, frame, b, level = 0) => resident.has(keyOf(field, frame, flatOf(b, level), level)),
    // The page table of a frame at a level: an RGBA8UI texture of nx x ny x nz texels,
    // (slot x, y, z, state): state 1 the slot holds the brick, 2 the brick is empty
    // (occupied: a Uint8Array of its bricks, 0 where no model voxel is in it or its
    // apron; null: none is said empty), 0 a coarser level stands in. Made again only
    // when the frame or the atlas changed.
    pageTable(field, frame, occupied, level = 0) {
      const gl = ctx();
      const id = `${field}/${bits}/${frame}`;
      const pg = pages[level], [nz, ny, nx] = dims(level), nBricks = nOf(level);
      if (pg.key === id && pg.version === version && pg.tex) return pg.tex;
      const d = pg.data;
      for (let f = 0; f < nBricks; f++) {
        const o = 4 * f;
        const s = resident.get(keyOf(field, frame, f, level));
        if (occupied && !occupied[f]) { d[o] = d[o + 1] = d[o + 2] = 0; d[o + 3] = STATE_EMPTY; } else if (s === undefined) {
          d[o] = d[o + 1] = d[o + 2] = 0; d[o + 3] = STATE_COARSE;
        } else {
          d[o] = s % grid[0]; d[o + 1] = Math.floor(s / grid[0]) % grid[1]; d[o + 2] = Math.floor(s / (grid[0] * grid[1]));
          d[o + 3] = STATE_ATLAS; slotUsed[s] = ++clock;
        }
      }
      if (!pg.tex) {
        pg.tex = gl.createTexture();
        gl.bindTexture(gl.TEXTURE_3D, pg.tex);
        gl.texStorage3D(gl.TEXTURE_3D, 1, gl.RGBA8UI, nx, ny, nz);
        gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
        gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      }
      gl.bindTexture(gl.TEXTURE_3D, pg.tex);
      gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
      gl.texSubImage3D(gl.TEXTURE_3D, 0, 0, 0, 0, nx, ny, nz, gl.RGBA_INTEGER, gl.UNSIGNED_BYTE, d);
      pg.key = id; pg.version = version;
      return pg.tex;
    },
    get atlas() { return atlas; },
    // bricks uploaded so far (a picture drawn before the last one may be refined)
    get version() { return version; },
    get pending() { return queue.length + inflight.size; },
    usage() {
      return { bytes: nSlots * brickBytes, budget: budgetBytes, slots: nSlots, resident: resident.size,
        brickBytes, pageBytes: Object.keys(grids).reduce((a, l) => a + nOf(l) * 4, 0) };
    },
    onLoad(f) { onLoad = f; },
    // forget every brick (the store changed)
    clear() { resident.clear(); queue = []; protect = new Set(); slotKey.fill(null); version++; },
    destroy() {
      const gl = ctx();
      if (atlas) gl.deleteTexture(atlas);
      for (const pg of Object.values(pages)) { if (pg.tex) gl.deleteTexture(pg.tex); pg.tex = null; }
      atlas = null; resident.clear(); queue = [];
    },
  };
}
