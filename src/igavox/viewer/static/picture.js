// The picture: which volumes a frame needs, the shader's uniforms of a spec, and
// the drawing itself. The first picture comes first as a preview at a quarter of
// the resolution (1/16 of the rays) and twice the step, scaled up, then at full
// resolution: on a software rasterizer the full picture takes seconds, the
// preview a fraction of that. In the field view the preview does not wait for
// the labels (17 MB at 256R; only hidden patches need them) and may sample the
// field on a coarser grid (previewDiv per axis).

import { basis } from "./camera.js";

function dummy3D(gl, integer) {
  const t = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_3D, t);
  if (integer) gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8UI, 1, 1, 1, 0, gl.RED_INTEGER, gl.UNSIGNED_BYTE, new Uint8Array([integer === 2 ? 1 : 0]));
  else gl.texImage3D(gl.TEXTURE_3D, 0, gl.RG8, 1, 1, 1, 0, gl.RG, gl.UNSIGNED_BYTE, new Uint8Array([0, 0]));
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  return t;
}

function dummyVolume(gl) {      // an empty field volume sampled like a real one (RG8, linear)
  const t = dummy3D(gl, 0);
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
  gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
  return t;
}

// the volume cache's requests of a frame: labels, occupancy, and the field in its view
export function volumeRequests(spec, frame, bits) {
  const r = [{ kind: "labels", frame }, { kind: "occupancy", frame }];
  if (spec.mode !== "labels" && spec.field) r.push({ kind: "field", field: spec.field, frame, bits });
  const cf = colorField(spec);
  if (cf && r.length === 3) r.push({ kind: "field", field: cf, frame, bits });   // 4th: the iso's colour
  return r;
}

// the field colouring the isosurface, when another one does
export const colorField = (spec) => (spec.mode === "iso" && spec.iso && spec.iso.color_field
  && spec.iso.color_field !== spec.field ? spec.iso.color_field : null);

// the colour field's uniforms: its quantization range (its payload's: cq) and its range
function colorUniforms(spec, meta, cq) {
  const cf = spec.mode === "iso" && spec.iso && spec.iso.color_field;
  if (!cf) return { uIsoColor: 0 };
  const f = meta.fields.find((x) => x.name === cf);
  const g = cq || (f ? [f.min, f.max] : [0, 1]);
  return { uIsoColor: 1, uColorGlobal: g, uColorRange: spec.iso.color_range || (f ? [f.min, f.max] : g) };
}

// what a preview needs: the field on the grid coarser by div per axis (an eighth of
// the bytes to send and upload at div 2) and the occupancy (3 kB), or the labels
// too where the picture shows them
export function previewRequests(spec, frame, bits, div) {
  const r = volumeRequests(spec, frame, bits);
  const labels = spec.mode === "labels" || !spec.field || (spec.labels.hidden || []).length > 0;
  return (labels ? r : r.filter((q) => q.kind !== "labels"))
    .map((q) => q.kind === "field" && div > 1 ? { ...q, level: Math.log2(div) } : q);
}

// the requests of a frame drawn from a coarser field (the finest of levels whose
// volumes has(q) says are on the GPU: {reqs, div}), or null when none is
export function fallbackRequests(spec, frame, bits, levels, has) {
  for (const level of levels) {
    const reqs = previewRequests(spec, frame, bits, 1 << level);
    if (reqs.every(has)) return { reqs, div: 1 << level };
  }
  return null;
}

// the shader's uniforms of a spec on a W x H target; quantized: the range the field
// volume was quantized over (its payload's), else the metadata's
export function uniforms(spec, meta, bits, W, H, quantized) {
  const g = meta.grid, cam = spec.camera, b = basis(cam);
  const planes = (spec.planes || []).filter((p) => p.enabled).slice(0, 3);
  const f = meta.fields.find((x) => x.name === spec.field);
  const range = spec.range || (f ? [f.min, f.max] : [0, 1]);
  const global = quantized || (f ? (f.max > f.min ? [f.min, f.max] : [f.min - 0.5, f.max + 0.5]) : [0, 1]);
  const sh = spec.shading || {}, dsh = meta.defaults.view.shading;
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
    uDims: g.shape, uFieldDiv: 1, uBricks: 0, uBricks1: 0, uOccBlock: meta.occupancy_block, uStep: spec.step,
    uGlobal: global, uRange: range, uQScale: bits === 8 ? 255 / 254 : 1,
    uMode: spec.mode === "labels" ? 1 : spec.mode === "iso" ? 2 : 0,
    ...isoUniforms(spec, range, global), uVolumeOn: spec.volume === false ? 0 : 1,
    uHasVolume: 1, uHasLabels: 1, uAnyHidden: (spec.labels.hidden || []).length ? 1 : 0, uBackground: spec.background, uTerminate: 0.99,
    uNPlanes: planes.length, uPlaneN: pn, uPlaneP: pp, uPlaneMode: pm, uPlaneOpacity: po,
    uShading: sh.enabled ? 1 : 0,
    uShade: [sh.ambient ?? dsh.ambient, sh.diffuse ?? dsh.diffuse, sh.specular ?? dsh.specular, sh.shininess ?? dsh.shininess],
  };
}

