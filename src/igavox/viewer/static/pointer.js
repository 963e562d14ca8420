// The mouse on the canvas: drag orbits the camera about its focal point, shift or
// right drag pans, the wheel zooms, ctrl drag moves plane 1 along its normal. The
// viewer picks nothing under the pointer: every gesture edits the view spec's
// camera (or a plane) through the viewer, without new tables.

import { orbit, pan, zoom } from "./camera.js";

// movePlane(dy): ctrl drag by dy canvas heights (down positive)
export function bindPointer(canvas, v, movePlane) {
  let drag = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, mode: e.ctrlKey ? "plane" : (e.shiftKey || e.button === 2) ? "pan" : "orbit" };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    // (the element's height: a reduced picture makes the drawing buffer smaller)
    const ch = canvas.clientHeight || canvas.height;
    const dx = (e.clientX - drag.x) / ch, dy = (e.clientY - drag.y) / ch;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.mode === "plane") { movePlane(dy); return; }
    v.edit((s) => {
      s.camera = drag.mode === "pan" ? pan(s.camera, dx, -dy) : orbit(s.camera, dx * Math.PI, dy * Math.PI);
    }, { tables: false });
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const g = v.meta.grid, diag = Math.hypot(...g.shape) * g.spacing;
    v.edit((s) => { s.camera = zoom(s.camera, Math.pow(1.1, -Math.sign(e.deltaY)), diag); }, { tables: false });
  }, { passive: false });
}
