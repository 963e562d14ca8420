// The view in the page's address: `#view=` and the spec as JSON (URI-encoded), kept
// up to date (history.replaceState, at most a few times a second) so that the
// address, opened in another tab or sent to someone, opens the same view. The
// canvas size is left out (the other window has its own).

const KEY = "view";

// the spec the address holds, or null (absent or not JSON)
export function specFromHash(hash = location.hash) {
  const p = new URLSearchParams(hash.replace(/^#/, ""));
  if (!p.has(KEY)) return null;
  try {
    const s = JSON.parse(p.get(KEY));
    return s && typeof s === "object" && !Array.isArray(s) ? s : null;
  } catch (e) { return null; }
}

export function hashOf(spec) {
  const s = JSON.parse(JSON.stringify(spec));
  delete s.size;
  const p = new URLSearchParams(location.hash.replace(/^#/, ""));
  p.set(KEY, JSON.stringify(s));
  return "#" + p.toString();
}

// keep the address following the viewer's spec
export function bindUrl(viewer, { delayMs = 250 } = {}) {
  let timer = null;
  const write = () => { history.replaceState(null, "", location.pathname + location.search + hashOf(viewer.spec)); };
  viewer.onChange(() => { clearTimeout(timer); timer = setTimeout(write, delayMs); });
  write();
  return { write, flush: () => { clearTimeout(timer); write(); } };
}