// the isosurface's value (iso.value, else the middle of the range) in the global range
// (where the field samples are) and in the view's range (its colour)
function isoUniforms(spec, range, global) {
  const iso = spec.iso && spec.iso.value != null ? spec.iso.value : (range[0] + range[1]) / 2;
  return { uIsoG: (iso - global[0]) / (global[1] - global[0]), uIsoU: (iso - range[0]) / (range[1] - range[0]),
    uIsoOpacity: spec.iso && spec.iso.opacity != null ? spec.iso.opacity : 1 };
}

// The preview's framebuffer, and one pixel drawn into it with stand-ins of the
// volumes' formats: SwiftShader builds a pipeline (its JIT: 0.3 s for the shader
// without shading, 1.5 s with it, on the loaded 2-core machine) at the first draw
// into a target, so this runs while the first volumes travel, not after them. (Not
// the canvas as well: that one is built for the full picture, after the preview.)
// Returns what createPicture takes over: {dummies, preview}.
export function prepare(gl, canvas, rc, tf, spec, marks) {
  const dummies = { uVolume: dummy3D(gl, 0), uLabels: dummy3D(gl, 1), uOcc: dummy3D(gl, 2),
    uPages: dummy3D(gl, 1), uAtlas: dummyVolume(gl) };
  dummies.uPages1 = dummies.uPages;
  marks.gl = performance.now();
  const preview = { w: Math.max(1, canvas.width >> 2), h: Math.max(1, canvas.height >> 2),
    fbo: gl.createFramebuffer(), rb: gl.createRenderbuffer() };
  gl.bindRenderbuffer(gl.RENDERBUFFER, preview.rb);
  gl.renderbufferStorage(gl.RENDERBUFFER, gl.RGBA8, preview.w, preview.h);
  gl.bindFramebuffer(gl.FRAMEBUFFER, preview.fbo);
  gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, preview.rb);
  const standIn = { ...tf.textures(), ...dummies, uVolume: spec.mode !== "labels" ? dummyVolume(gl) : dummies.uVolume };
  gl.viewport(0, 0, 1, 1);
  rc.draw({ uViewport: [1, 1], uBackground: spec.background, uVolumeOn: 0, uHasLabels: 0, uTerminate: 0.99, uFieldDiv: 1,
    uShading: (spec.shading && spec.shading.enabled) || spec.mode === "iso" ? 1 : 0 }, standIn);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  gl.flush();
  marks.standIn = performance.now();
  return { dummies, preview };
}

