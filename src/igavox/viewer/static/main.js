// Page entry of `igavox view`: the viewer over HTTP; ?width=&height=&bits=&budget=&preview=
// override defaults (preview: 1 or 2, the first picture's field grid coarser by that per axis).
import { httpApi } from "./api.js";
import { guardedFetch } from "./health.js";
import { startViewer } from "./viewer.js";

const p = new URLSearchParams(location.search);
const num = (k) => (p.has(k) ? Number(p.get(k)) : undefined);
const fetchGuarded = guardedFetch();        // backs off, with a banner, when the server is gone
window.igavoxHealth = fetchGuarded.stats;
startViewer(document.getElementById("igavox"), httpApi("", fetchGuarded), {
  width: num("width"), height: num("height"), bits: num("bits") || 8,
  budgetMB: num("budget") || 1024, keyboardTarget: "document",
  previewDiv: num("preview") === 1 || num("preview") === 2 ? num("preview") : undefined,
}).then((v) => { window.igavoxViewer = v; })
  .catch((e) => {
    document.getElementById("igavox").textContent = "igavox view: " + e.message;
    window.igavoxError = e.message;
  });
