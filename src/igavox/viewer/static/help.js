// The help overlay (the `?` key, or the help button): every shortcut and gesture of
// the page; and the tooltips of the controls (their title attributes), by their key.

export const SHORTCUTS = [
  ["space", "play / pause"],
  ["← / →", "previous / next frame (in the stride)"],
  ["Home / End", "first / last frame"],
  ["r", "reset all: the store's default view"],
  ["c", "reset the camera only"],
  ["?", "this help (Esc closes it)"],
  ["drag", "orbit about the focal point"],
  ["shift + drag, right drag", "pan"],
  ["wheel", "zoom"],
  ["ctrl + drag", "move plane 1 along its normal"],
  ["transfer function: drag a point", "move it (x: value in the range, y: opacity weight)"],
  ["transfer function: click", "add a point"],
  ["transfer function: double-click, right-click", "remove a point"],
  ["section view: click", "move the probe (and the sections through it) there"],
];

// what each control (its data-k) does
export const TIPS = {
  play: "play / pause the frames (space)", prev: "previous frame (←)", next: "next frame (→)",
  frame: "the stored frame shown", speed: "playback speed, times fps (not saved)",
  fps: "playback rate, frames per second", stride: "play every n-th frame", loop: "loop the animation",
  bits: "8- or 16-bit frames from the server (16 halves the quantization step; not saved)",
  field: "the field shown, or the patch labels", colormap: "the colormap of the field",
  lo: "the value at the colormap's low end", hi: "the value at the colormap's high end",
  rangeReset: "back to the field's global range over all frames", opacity: "an opacity preset over the range",
  density: "extinction: how opaque the volume is (10^-3 to 10^3 times the default)",
  step: "sampling step along rays, in voxels (smaller: finer, slower)", shading: "gradient shading with a headlight",
  volume: "draw the volume (off: only slice planes)", background: "background colour",
  labelOpacity: "opacity of one voxel of a patch in the label view", hidden: "patches not drawn (e.g. 0, 3-5)",
  highlight: "patches highlighted (the others dimmed)", projection: "perspective or orthographic camera",
  reset: "reset all: the store's default view (r)", resetCamera: "reset the camera only, keep the rest (c)",
  shot: "download the picture as PNG", save: "download the view spec (view.json) for igavox render --view; changes nothing on the server",
  makeDefault: "make this view what new tabs of this server open with", movie: "record the animation playing (one pass of the frames) as a WebM movie",
  help: "every shortcut (?)", refine: "draw at reduced resolution while the view changes, then refine (keeps a software GPU interactive)",
  copyLink: "copy the page's address, which holds this view",
};
for (let i = 0; i < 3; i++) {
  Object.assign(TIPS, {
    [`p${i}on`]: `plane ${i + 1} on / off`, [`p${i}n`]: `plane ${i + 1}: its normal (clip keeps the side it points into)`,
    [`p${i}m`]: `plane ${i + 1}: clip the volume, or draw a slice`, [`p${i}d`]: `plane ${i + 1}: position across the box (ctrl+drag moves plane 1)`,
    [`p${i}o`]: `plane ${i + 1}: opacity of the slice`,
  });
}

// title attributes on every control of root that has none yet
export function addTooltips(root) {
  for (const e of root.querySelectorAll("[data-k]")) {
    if (!e.title && TIPS[e.dataset.k]) e.title = TIPS[e.dataset.k];
    // the label around a control tells the same
    const lab = e.closest("label");
    if (lab && !lab.title && e.title) lab.title = e.title;
  }
}

export function createHelp(root) {
  const box = document.createElement("div");
  box.className = "igv-help";
  box.style.cssText = "position:fixed;inset:40px;z-index:10;background:rgba(20,20,24,0.95);color:#eee;" +
    "padding:16px 20px;overflow:auto;display:none;font:13px sans-serif;border:1px solid #555";
  const rows = SHORTCUTS.map(([k, t]) => `<tr><td style="padding:2px 16px 2px 0"><b>${k}</b></td><td>${t}</td></tr>`).join("");
  box.innerHTML = `<h3 style="margin-top:0">igavox view: keys and gestures</h3><table>${rows}</table>` +
    "<p>Every control says what it does when the pointer rests on it. The address holds the view: copy it to share it.</p>";
  root.appendChild(box);
  const show = (on) => { box.style.display = on ? "block" : "none"; };
  const onKey = (e) => {
    if (e.target && ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName) && e.target.type !== "range" && e.target.type !== "checkbox") return;
    if (e.key === "?") { show(box.style.display === "none"); e.preventDefault(); } else if (e.key === "Escape") show(false);
  };
  document.addEventListener("keydown", onKey);
  box.addEventListener("click", () => show(false));
  return { box, show, get open() { return box.style.display !== "none"; }, destroy: () => document.removeEventListener("keydown", onKey) };
}
