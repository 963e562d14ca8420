// The viewer: state (the view spec, the playhead), drawing, playback, prefetch.
// startViewer(el, api, options) builds it inside el; the same code runs in the
// page of `igavox view` (api: HTTP) and in the Jupyter widget (api: messages).

import { basis } from "./camera.js";
import { createRaycaster } from "./shader.js";
import { createTransferFunction } from "./tf.js";
import { createVolumeCache } from "./volume.js";
import { buildUI, makeCanvas } from "./ui.js";

function dummy3D(gl, integer) {
  const t = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_3D, t);
  if (integer) gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8UI, 1, 1, 1, 0, gl.RED_INTEGER, gl.UNSIGNED_BYTE, new Uint8Array([integer === 2 ? 1 : 0]));
  else gl.texImage3D(gl.TEXTURE_3D, 0, gl.RG8, 1, 1, 1, 0, gl.RG, gl.UNSIGNED_BYTE, new Uint8Array([0, 0]));
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  return t;
}

const clone = (o) => JSON.parse(JSON.stringify(o));

export function frameList(spec, meta) {
  const fr = spec.frames || {};
  const stop = fr.stop == null ? meta.n_frames : Math.min(fr.stop, meta.n_frames);
  const out = [];
  for (let i = fr.start || 0; i < stop; i += Math.max(1, fr.stride || 1)) if (meta.done[i]) out.push(i);
  return out;
}

function dummyVolume(gl) {      // an empty field volume sampled like a real one (RG8, linear)
  const t = dummy3D(gl, 0);
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
  return t;
}

