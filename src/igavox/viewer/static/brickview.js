// The brick path of a large grid (docs/viewer.md, Bricks and the page table): a
// frame is drawn from its coarse whole-frame field (always fetched, as the first
// picture's) and the level-0 bricks of what is on screen that are in the atlas
// (bricks.js; which ones: visible.js). planBricks decides whether a store takes it.

import { createBrickPool } from "./bricks.js";
import { previewRequests } from "./picture.js";
import { occupiedBricks, visibleBricks } from "./visible.js";

// the coarse whole-frame level's largest edge, in voxels, the level is chosen for
const COARSE_EDGE = 160;

// {size, level, counts, inter} of the brick path, or null for whole frames: a source
// that serves bricks (meta.bricks) and a grid of at least meta.bricks.min_edge voxels
// on its shortest axis, or opts.bricks true (false: never); opts.brickSize one of the
// sizes the source has; the coarse level the finest (>= 1) whose largest edge is at
// most COARSE_EDGE, within the levels the source has (opts.coarseLevel overrides);
// inter: 1 when level-1 bricks stand between a coarse level of 2 and level 0 (the
// source has them; opts.intermediate false: never), else 0
export function planBricks(meta, opts = {}) {
  const b = meta.bricks, shape = meta.array_shape;
  if (!b || opts.bricks === false) return null;
  if (opts.bricks !== true && Math.min(...shape) < b.min_edge) return null;
  const sizes = b.sizes || [b.size];
  const size = opts.brickSize && sizes.includes(opts.brickSize) ? opts.brickSize : b.size;
  const most = (meta.field_levels || 3) - 1;
  if (most < 1) return null;
  const want = Math.ceil(Math.log2(Math.max(...shape) / COARSE_EDGE));
  const level = Math.max(1, Math.min(most, opts.coarseLevel || want));
  const inter = level >= 2 && opts.intermediate !== false && (b.levels || [0]).includes(1) ? 1 : 0;
  return { size, level, inter, counts: shape.map((n) => Math.ceil(n / size)) };
}

