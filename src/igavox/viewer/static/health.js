// The server's health as the page sees it: a fetch that backs off when the server is
// gone, and a banner at the top of the page that says so. While the server is
// unreachable (a fetch fails: connection refused, reset), every request is refused at
// once without touching the network, and one request to /api/meta is tried after a
// delay that doubles from 0.5 s up to 16 s; its success lifts the backoff and the
// banner. The page's retry loops (prefetch, polling) would otherwise send a request per
// animation frame to a server that is not there.

const FIRST_MS = 500, MAX_MS = 16000;

// banner(el): the element the message goes in (made on the page when omitted)
export function guardedFetch({ banner = null, fetchImpl = (...a) => fetch(...a) } = {}) {
  let down = false, delay = FIRST_MS, timer = null, until = 0;
  const stats = { sent: 0, refused: 0, failures: 0 };
  let box = banner;

  function show(text) {
    if (!box) {
      box = document.createElement("div");
      box.className = "igv-banner";
      box.setAttribute("role", "alert");
      box.style.cssText = "position:fixed;top:0;left:0;right:0;z-index:1000;padding:8px 12px;" +
        "background:#a22;color:#fff;font:14px sans-serif;text-align:center;display:none";
      document.body.prepend(box);
    }
    box.textContent = text;
    box.style.display = text ? "" : "none";
  }

  function retry() {
    timer = null;
    stats.sent++;
    fetchImpl("/api/meta", { cache: "no-store" }).then((r) => {
      if (!r) throw new Error("no answer");
      down = false; delay = FIRST_MS; show("");
    }).catch(() => { stats.failures++; schedule(); });
  }

  function schedule() {
    down = true;
    until = performance.now() + delay;
    show(`igavox view: the server is not answering (stopped?). Retrying in ${Math.round(delay / 100) / 10} s; ` +
      "restart `igavox view` to go on.");
    if (!timer) timer = setTimeout(retry, delay);
    delay = Math.min(MAX_MS, delay * 2);
  }

  async function guarded(url, init) {
    if (down) {
      stats.refused++;
      throw new Error(`the server is not answering; retrying in ${Math.max(0, Math.round((until - performance.now()) / 1000))} s`);
    }
    stats.sent++;
    try {
      return await fetchImpl(url, init);
    } catch (e) {
      stats.failures++;
      if (!down) schedule();
      throw new Error("the server is not answering (" + e.message + ")");
    }
  }
  guarded.stats = stats;
  guarded.isDown = () => down;
  return guarded;
}