export async function startViewer(el, api, options = {}) {
  const opts = { width: 0, height: 0, bits: 8, budgetMB: 1024, ahead: 8, ...options };
  // Startup order (the first picture as early as a software rasterizer allows): the
  // metadata and the view are asked for at once, the tables as soon as the view is
  // known; then the WebGL context, the first frame's volumes (the preview's only: the
  // field and the occupancy), the shader, and a one-pixel draw with stand-in volumes
  // that makes the GPU side build its pipeline while they travel; the controls last.
  // Prefetching waits for the preview, so that nothing else competes with it.
  const marks = { start: performance.now() };      // ms since navigation (performance.now)
  const canvas = makeCanvas(el, opts);
  const size = () => [canvas.width, canvas.height];
  const metaP = api.get("/api/meta").then((r) => { marks.meta = performance.now(); return r.json; });
  metaP.catch(() => {});
  let spec = opts.spec ? clone(opts.spec)
    : (await api.get("/api/view", { width: canvas.width, height: canvas.height })).json;
  marks.view = performance.now();
  const st = {
    playing: false, speed: 1, bits: opts.bits, frame: spec.frame, lastAdvance: 0,
    drawn: null, drawCount: 0, drawMs: [], fps: 0, frameTimes: [], stalls: 0,
    firstFrameMs: null, firstPreviewMs: null, t0: marks.start, marks, dirty: true, tfReady: false, error: null,
    previewDiv: 1,
  };
  // the metadata may come after the view: a coarse preview field only for a grid
  // large enough that it matters (the server's preview_level; a 256R frame: 34 MB -> 4 MB)
  const gridP = metaP.then((m) => {
    st.previewDiv = opts.previewDiv || (1 << (m.preview_level || 0));
  });
  gridP.catch(() => {});
  const tfAnswer = api.send("/api/tf", spec);
  tfAnswer.catch(() => {});
  let gl = null;
  const cache = createVolumeCache(() => gl, api, { budgetMB: opts.budgetMB });
  const reqs = (frame) => {
    const r = [{ kind: "labels", frame }, { kind: "occupancy", frame }];
    if (spec.mode === "field" && spec.field) r.push({ kind: "field", field: spec.field, frame, bits: st.bits });
    return r;
  };
  // what a preview needs: the field on the grid coarser by PREVIEW_DIV per axis (an
  // eighth of the bytes to send and upload) and the occupancy (3 kB), or the labels
  // too where the picture shows them
  const previewReqs = (frame) => {
    const r = reqs(frame);
    const labels = spec.mode !== "field" || !spec.field || (spec.labels.hidden || []).length > 0;
    return (labels ? r : r.filter((q) => q.kind !== "labels"))
      .map((q) => q.kind === "field" && st.previewDiv > 1 ? { ...q, level: Math.log2(st.previewDiv) } : q);
  };
  gl = canvas.getContext("webgl2", { preserveDrawingBuffer: true, antialias: false,
    alpha: false, depth: false, premultipliedAlpha: false });
  if (!gl) throw new Error("this browser has no WebGL2");
  marks.context = performance.now();
  // the first frame's volumes now, the field first; they travel while the shader is
  // linked and its pipeline built (the context first: a body arrives only as fast as
  // the page's thread takes it, and the context blocks that thread)
  await gridP.catch(() => {});
  for (const q of previewReqs(st.frame)) cache.load(q, true);
  const rc = createRaycaster(gl, { shading: !!(spec.shading && spec.shading.enabled) });
  marks.shader = performance.now();
  const tf = createTransferFunction(gl, api);
  const tfFirst = tf.update(spec, tfAnswer);
  tfFirst.catch(() => {});
  const dummies = { uVolume: dummy3D(gl, 0), uLabels: dummy3D(gl, 1), uOcc: dummy3D(gl, 2) };
  marks.gl = performance.now();
  // The preview's framebuffer, and one pixel drawn into it with stand-ins of the
  // volumes' formats: SwiftShader builds a pipeline (its JIT: 0.3 s for the shader
  // without shading, 1.5 s with it, on the loaded 2-core machine) at the first draw
  // into a target, so now, while the volumes travel, instead of after them.  (Not
  // the canvas as well: that one is built for the full picture, after the preview.)
  const preview = { w: Math.max(1, canvas.width >> 2), h: Math.max(1, canvas.height >> 2),
    fbo: gl.createFramebuffer(), rb: gl.createRenderbuffer() };
  gl.bindRenderbuffer(gl.RENDERBUFFER, preview.rb);
  gl.renderbufferStorage(gl.RENDERBUFFER, gl.RGBA8, preview.w, preview.h);
  gl.bindFramebuffer(gl.FRAMEBUFFER, preview.fbo);
  gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, preview.rb);
  const standIn = { ...tf.textures(), ...dummies, uVolume: spec.mode === "field" ? dummyVolume(gl) : dummies.uVolume };
  gl.viewport(0, 0, 1, 1);
  rc.draw({ uViewport: [1, 1], uBackground: spec.background, uVolumeOn: 0, uHasLabels: 0, uTerminate: 0.99, uFieldDiv: 1,
    uShading: spec.shading && spec.shading.enabled ? 1 : 0 }, standIn);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  gl.flush();
  marks.standIn = performance.now();
  const meta = await metaP;
  const ui = buildUI(el, meta, opts, canvas);
  const listeners = [];

  async function refreshTF(pending) {
    st.tfReady = false;
    try {
      const r = await (pending || tf.update(spec));
      if (!r) return;
      marks.tf = marks.tf || performance.now();
      if (!st.presets) { ui.presets(r.presets); st.presets = true; ui.sync(spec, st, true); }
      tf.drawColorbar(ui.colorbar, spec.mode === "field" && spec.colorbar !== false ? r : null);
      st.tfReady = true; st.error = null;
    } catch (e) { st.error = e.message; ui.status(e.message); }
    st.dirty = true;
  }

  function setSpec(next, { tables = true, pending = null } = {}) {
    spec = clone(next);
    st.frame = spec.frame;
    ui.sync(spec, st, true);      // a new spec overwrites what the text boxes hold
    if (tables) refreshTF(pending);
    st.dirty = true;
    for (const f of listeners) f(spec);
  }
  // change part of the spec: fn(spec) edits a copy in place
  function edit(fn, opts2) { const s = clone(spec); fn(s); setSpec(s, opts2); }

  function setFrame(i) {
    const list = frameList(spec, meta);
    if (!list.length) return;
    if (!list.includes(i)) i = list.reduce((a, b) => Math.abs(b - i) < Math.abs(a - i) ? b : a);
    spec.frame = i; st.frame = i; st.dirty = true;
    ui.sync(spec, st);
    for (const f of listeners) f(spec);
  }
  function step(d) {
    const list = frameList(spec, meta);
    if (!list.length) return;
    let k = list.indexOf(st.frame) + d;
    if (k >= list.length) k = spec.loop ? 0 : list.length - 1;
    if (k < 0) k = spec.loop ? list.length - 1 : 0;
    setFrame(list[k]);
  }

  function prefetch() {
    const list = frameList(spec, meta);
    const k = Math.max(0, list.indexOf(st.frame));
    const want = [];
    for (let j = 0; j <= opts.ahead && j < list.length; j++) want.push(...reqs(list[(k + j) % list.length]));
    cache.prefetch(want);
  }

  function uniforms(W, H) {
    const g = meta.grid, cam = spec.camera, b = basis(cam);
    const planes = (spec.planes || []).filter((p) => p.enabled).slice(0, 3);
    const f = meta.fields.find((x) => x.name === spec.field);
    const range = spec.range || (f ? [f.min, f.max] : [0, 1]);
    const global = f ? (f.max > f.min ? [f.min, f.max] : [f.min - 0.5, f.max + 0.5]) : [0, 1];
    const sh = spec.shading || {};
    const pn = [], pp = [], pm = [], po = [];
    for (let i = 0; i < 3; i++) {
      const p = planes[i];
      pn.push(...(p ? p.normal : [1, 0, 0])); pp.push(...(p ? p.point : [0, 0, 0]));
      pm.push(p ? (p.mode === "slice" ? 2 : 1) : 0); po.push(p ? p.opacity : 0);
    }
    return {
      uViewport: [W, H], uEye: cam.position, uFwd: b.fwd, uRight: b.right, uUp: b.up,
      uTanHalf: Math.tan(cam.fov * Math.PI / 360), uOrthoScale: cam.ortho_scale || 1,
      uOrtho: cam.projection === "orthographic" ? 1 : 0, uOrigin: g.origin, uH: g.spacing,
      uDims: g.shape, uFieldDiv: 1, uOccBlock: meta.occupancy_block, uStep: spec.step,
      uGlobal: global, uRange: range, uQScale: st.bits === 8 ? 255 / 254 : 1,
      uMode: spec.mode === "labels" ? 1 : 0, uVolumeOn: spec.volume === false ? 0 : 1,
      uHasVolume: 1, uHasLabels: 1, uAnyHidden: (spec.labels.hidden || []).length ? 1 : 0, uBackground: spec.background, uTerminate: 0.99,
      uNPlanes: planes.length, uPlaneN: pn, uPlaneP: pp, uPlaneMode: pm, uPlaneOpacity: po,
      uShading: sh.enabled ? 1 : 0,
      uShade: [sh.ambient ?? 0.35, sh.diffuse ?? 0.65, sh.specular ?? 0.2, sh.shininess ?? 16],
    };
  }

  // the first picture comes first at a quarter of the resolution (1/16 of the rays)
  // and twice the step, scaled up, then at full resolution: on a software rasterizer the full picture
  // takes seconds, the preview a fraction of that.  In the field view it does not
  // wait for the labels (17 MB; only hidden patches need them).
  function drawPreview(textures) {
    const [W, H] = size();
    const { w, h } = preview;
    gl.bindFramebuffer(gl.FRAMEBUFFER, preview.fbo);
    gl.viewport(0, 0, w, h);
    marks.previewStart = performance.now();
    // twice the step: half the samples (opacity corrected for the step as always)
    rc.draw({ ...uniforms(w, h), uStep: 2 * spec.step, uFieldDiv: st.previewDiv }, textures);
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, preview.fbo);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
    gl.blitFramebuffer(0, 0, w, h, 0, 0, W, H, gl.COLOR_BUFFER_BIT, gl.LINEAR);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteRenderbuffer(preview.rb); gl.deleteFramebuffer(preview.fbo);
    const px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);   // the preview is on screen
    marks.preview = performance.now();
    st.firstPreviewMs = marks.preview - st.t0;
  }

  function previewable() {
    const [W, H] = size();
    return st.firstPreviewMs === null && W * H >= 128 * 96 && preview.w === W >> 2 && preview.h === H >> 2;
  }

  function draw() {
    if (!st.tfReady) return false;
    const [W, H] = size();
    if (previewable()) {
      const pr = previewReqs(st.frame);
      const pt = pr.map((q) => cache.get(q));
      if (pt.some((t) => !t)) return false;
      const byKind = Object.fromEntries(pr.map((q, i) => [q.kind, pt[i]]));
      drawPreview({ ...tf.textures(), uOcc: byKind.occupancy, uLabels: byKind.labels || dummies.uLabels,
        uVolume: byKind.field || dummies.uVolume });
      return false;    // still dirty: the full picture on the next tick
    }
    const r = reqs(st.frame);
    const tex = r.map((q) => cache.get(q));
    if (tex.some((t) => !t)) return false;
    const textures = { ...tf.textures(), uLabels: tex[0], uOcc: tex[1], uVolume: tex[2] || dummies.uVolume };
    const t0 = performance.now();
    gl.viewport(0, 0, W, H);
    rc.draw(uniforms(W, H), textures);
    const px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);   // waits for the GPU: honest timing
    const ms = performance.now() - t0;
    st.drawMs.push(ms); if (st.drawMs.length > 30) st.drawMs.shift();
    st.drawCount++; st.drawn = st.frame;
    if (st.firstFrameMs === null) { marks.full = performance.now(); st.firstFrameMs = marks.full - st.t0; }
    const now = performance.now();
    st.frameTimes.push(now); while (st.frameTimes.length > 1 && now - st.frameTimes[0] > 2000) st.frameTimes.shift();
    st.fps = st.frameTimes.length > 1 ? 1000 * (st.frameTimes.length - 1) / (now - st.frameTimes[0]) : 0;
    return true;
  }

  function tick(now) {
    if (st.playing) {
      const period = 1000 / (spec.fps * st.speed);
      if (now - st.lastAdvance >= period) {
        const list = frameList(spec, meta);
        const k = list.indexOf(st.frame);
        const nxt = list[k + 1 < list.length ? k + 1 : 0];
        if (k + 1 >= list.length && !spec.loop) st.playing = false;
        else if (reqs(nxt).every((q) => cache.has(q))) { setFrame(nxt); st.lastAdvance = now; }
        else { st.stalls++; reqs(nxt).forEach((q) => cache.load(q, true)); }
      }
    }
    if (!previewable()) prefetch();
    if (st.dirty && draw()) st.dirty = false;
    ui.readout(spec, st, cache);
    raf = requestAnimationFrame(tick);
  }

  const viewer = {
    meta, api, canvas, gl, state: st, cache,
    get spec() { return clone(spec); },
    setSpec, edit, setFrame, step,
    play() { st.playing = true; st.lastAdvance = performance.now(); ui.sync(spec, st); },
    pause() { st.playing = false; ui.sync(spec, st); },
    toggle() { st.playing ? viewer.pause() : viewer.play(); },
    setSpeed(x) { st.speed = x; },
    setBits(b) { st.bits = b; st.dirty = true; },
    onChange(f) { listeners.push(f); },
    redraw() { st.dirty = true; },
    // resolves once the current state is drawn
    whenDrawn() {
      return new Promise((resolve) => {
        const check = () => (!st.dirty && st.drawn === st.frame) ? resolve(st.drawCount) : setTimeout(check, 20);
        check();
      });
    },
    pixels() {         // RGBA rows top to bottom
      const [W, H] = size();
      const px = new Uint8Array(W * H * 4);
      gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px);
      const out = new Uint8Array(W * H * 4);
      for (let j = 0; j < H; j++) out.set(px.subarray((H - 1 - j) * W * 4, (H - j) * W * 4), j * W * 4);
      return out;
    },
    screenshot() {
      const a = document.createElement("a");
      a.href = canvas.toDataURL("image/png");
      a.download = `${meta.name.replace(/\.zarr$/, "")}-frame${String(st.frame).padStart(4, "0")}.png`;
      a.click();
    },
    async saveView() {      // validated and normalized by the server: igavox render --view reads it
      const s = clone(spec);
      s.size = [canvas.width, canvas.height];
      const r = (await api.send("/api/view", s, "PUT")).json;
      const a = document.createElement("a");
      a.href = URL.createObjectURL(new Blob([JSON.stringify(r, null, 2) + "\n"], { type: "application/json" }));
      a.download = "view.json";
      a.click();
      return r;
    },
    async resetView() {
      setSpec((await api.get("/api/view/default", { width: canvas.width, height: canvas.height })).json);
    },
    msPerFrame() { const d = [...st.drawMs].sort((a, b) => a - b); return d.length ? d[d.length >> 1] : null; },
  };
  ui.bind(viewer);
  // the preview as soon as its last volume is on the GPU, not at the next animation
  // frame (which a busy page thread delays)
  cache.onLoad(() => { if (previewable() && st.dirty) draw(); });
  setSpec(spec, { pending: tfFirst });
  let raf = requestAnimationFrame(tick);
  viewer.destroy = () => { cancelAnimationFrame(raf); cache.clear(); ui.destroy(); };
  return viewer;
}