// cache: the volume cache (the coarse frames and the occupancy come from it)
export function createBrickView(gl, api, cache, meta, plan, { budgetBytes, bits, accept }) {
  const { size, level, counts, inter } = plan;
  const div = 1 << level;
  // the level-1 brick grid: B voxels of the grid coarser by 2
  const counts1 = meta.array_shape.map((n) => Math.ceil(Math.ceil(n / 2) / size));
  const make = (b) => createBrickPool(gl, api, { size, counts, budgetBytes, bits: b, accept,
    levels: inter ? { 0: counts, 1: counts1 } : null });
  let pool = make(bits), poolBits = bits;
  const occ = new Map();          // frame identity and level -> occupied bricks
  const vis = new Map();          // a view's key -> {o, list}
  let wanted = null;
  const done = { list: null, version: -1, field: null, pool: null, value: false };

  function occupied(frame, lv = 0) {
    const q = { kind: "occupancy", frame }, m = cache.metaOf(q), data = cache.dataOf(q);
    if (!m || !data) return null;
    const key = `${frame}/${m.identity}/${m.generation}/${lv}`;
    if (!occ.has(key)) {
      if (occ.size > 64) occ.delete(occ.keys().next().value);
      occ.set(key, occupiedBricks(data, m.shape, m.block || meta.occupancy_block, size << lv, lv ? counts1 : counts));
    }
    return occ.get(key);
  }

  // the bricks [z, y, x] frame's view on a W x H picture needs, nearest first (null:
  // its occupancy is not here yet)
  function visible(spec, frame, W, H, lv = 0) {
    const o = occupied(frame, lv);
    if (!o) return null;
    const key = JSON.stringify([spec.camera, spec.planes, spec.volume, frame, W, H, lv]);
    let v = vis.get(key);
    if (!v || v.o !== o) {
      if (vis.size >= 64) vis.delete(vis.keys().next().value);
      v = { o, list: visibleBricks(spec, meta, size << lv, lv ? counts1 : counts, o, W, H) };
      vis.set(key, v);
    }
    return v.list;
  }

  const items = (frame, list, lv = 0) => list.map((b) => ({ frame, b, level: lv }));
  // a frame's wanted bricks: its level-1 ones first (an eighth of the bytes, the
  // picture twice as fine as the coarse level's soon), then level 0 (null: the
  // occupancy is not here yet)
  function wantedOf(spec, frame, W, H) {
    const l0 = visible(spec, frame, W, H);
    if (!l0) return null;
    return inter ? [...items(frame, visible(spec, frame, W, H, 1), 1), ...items(frame, l0)] : items(frame, l0);
  }

  return {
    size, level, div, counts, inter,
    get pool() { return pool; },
    // the spec draws a field (the label view draws none)
    active: (spec) => spec.mode !== "labels" && !!spec.field,
    // the whole-frame volumes a frame is drawn with: the coarse field, the occupancy
    // (and the labels, the colour field as the first picture's)
    requests: (spec, frame, b) => previewRequests(spec, frame, b, div),
    setBits(b) { if (b !== poolBits) { pool.destroy(); pool = make(b); poolBits = b; wanted = null; } },
    // Fetch the bricks these frames' views need, the first frame's first; with fit,
    // only when all of them fit in the atlas at once (else none: they would evict
    // each other). Asked again only when what is wanted changed.
    want(spec, frames, W, H, { fit = false } = {}) {
      if (!this.active(spec)) return;
      const all = [];
      let known = 0;
      for (const f of frames) { const l = wantedOf(spec, f, W, H); if (l) { known++; all.push(...l); } }
      const key = JSON.stringify([spec.field, frames, known, W, H, spec.camera, spec.planes, spec.volume, fit]);
      if (wanted === key) return;
      wanted = key;
      pool.want(spec.field, fit && all.length > pool.slots ? [] : all);
    },
    // the page table and the atlas of frame's view, and how many of its visible bricks
    // are not in the atlas (a view larger than the atlas always misses some); null
    // before the occupancy is here
    textures(spec, frame, W, H) {
      const o = occupied(frame), l = visible(spec, frame, W, H);
      if (!o || !l) return null;
      const out = { uPages: pool.pageTable(spec.field, frame, o), uAtlas: pool.atlas,
        missing: pool.missing(spec.field, items(frame, l), true), visible: l.length };
      if (inter) {
        // (level 1: no brick is said empty there, the level-0 table says it exactly)
        out.uPages1 = pool.pageTable(spec.field, frame, null, 1);
        out.missing1 = pool.missing(spec.field, items(frame, visible(spec, frame, W, H, 1), 1), true);
      }
      return out;
    },
    // every visible brick of the frame the atlas can hold (the nearest) is in it
    complete(spec, frame, W, H) {
      const l = visible(spec, frame, W, H);
      if (!l) return false;
      // (asked every animation frame while refining: answered again only when the
      // view or the atlas changed; the wanted bricks of both levels, within the atlas)
      if (done.list !== l || done.version !== pool.version || done.field !== spec.field || done.pool !== pool) {
        Object.assign(done, { list: l, version: pool.version, field: spec.field, pool,
          value: pool.missing(spec.field, wantedOf(spec, frame, W, H)) === 0 });
      }
      return done.value;
    },
    // every visible level-1 brick is in the atlas (false without the level)
    complete1(spec, frame, W, H) {
      const l = inter ? visible(spec, frame, W, H, 1) : null;
      return !!l && pool.missing(spec.field, items(frame, l, 1)) === 0;
    },
    usage: () => pool.usage(),
    clear() { pool.clear(); occ.clear(); vis.clear(); wanted = null; },
    destroy() { pool.destroy(); },
  };
}
