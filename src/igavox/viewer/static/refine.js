// Progressive refinement: while the view changes (a drag, the wheel, playback) the
// picture is drawn at a resolution reduced so that a frame keeps to its budget (a
// software rasterizer takes seconds for a full picture), and at full resolution once
// the view has rested (every change, so even a single one is on screen at once). The
// first reduced picture takes its scale from the time of
// the last full one (the rays are what costs: time over scale squared); then each
// reduced picture's own time moves the scale by one step, as a draw has a fixed cost
// too that no scale removes.

// budgetMs: a picture's time while interacting; restMs: the rest after the last
// change before the full picture; maxScale: the coarsest, per axis, of a small
// picture; minSide: a large one may go coarser, as long as the reduced picture keeps
// that many pixels on its shorter side (a picture of 1020x790 at scale 8 still casts
// 16 times the rays of one of 256x192 at that scale, which a software rasterizer
// cannot do within the budget)
export function createRefiner({ enabled = true, budgetMs = 60, restMs = 250, maxScale = 8, minSide = 48 } = {}) {
  let lastChange = -1e9, lastDraw = -1e9, fullMs = null, scale = null, coarsest = maxScale;
  const clamp = (s) => Math.max(1, Math.min(coarsest, s));
  return {
    get enabled() { return enabled; },
    get estimate() { return fullMs; },
    setEnabled(on) { enabled = !!on; },
    // the view changed at time now (ms)
    changed(now) { lastChange = now; },
    // rested: no change for restMs, counted from the end of the last picture too (the
    // pointer's events wait while a picture is drawn: a long one is no rest)
    resting() { return performance.now() - Math.max(lastChange, lastDraw) >= restMs; },
    // the scale of the next picture: 1 (full) or the factor per axis. frameMs: the
    // playback's time per frame, when it plays (a tighter budget when it is short);
    // size: the full picture's [W, H]
    scale(now, frameMs, size) {
      if (size) coarsest = Math.max(maxScale, Math.floor(Math.min(size[0], size[1]) / minSide));
      // a change since the last picture is drawn reduced first (however late the
      // animation frame that draws it comes), a plain redraw in full
      const moving = frameMs !== undefined || lastChange >= lastDraw;
      if (!enabled || !moving || fullMs === null) { scale = null; return 1; }
      const budget = Math.min(budgetMs, frameMs === undefined ? budgetMs : 0.8 * frameMs);
      if (scale === null) scale = clamp(Math.ceil(Math.sqrt(fullMs / budget)));
      return scale;
    },
    // a picture at scale s took ms
    drew(s, ms) {
      lastDraw = performance.now();
      if (s === 1) { fullMs = fullMs === null ? ms : 0.5 * fullMs + 0.5 * ms; scale = null; return; }
      if (scale === null) return;
      if (ms > budgetMs) scale = clamp(scale + 1);
      else if (ms < budgetMs / 3) scale = clamp(scale - 1);
    },
  };
}
