// Progressive refinement: while the view changes (a drag, the wheel, playback) the
// picture is drawn at a resolution reduced so that a frame keeps to its budget (a
// software rasterizer takes seconds for a full picture), and at full resolution once
// the view has rested. The cost of a full-resolution picture is estimated from every
// draw (its milliseconds times the scale squared: the rays are what costs).

// budgetMs: a frame's time while interacting (10 fps and more); restMs: the rest
// after the last change before the full picture; maxScale: the coarsest, per axis
export function createRefiner({ enabled = true, budgetMs = 70, restMs = 250, maxScale = 8 } = {}) {
  let lastChange = -1e9, estimate = null;
  return {
    get enabled() { return enabled; },
    get estimate() { return estimate; },
    setEnabled(on) { enabled = !!on; },
    // the view changed at time now (ms)
    changed(now) { lastChange = now; },
    resting(now) { return now - lastChange >= restMs; },
    // the scale of the next picture: 1 (full) or the factor per axis. frameMs: the
    // playback's time per frame, when it plays (a tighter budget when it is short)
    scale(now, frameMs) {
      const moving = frameMs !== undefined || now - lastChange < restMs;
      if (!enabled || !moving || estimate === null) return 1;
      const budget = Math.min(budgetMs, frameMs === undefined ? budgetMs : 0.8 * frameMs);
      return Math.max(1, Math.min(maxScale, Math.ceil(Math.sqrt(estimate / budget))));
    },
    // a picture at scale took ms
    drew(scale, ms) {
      const e = ms * scale * scale;
      estimate = estimate === null ? e : 0.5 * estimate + 0.5 * e;
    },
  };
}
