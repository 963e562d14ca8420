// The viewer's core: the startup, the view spec and the animation loop. It composes
// the picture (picture.js), the playback (playback.js), the volume cache (volume.js),
// the tables (tf.js) and the panel with its bindings (panel.js, bind.js).
// startViewer(el, api, options) builds it inside el; the same code runs in the page
// of `igavox view` (main.js, api: HTTP) and in the Jupyter widget (widget.js, api:
// widget messages).

import { createBinding } from "./bind.js";
import { createBrickView, planBricks } from "./brickview.js";
import { buildPanel, makeCanvas } from "./panel.js";
import { createPicture, fallbackRequests, prepare, previewRequests, volumeRequests } from "./picture.js";
import { createPlayback } from "./playback.js";
import { createProbes } from "./probe.js";
import { createRefiner } from "./refine.js";
import { createRaycaster } from "./shader.js";
import { createTransferFunction } from "./tf.js";
import { createVolumeCache } from "./volume.js";

const clone = (o) => JSON.parse(JSON.stringify(o));

export async function startViewer(el, api, options = {}) {
  const opts = { width: 0, height: 0, bits: 8, budgetMB: 1024, ahead: 8, ...options };
  // the brick atlas' share of the GPU budget (the brick path only; the volume cache has the rest)
  const brickMB = opts.brickMB || Math.min(256, opts.budgetMB / 4);
  // Startup order (the first picture as early as a software rasterizer allows): the
  // metadata and the view are asked for at once, the tables as soon as the view is
  // known; then the WebGL context, the first frame's volumes (the preview's only: the
  // field and the occupancy), the shader, and a one-pixel draw with stand-in volumes
  // that makes the GPU side build its pipeline while they travel; the controls last.
  // Prefetching waits for the preview, so that nothing else competes with it.
  const marks = { start: performance.now() };      // ms since navigation (performance.now)
  const canvas = makeCanvas(el, opts);
  const metaP = api.get("/api/meta").then((r) => { marks.meta = performance.now(); return r.json; });
  metaP.catch(() => {});
  const spec = opts.spec ? clone(opts.spec)
    : (await api.get("/api/view", { width: canvas.width, height: canvas.height })).json;
  marks.view = performance.now();
  // the metadata may come after the view: a coarse preview field only for a grid
  // large enough that it matters (the server's preview_level; a 256R frame: 34 MB -> 4 MB)
  // (the brick path: the first picture from the coarse level every frame is drawn from)
  let previewDiv = 1, plan = null;
  const gridP = metaP.then((m) => {
    plan = planBricks(m, opts);
    previewDiv = opts.previewDiv || (1 << (plan ? plan.level : (m.preview_level || 0)));
  });
  gridP.catch(() => {});
  const tfAnswer = api.send("/api/tf", spec);
  tfAnswer.catch(() => {});
  let gl = null;
  const follow = { accept: () => true };        // compose() follows the store from here on
  const cache = createVolumeCache(() => gl, api, { budgetMB: opts.budgetMB, accept: (m) => follow.accept(m) });
  gl = canvas.getContext("webgl2", { preserveDrawingBuffer: true, antialias: false,
    alpha: false, depth: false, premultipliedAlpha: false });
  if (!gl) throw new Error("this browser has no WebGL2");
  marks.context = performance.now();
  // the first frame's volumes now, the field first; they travel while the shader is
  // linked and its pipeline built (the context first: a body arrives only as fast as
  // the page's thread takes it, and the context blocks that thread)
  await gridP.catch(() => {});
  for (const q of previewRequests(spec, spec.frame, opts.bits, previewDiv)) cache.load(q, true);
  const rc = createRaycaster(gl, { shading: !!(spec.shading && spec.shading.enabled) || spec.mode === "iso" });
  marks.shader = performance.now();
  const tf = createTransferFunction(gl, api);
  const tfFirst = tf.update(spec, tfAnswer);
  tfFirst.catch(() => {});
  const prepared = prepare(gl, canvas, rc, tf, spec, marks);
  const meta = await metaP;
  // opts.fallback: frames whose full field has not come yet are drawn (and played) from
  // a coarser level (the site's, or the server's 1 and 2), refined when it comes
  const levels = [];
  if (opts.fallback) for (let l = 1; l < (meta.field_levels || 3); l++) levels.push(l);
  let bricks = null;
  if (plan) {
    cache.setBudget(opts.budgetMB - brickMB);
    bricks = createBrickView(gl, api, cache, meta, plan, { budgetBytes: brickMB * 1048576, bits: opts.bits,
      accept: (m) => follow.accept(m) });
  }
  const picture = createPicture(gl, { canvas, rc, tf, cache, meta, marks, prepared, previewDiv, levels, bricks });
  return compose(el, api, opts, { spec, tfFirst, meta, canvas, gl, cache, tf, picture, marks, previewDiv, follow, levels, bricks });
}