// parts: {canvas, rc (the ray caster), tf, cache, meta, marks (startup times, ms since
// the navigation; marks.start the origin of firstPreviewMs / firstFrameMs),
// prepared (prepare's answer), previewDiv, levels: the coarser field levels a frame
// whose full volumes are not on the GPU yet is drawn from, finest first ([]: it waits)}
export function createPicture(gl, parts) {
  const { canvas, rc, tf, cache, meta, marks, previewDiv } = parts;
  const levels = parts.levels || [];
  const { dummies, preview } = parts.prepared;
  const drawMs = [], frameTimes = [];
  let drawn = null, drawCount = 0, fps = 0, firstFrameMs = null, firstPreviewMs = null;
  let lastMs = null, drawnScale = 1, drawnDiv = 1, bricksMissing = 0, bricksMissing1 = 0;
  // the canvas' own size; a reduced picture makes its drawing buffer smaller for a
  // while (the page scales it up to the element's CSS size: no full-size pass here,
  // which costs a software rasterizer 0.1-0.3 s at 1020x790)
  let logical = [canvas.width, canvas.height];
  const size = () => logical;
  const fit = (w, h) => { if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; } };

  // the range the spec's field volume (as drawn) was quantized over
  const quantized = (q) => { const m = q && cache.metaOf(q); return m && m.range ? m.range : undefined; };

  function drawPreview(spec, bits, textures, fieldReq, colorReq) {
    const [W, H] = size();
    const { w, h } = preview;
    gl.bindFramebuffer(gl.FRAMEBUFFER, preview.fbo);
    gl.viewport(0, 0, w, h);
    marks.previewStart = performance.now();
    // twice the step: half the samples (opacity corrected for the step as always)
    rc.draw({ ...uniforms(spec, meta, bits, w, h, quantized(fieldReq)), ...colorUniforms(spec, meta, quantized(colorReq || fieldReq)),
      uStep: 2 * spec.step, uFieldDiv: previewDiv }, textures);
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, preview.fbo);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
    gl.blitFramebuffer(0, 0, w, h, 0, 0, W, H, gl.COLOR_BUFFER_BIT, gl.LINEAR);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteRenderbuffer(preview.rb); gl.deleteFramebuffer(preview.fbo);
    const px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);   // the preview is on screen
    marks.preview = performance.now();
    firstPreviewMs = marks.preview - marks.start;
  }

  // the preview is still to come (the canvas is large enough for one to pay)
  function previewPending() {
    const [W, H] = size();
    return firstPreviewMs === null && W * H >= 128 * 96 && preview.w === W >> 2 && preview.h === H >> 2;
  }

  // frames per wall second over the last draws (at least two, however slow they are)
  function counted(now) {
    frameTimes.push(now);
    while (frameTimes.length > 2 && (frameTimes.length > 30 || now - frameTimes[0] > 5000)) frameTimes.shift();
    fps = frameTimes.length > 1 ? 1000 * (frameTimes.length - 1) / (now - frameTimes[0]) : 0;
  }

  // the volumes a frame is drawn from: {reqs, tex: [labels, occupancy, field, colour],
  // div}, or null while one is missing (asked for). The brick path (bv): the coarse
  // whole frame; else the full volumes, or a coarser field on the GPU standing in
  // while they travel (asked for just now)
  function frameVolumes(spec, bits, frame, bv) {
    let reqs = volumeRequests(spec, frame, bits);
    let tex = bv ? null : reqs.map((q) => cache.get(q));
    if (tex && tex.every(Boolean)) return { reqs, tex, div: 1 };
    let alt;
    if (bv) {
      const own = bv.requests(spec, frame, bits);
      if (!own.map((q) => cache.get(q)).every(Boolean)) return null;
      alt = { reqs: own, div: bv.div };
    } else {
      alt = levels.length ? fallbackRequests(spec, frame, bits, levels, (q) => cache.has(q)) : null;
      if (!alt) {
        if (levels.length) previewRequests(spec, frame, bits, 1 << levels[0]).forEach((q) => cache.load(q, true));
        return null;
      }
    }
    const byKind = (k) => alt.reqs.findIndex((q) => q.kind === k);
    const fi = alt.reqs.findIndex((q) => q.kind === "field" && q.field === spec.field);
    const ci = alt.reqs.findIndex((q) => q.kind === "field" && q.field !== spec.field);
    const at = (i) => (i < 0 ? null : cache.get(alt.reqs[i]));
    reqs = [{}, {}, fi < 0 ? undefined : alt.reqs[fi], ci < 0 ? undefined : alt.reqs[ci]];
    tex = [at(byKind("labels")) || dummies.uLabels, at(byKind("occupancy")), at(fi), at(ci)];
    return { reqs, tex, div: alt.div };
  }

  // the full picture (scale 1), or one drawn scale times coarser per axis and scaled up
  function drawFull(spec, bits, frame, scale = 1) {
    const [W, H] = size();
    const bv = parts.bricks && parts.bricks.active(spec) ? parts.bricks : null;
    const got = frameVolumes(spec, bits, frame, bv);
    if (!got) return false;
    const { reqs, tex } = got;
    let div = got.div;
    const textures = { ...tf.textures(), uLabels: tex[0], uOcc: tex[1], uVolume: tex[2] || dummies.uVolume,
      uColor: tex[3] || tex[2] || dummies.uVolume, uPages: dummies.uPages, uPages1: dummies.uPages, uAtlas: dummies.uAtlas };
    // the colour field's range: its own payload's, or the field's when it colours itself
    const cu = { ...colorUniforms(spec, meta, quantized(reqs[3] || reqs[2])), uFieldDiv: div };
    if (bv) {
      // level-0 bricks where the atlas has them (the picture is full once every
      // visible one is there)
      const bt = bv.textures(spec, frame, W, H);
      if (bt) {
        Object.assign(textures, { uPages: bt.uPages, uPages1: bt.uPages1 || dummies.uPages, uAtlas: bt.uAtlas || dummies.uAtlas });
        Object.assign(cu, { uBricks: 1, uBricks1: bt.uPages1 ? 1 : 0, uBrick: bv.size, uSlot: bv.size + 2 });
        bricksMissing = bt.missing; bricksMissing1 = bt.missing1 || 0;
        // (level 1 throughout: a picture twice as coarse as the full one)
        if (!bt.missing) div = 1;
        else if (bt.uPages1 && !bt.missing1) div = 2;
      }
    }
    const t0 = performance.now();
    if (scale > 1) {
      const w = Math.max(1, Math.ceil(W / scale)), h = Math.max(1, Math.ceil(H / scale));
      fit(w, h);
      gl.viewport(0, 0, w, h);
      // and, at a quarter of the resolution or less, half the samples along a ray as
      // well; a quarter of them at a twelfth or less (a large picture's coarsest
      // scales: a ray then stands for over a hundred pixels of the full picture)
      const longer = scale >= 12 ? 4 : scale >= 4 ? 2 : 1;
      rc.draw({ ...uniforms(spec, meta, bits, w, h, quantized(reqs[2])), ...cu, uStep: spec.step * longer }, textures);
    } else {
      fit(W, H);
      gl.viewport(0, 0, W, H);
      rc.draw({ ...uniforms(spec, meta, bits, W, H, quantized(reqs[2])), ...cu }, textures);
    }
    const px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);   // waits for the GPU: honest timing
    const ms = performance.now() - t0;
    lastMs = ms;
    if (scale === 1) { drawMs.push(ms); if (drawMs.length > 30) drawMs.shift(); }
    drawCount++; drawn = frame; drawnScale = scale; drawnDiv = div;
    // (the first full picture: full resolution from the full field, not a stand-in's)
    if (firstFrameMs === null && scale === 1 && div === 1) { marks.full = performance.now(); firstFrameMs = marks.full - marks.start; }
    counted(performance.now());
    return true;
  }

  // Draw the spec's frame (scale > 1: that many times coarser per axis): true once
  // the picture is on the canvas; false while a volume is missing (it is requested)
  // or after the preview (the full picture comes at the next call).
  function draw(spec, bits, scale = 1) {
    if (!previewPending()) return drawFull(spec, bits, spec.frame, scale);
    const pr = previewRequests(spec, spec.frame, bits, previewDiv);
    const pt = pr.map((q) => cache.get(q));
    if (pt.some((t) => !t)) return false;
    const at = (test) => { const i = pr.findIndex(test); return i < 0 ? null : pt[i]; };
    const isField = (q) => q.kind === "field" && q.field === spec.field, isColor = (q) => q.kind === "field" && q.field !== spec.field;
    const field = at(isField);
    drawPreview(spec, bits, { ...tf.textures(), uPages: dummies.uPages, uPages1: dummies.uPages, uAtlas: dummies.uAtlas, uOcc: at((q) => q.kind === "occupancy"), uLabels: at((q) => q.kind === "labels") || dummies.uLabels,
      uVolume: field || dummies.uVolume, uColor: at(isColor) || field || dummies.uVolume }, pr.find(isField), pr.find(isColor));
    return false;
  }

  return {
    draw, previewPending,
    // the canvas' size changed (the window): the next full picture has it
    resize(W, H) { logical = [W, H]; },
    size: () => logical.slice(),
    pixels() {         // RGBA rows top to bottom (of the picture on the canvas)
      const W = canvas.width, H = canvas.height;
      const px = new Uint8Array(W * H * 4);
      gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px);
      const out = new Uint8Array(W * H * 4);
      for (let j = 0; j < H; j++) out.set(px.subarray((H - 1 - j) * W * 4, (H - j) * W * 4), j * W * 4);
      return out;
    },
    msPerFrame() { const d = [...drawMs].sort((a, b) => a - b); return d.length ? d[d.length >> 1] : null; },
    get drawn() { return drawn; },
    get drawCount() { return drawCount; },
    get lastMs() { return lastMs; },
    get drawnScale() { return drawnScale; },
    // the field grid's coarsening of the picture drawn (1: full; 2, 4: a coarser level)
    get drawnDiv() { return drawnDiv; },
    // the frame's full volumes are on the GPU (those missing are asked for: a coarse
    // picture is refined once they come, even when they were evicted meanwhile); on
    // the brick path its coarse volumes and every visible brick
    fullReady(spec, bits) {
      const bv = parts.bricks && parts.bricks.active(spec) ? parts.bricks : null;
      if (!bv) return volumeRequests(spec, spec.frame, bits).map((q) => cache.get(q)).every(Boolean);
      const [W, H] = size();
      return bv.requests(spec, spec.frame, bits).map((q) => cache.get(q)).every(Boolean) && bv.complete(spec, spec.frame, W, H);
    },
    // visible bricks not in the atlas when the last picture was drawn (the brick path)
    get bricksMissing() { return bricksMissing; },
    get bricksMissing1() { return bricksMissing1; },
    get drawMs() { return drawMs; },
    get fps() { return fps; },
    get firstFrameMs() { return firstFrameMs; },
    get firstPreviewMs() { return firstPreviewMs; },
  };
}
