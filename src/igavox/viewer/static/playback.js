// Playback: the frames an animation plays (the spec's frame range, written frames
// only), the playhead's moves (a step, a jump to the nearest listed frame), the
// frames ahead of it, and the clock that advances it at fps x speed, only onto a
// frame whose volumes are on the GPU (a frame not there yet is a wait, counted).

// the stored frames the spec's range selects that are written, in order
export function frameList(spec, meta) {
  const fr = spec.frames || {};
  const stop = fr.stop == null ? meta.n_frames : Math.min(fr.stop, meta.n_frames);
  const out = [];
  for (let i = fr.start || 0; i < stop; i += Math.max(1, fr.stride || 1)) if (meta.done[i]) out.push(i);
  return out;
}

// view: {spec(): the live spec (read only), show(frame): move the playhead there,
// ready(frame): its volumes are on the GPU, fetch(frame): ask for them first,
// changed(): playing or paused}
export function createPlayback(meta, view) {
  let playing = false, speed = 1, lastAdvance = 0, stalls = 0;

  // the listed frame nearest to i (i itself when listed); null when none is listed
  function nearest(i) {
    const list = frameList(view.spec(), meta);
    if (!list.length) return null;
    return list.includes(i) ? i : list.reduce((a, b) => Math.abs(b - i) < Math.abs(a - i) ? b : a);
  }

  // d listed frames on (back when negative), round the ends when the spec loops
  function step(d) {
    const spec = view.spec(), list = frameList(spec, meta);
    if (!list.length) return;
    let k = list.indexOf(spec.frame) + d;
    if (k >= list.length) k = spec.loop ? 0 : list.length - 1;
    if (k < 0) k = spec.loop ? list.length - 1 : 0;
    view.show(list[k]);
  }

  // the playhead's frame and the next n listed ones (round the end)
  function ahead(n) {
    const spec = view.spec(), list = frameList(spec, meta);
    const k = Math.max(0, list.indexOf(spec.frame));
    const out = [];
    for (let j = 0; j <= n && j < list.length; j++) out.push(list[(k + j) % list.length]);
    return out;
  }

  // once per animation frame: the next frame when its time has come and it is ready
  function tick(now) {
    if (!playing) return;
    const spec = view.spec();
    if (now - lastAdvance < 1000 / (spec.fps * speed)) return;
    const list = frameList(spec, meta), k = list.indexOf(spec.frame);
    const next = list[k + 1 < list.length ? k + 1 : 0];
    if (k + 1 >= list.length && !spec.loop) playing = false;
    else if (view.ready(next)) { view.show(next); lastAdvance = now; }
    else { stalls++; view.fetch(next); }
  }

  return {
    nearest, step, ahead, tick,
    play() { playing = true; lastAdvance = performance.now(); view.changed(); },
    pause() { playing = false; view.changed(); },
    setSpeed(x) { speed = x; },
    get playing() { return playing; },
    get speed() { return speed; },
    get stalls() { return stalls; },
  };
}