// The running viewer: the live spec, its edits and listeners, the tables' state, the
// animation loop, and the calls the controls, the widget and the tests make.
function compose(el, api, opts, parts) {
  const { meta, canvas, gl, cache, tf, picture, marks, bricks } = parts;
  let spec = parts.spec, bits = opts.bits, dirty = true, tfReady = false, error = null;
  let coarse = false;      // the picture on the canvas is a reduced one, to be refined
  const refiner = createRefiner({ enabled: opts.refine !== false });
  const listeners = [];
  const panel = buildPanel(el, meta, canvas);
  const levels = parts.levels || [];
  // the coarse level fetched ahead when falling back: the first picture's, else level 1
  const ahead = levels.length ? Math.max(Math.log2(parts.previewDiv || 1), levels[0]) : 0;
  const has = (q) => cache.has(q);
  // the whole-frame volumes a frame is drawn from: on the brick path its coarse ones
  const bricked = () => !!bricks && bricks.active(spec);
  const frameRequests = (frame) => (bricked() ? bricks.requests(spec, frame, bits) : volumeRequests(spec, frame, bits));
  // (none for a frame whose full volumes are there already)
  const coarseOf = (frame) => (ahead && !bricked() && !volumeRequests(spec, frame, bits).every(has)
    ? previewRequests(spec, frame, bits, 1 << ahead) : []);
  const playback = createPlayback(meta, {
    spec: () => spec,
    show: (frame) => setFrame(frame),
    ready: (frame) => frameRequests(frame).every(has)
      || (!bricked() && levels.length > 0 && !!fallbackRequests(spec, frame, bits, levels, has)),
    fetch: (frame) => [...frameRequests(frame), ...coarseOf(frame)].forEach((q) => cache.load(q, true)),
    changed: () => ui.sync(spec),
  });

  async function refreshTF(pending) {
    tfReady = false;
    try {
      const r = await (pending || tf.update(spec));
      if (!r) return;          // a later request's answer supersedes this one
      marks.tf = marks.tf || performance.now();
      // (the isosurface's colours are the field's too, unless another field colours it)
      const bar = spec.mode === "field" || (spec.mode === "iso" && !(spec.iso && spec.iso.color_field));
      tf.drawColorbar(panel.colorbar, bar && spec.colorbar !== false ? r : null);
      tfReady = true; error = null;
    } catch (e) { error = e.message; ui.status(e.message); }
    dirty = true;
  }

  function setSpec(next, { tables = true, pending = null } = {}) {
    spec = clone(next);
    ui.sync(spec, true);      // a new spec overwrites what the text boxes hold
    if (tables) refreshTF(pending);
    dirty = true; refiner.changed(performance.now());
    for (const f of listeners) f(spec);
  }
  // change part of the spec: fn(spec) edits a copy in place
  function edit(fn, opts2) { const s = clone(spec); fn(s); setSpec(s, opts2); }

  function setFrame(i) {
    const frame = playback.nearest(i);
    if (frame === null) return;
    spec.frame = frame; dirty = true; refiner.changed(performance.now());
    ui.sync(spec);
    for (const f of listeners) f(spec);
  }

  // The store may change under the viewer (frames written, a new grid): the metadata is
  // asked for again every few seconds, and at once when a payload of a newer version
  // (its generation) arrives; then the volumes that no longer fit are dropped, and
  // the tables and the picture made again, so that metadata and volumes agree.
  let metaAsked = null;
  function followStore() {
    if (metaAsked) return;
    metaAsked = api.get("/api/meta").then(({ json: m }) => {
      if (m.generation === meta.generation) return;
      Object.assign(meta, m);
      cache.retain(fits);
      if (bricks) bricks.clear();
      panel.controls.frame.max = Math.max(0, meta.n_frames - 1);
      ui.status("");
      refreshTF();
    }).catch((e) => { ui.status(e.message); })
      .finally(() => { metaAsked = null; });
  }
  // a payload's description (its version, the frame's identity, the field's range)
  // fits the metadata drawn with
  function fits(m) {
    if (m.generation === undefined || m.generation === meta.generation) return true;
    if (m.generation > meta.generation) { followStore(); return true; }
    if ((meta.frame_ids || [])[m.frame] !== m.identity) return false;
    const f = m.kind === "field" && meta.fields.find((x) => x.name === m.field);
    return m.kind !== "field" || (!!f && f.min === m.range[0] && f.max === m.range[1]);
  }
  parts.follow.accept = fits;
  const polling = setInterval(followStore, opts.followMs || 2000);

  const drawNow = (scale = 1) => tfReady && picture.draw(spec, bits, scale);
  // the brick atlas' version when the last picture was drawn
  let drawnBricks = -1, drawsSeen = -1, lastBrickDraw = -1e9;
  opts.brickRedrawMs = opts.brickRedrawMs ?? 1500;
  // the last picture lacked level-1 bricks that are all in now
  const level1Done = () => picture.bricksMissing1 > 0 && bricks.complete1(spec, spec.frame, ...picture.size());
  function tick(now) {
    playback.tick(now);
    if (!picture.previewPending()) {
      // falling back: the coarse volumes of the frames ahead first, then their full ones
      const next = playback.ahead(opts.ahead);
      cache.prefetch([...next.flatMap(coarseOf), ...next.flatMap(frameRequests)]);
      // the brick path: at rest, the current frame's visible bricks; playing, those of
      // the frames ahead when they all fit in the atlas (else the coarse level plays)
      const [W, H] = picture.size();
      if (bricked() && playback.playing) bricks.want(spec, next, W, H, { fit: true });
      else if (bricked() && refiner.resting(now)) bricks.want(spec, [spec.frame], W, H);
    }
    if (dirty) {
      // reduced while the view changes or playback would miss its rate (refine.js)
      const sc = refiner.scale(now, playback.playing ? 1000 / (spec.fps * playback.speed) : undefined, picture.size());
      if (drawNow(sc)) {
        dirty = false; coarse = sc > 1 || picture.drawnDiv > 1;
        if (picture.lastMs !== null) refiner.drew(sc, picture.lastMs);
      }
    } else if (coarse && !playback.playing && refiner.resting(now) && picture.fullReady(spec, bits) && drawNow(1)) {
      coarse = false;
      refiner.drew(1, picture.lastMs);
    } else if (coarse && bricked() && !playback.playing && refiner.resting(now) && bricks.pool.version !== drawnBricks
      && (now - lastBrickDraw > Math.max(opts.brickRedrawMs, 4 * (picture.lastMs || 0)) || level1Done(now)) && drawNow(1)) {
      // bricks arriving: the picture refines as they come, at most every brickRedrawMs
      // and at most a fifth of the time drawing (a draw holds up the page's thread,
      // which takes the bricks' answers); and at once when the intermediate level is
      // complete
      coarse = picture.drawnDiv > 1;
      lastBrickDraw = now;
      refiner.drew(1, picture.lastMs);
    }
    if (bricks && picture.drawCount !== drawsSeen) { drawsSeen = picture.drawCount; drawnBricks = bricks.pool.version; }
    ui.readout(cache);
    raf = requestAnimationFrame(tick);
  }

  const state = {          // read only: the parts' state, for the overlay, tests and benchmarks
    marks, t0: marks.start, previewDiv: parts.previewDiv,
    get frame() { return spec.frame; },
    get bits() { return bits; },
    get dirty() { return dirty; },
    get coarse() { return coarse; },
    get drawnScale() { return picture.drawnScale; },
    get drawnDiv() { return picture.drawnDiv; },
    // the brick path: its plan ({size, level, counts}) or null, and the visible
    // bricks missing from the last picture
    get bricks() { return bricks ? { size: bricks.size, level: bricks.level, counts: bricks.counts } : null; },
    get bricksMissing() { return picture.bricksMissing; },
    get refineEstimateMs() { return refiner.estimate; },
    get tfReady() { return tfReady; },
    get error() { return error; },
    get playing() { return playback.playing; },
    get speed() { return playback.speed; },
    get stalls() { return playback.stalls; },
    get drawn() { return picture.drawn; },
    get drawCount() { return picture.drawCount; },
    get drawMs() { return picture.drawMs; },
    get fps() { return picture.fps; },
    get firstFrameMs() { return picture.firstFrameMs; },
    get firstPreviewMs() { return picture.firstPreviewMs; },
  };
  const viewer = {
    meta, api, canvas, gl, state, cache, bricks,
    // GPU bytes in use: the volume cache's and the brick atlas'
    usage() {
      const u = cache.usage(), b = bricks ? bricks.usage() : { bytes: 0, budget: 0 };
      return { bytes: u.bytes + b.bytes, budget: u.budget + b.budget, volumes: u, bricks: bricks ? b : null };
    },
    get spec() { return clone(spec); },
    setSpec, edit, setFrame,
    step: playback.step, play: playback.play, pause: playback.pause, setSpeed: playback.setSpeed,
    toggle() { playback.playing ? viewer.pause() : viewer.play(); },
    setBits(b) { bits = b; if (bricks) bricks.setBits(b); dirty = true; },
    setRefine(on) { refiner.setEnabled(on); dirty = true; },
    // the picture's full size in pixels (a reduced picture shrinks the drawing buffer)
    get size() { return picture.size(); },
    // a new canvas size (CSS and pixels), drawn from the next picture on
    resize(W, H) { canvas.style.width = W + "px"; canvas.style.height = H + "px"; picture.resize(W, H); dirty = true; },
    onChange(f) { listeners.push(f); },
    redraw() { dirty = true; },
    // resolves once the current state is drawn
    whenDrawn() {
      return new Promise((resolve) => {
        const check = () => (!dirty && !coarse && picture.drawn === spec.frame) ? resolve(picture.drawCount) : setTimeout(check, 20);
        check();
      });
    },
    pixels: picture.pixels,
    screenshot() {
      const a = document.createElement("a");
      a.href = canvas.toDataURL("image/png");
      a.download = `${meta.name.replace(/\.zarr$/, "")}-frame${String(spec.frame).padStart(4, "0")}.png`;
      a.click();
    },
    // the tables' last answer: table (256 x 4 RGBA), vmin, vmax, the resolved view
    tables: () => tf.current(),
    // the spec validated and resolved by the server (its tables' answer), changing nothing there
    async resolvedSpec() {
      const s = clone(spec);
      s.size = picture.size();
      return (await api.send("/api/tf", s)).json.view;
    },
    // the current view becomes what new tabs open with (PUT /api/view)
    async makeDefault() {
      const s = clone(spec);
      s.size = picture.size();
      return (await api.send("/api/view", s, "PUT")).json;
    },
    async saveView() {      // validated and normalized by the server: igavox render --view reads it
      const r = await viewer.resolvedSpec();
      const a = document.createElement("a");
      a.href = URL.createObjectURL(new Blob([JSON.stringify(r, null, 2) + "\n"], { type: "application/json" }));
      a.download = "view.json";
      a.click();
      return r;
    },
    async resetView() {
      setSpec((await api.get("/api/view/default", { width: picture.size()[0], height: picture.size()[1] })).json);
    },
    async resetCamera() {   // the default view's camera, the rest kept
      const d = (await api.get("/api/view/default", { width: picture.size()[0], height: picture.size()[1] })).json;
      edit((s) => { s.camera = d.camera; }, { tables: false });
    },
    msPerFrame: picture.msPerFrame,
  };
  const ui = createBinding(panel, viewer, meta, opts);
  // hover readout, pinned probes, charts (they ask the server: none in a published site)
  const features = api.features || {};
  viewer.features = features;
  viewer.probes = features.probes === false ? null : createProbes(viewer, panel);
  // the preview as soon as its last volume is on the GPU, not at the next animation
  // frame (which a busy page thread delays)
  cache.onLoad(() => { if (picture.previewPending() && dirty) drawNow(); });
  setSpec(spec, { pending: parts.tfFirst });
  let raf = requestAnimationFrame(tick);
  viewer.followStore = followStore;
  viewer.destroy = () => { cancelAnimationFrame(raf); clearInterval(polling); cache.clear(); if (bricks) bricks.destroy(); ui.destroy(); };
  return viewer;
}
