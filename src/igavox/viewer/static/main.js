// Page entry of `igavox view`: the viewer over HTTP, with the page's tools (page.js);
// ?width=&height=&bits=&budget=&preview=&refine=0 override defaults (preview: 1 or 2,
// the first picture's field grid coarser by that per axis; refine=0: always full
// resolution; bricks=1|0: the brick path forced on or off, brick=B its brick edge,
// brickmb=MB its atlas, coarse=L its coarse level: docs/viewer.md); #view=SPEC (urlstate.js) opens that view. A published site (igavox
// publish: <html data-igavox-site="data/">) or ?url=SITE (a site on another host) reads
// static files instead of the server's /api/ (site.js).
import { httpApi } from "./api.js";
import { guardedFetch } from "./health.js";
import { attachPage } from "./page.js";
import { specFromHash } from "./urlstate.js";
import { manifestUrl, siteApi } from "./site.js";
import { startViewer } from "./viewer.js";

const p = new URLSearchParams(location.search);
const num = (k) => (p.has(k) ? Number(p.get(k)) : undefined);
const siteData = document.documentElement.dataset.igavoxSite;
const site = p.has("url") || siteData !== undefined;

function dataSource() {
  if (site) return siteApi(p.has("url") ? manifestUrl(p.get("url")) : manifestUrl(siteData + "manifest.json"));
  const fetchGuarded = guardedFetch();      // backs off, with a banner, when the server is gone
  window.igavoxHealth = fetchGuarded.stats;
  return httpApi("", fetchGuarded);
}
const api = dataSource();
// the room beside the canvas for the section views (none in a site: they need the server)
const reserve = site ? 0 : 210;

// the address's view, validated and resolved by the server (null: none, or refused)
async function addressView() {
  const s = specFromHash();
  if (!s) return { spec: undefined };
  try { return { spec: (await api.send("/api/tf", s)).json.view }; } catch (e) { return { spec: undefined, error: e.message }; }
}

// a site's default bits: 8 when it has them, else what it has
const siteBits = site ? api.manifest().then((m) => (m.bits.includes(8) ? 8 : m.bits[0])) : Promise.resolve(8);

Promise.all([addressView(), siteBits]).then(([{ spec, error }, b]) => startViewer(document.getElementById("igavox"), api, {
  width: num("width"), height: num("height"), bits: num("bits") || b,
  budgetMB: num("budget") || 1024, keyboardTarget: "document", spec, reserve,
  fallback: site || num("fallback") === 1,
  refine: num("refine") !== 0,
  previewDiv: num("preview") === 1 || num("preview") === 2 ? num("preview") : undefined,
  bricks: num("bricks") === 1 ? true : num("bricks") === 0 ? false : undefined,
  brickSize: num("brick"), brickMB: num("brickmb"), coarseLevel: num("coarse"),
}).then((v) => {
  window.igavoxViewer = v;
  window.igavoxPage = attachPage(v, { width: num("width"), height: num("height"), refine: num("refine") !== 0, reserve });
  if (error) document.querySelector(".igv-status").textContent = "the address's view: " + error;
})).catch((e) => {
  document.getElementById("igavox").textContent = "igavox view: " + e.message;
  window.igavoxError = e.message;
});
