// The page's tools around the viewer (igavox view's page only; the Jupyter widget has
// the viewer alone): the transfer-function editor, the linked section views, the view
// in the address, the help overlay and tooltips, the movie button, reset camera /
// reset all, save view / make default, progressive refinement and the canvas
// following the window. Each tool is its own module; this one places them.

import { addTooltips, createHelp } from "./help.js";
import { createMovie } from "./movie.js";
import { createSlices } from "./slices.js";
import { createTFEditor } from "./tfeditor.js";
import { bindUrl } from "./urlstate.js";

function button(k, text) {
  const b = document.createElement("button");
  b.dataset.k = k; b.textContent = text;
  return b;
}

// opts: the page's options (width / height fixed by the address: the canvas does not
// follow the window)
export function attachPage(viewer, opts = {}) {
  const root = viewer.canvas.closest(".igv"), side = root.querySelector(".igv-side");
  const main = root.querySelector(".igv-main");
  const status = root.querySelector(".igv-status");
  const say = (m) => { status.textContent = m; };

  const tfe = createTFEditor(viewer);
  const volumeBox = side.querySelectorAll("fieldset")[1];
  side.insertBefore(tfe.root, volumeBox ? volumeBox.nextSibling : null);

  // a published site has no server: the section views (server-side slices), the
  // probes and "make default" are left out, and a note says so
  const f = viewer.features || {};
  const slices = f.slices === false ? null : createSlices(viewer, opts.slices || {});
  if (slices) root.insertBefore(slices.root, side);
  if (f.site) {
    const note = document.createElement("p");
    note.className = "igv-site-note";
    note.style.cssText = "font-size:11px;opacity:.8;max-width:240px";
    note.textContent = "A published copy (igavox publish): probes, the section views and " +
      "\"make default\" need the Python viewer (igavox view STORE).";
    side.prepend(note);
  }

  // the camera's buttons: reset all (the existing one), reset camera, make default, movie, help
  const reset = root.querySelector("[data-k=reset]");
  if (reset) reset.textContent = "reset all";
  const resetCamera = button("resetCamera", "reset camera"), makeDefault = button("makeDefault", "make default");
  const movieBtn = button("movie", "movie"), helpBtn = button("help", "?"), copyLink = button("copyLink", "link");
  const refine = document.createElement("input");
  refine.type = "checkbox"; refine.dataset.k = "refine"; refine.checked = opts.refine !== false;
  const refineRow = document.createElement("label");
  refineRow.append("refine while moving", refine);
  const camBox = reset ? reset.closest("fieldset") : side;
  const extra = document.createElement("div");
  extra.append(resetCamera, " ", ...(f.makeDefault === false ? [] : [makeDefault, " "]), movieBtn, " ", copyLink, " ", helpBtn);
  camBox.append(extra, refineRow);
  resetCamera.addEventListener("click", () => viewer.resetCamera());
  makeDefault.addEventListener("click", () => viewer.makeDefault().then(() => say("new tabs open with this view"), (e) => say(e.message)));
  refine.addEventListener("change", () => viewer.setRefine(refine.checked));
  copyLink.addEventListener("click", () => {
    url.flush();
    (navigator.clipboard ? navigator.clipboard.writeText(location.href) : Promise.reject(new Error("no clipboard")))
      .then(() => say("address copied"), () => say("the address bar holds this view"));
  });
  const movie = createMovie(viewer, movieBtn);
  const help = createHelp(root);
  helpBtn.addEventListener("click", () => help.show(!help.open));
  document.addEventListener("keydown", (e) => {
    if (e.key === "c" && !e.ctrlKey && !e.metaKey && !e.altKey && !(e.target && ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName))) viewer.resetCamera();
  });
  viewer.canvas.title = "drag: orbit; shift or right drag: pan; wheel: zoom; ctrl drag: move plane 1 (? lists every key)";
  const bar = root.querySelector(".igv-cb");
  if (bar) bar.title = "the colour bar: the field's colours over the view's range, with its units";
  addTooltips(root);

  const url = bindUrl(viewer);

  // the canvas follows the window, unless the address fixed its size
  if (!opts.width && !opts.height) {
    let timer = null;
    window.addEventListener("resize", () => {
      clearTimeout(timer);
      timer = setTimeout(() => {
        // the room makeCanvas (panel.js) gives it at the start: the side panel and the sections' column
        const c = viewer.canvas, free = 260 + (opts.reserve || 0);
        const W = Math.max(320, window.innerWidth - free), H = Math.max(240, Math.min(window.innerHeight, 900) - 10);
        if (W === c.clientWidth && H === c.clientHeight) return;
        viewer.resize(W, H);
      }, 100);
    });
  }
  void main;
  return { tfe, slices, help, movie, url };
}
