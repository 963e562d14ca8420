// A small line chart on a 2D canvas: values over time, one dot per value, the
// playhead as a vertical line. drawChart returns the number of points drawn.

const PAD = { l: 38, r: 6, t: 6, b: 14 };

function fmt(v) {
  const a = Math.abs(v);
  return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(2) : String(+v.toPrecision(4));
}

// xs, ys: arrays (ys may hold null: a gap); playhead: an x or null; color: CSS colour
export function drawChart(canvas, xs, ys, playhead, { color = "#4cf", label = "" } = {}) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  ctx.clearRect(0, 0, W, H);
  ctx.fillStyle = "#111"; ctx.fillRect(0, 0, W, H);
  const pts = xs.map((x, i) => [x, ys[i]]).filter(([x, y]) => Number.isFinite(x) && y !== null && Number.isFinite(y));
  let x0 = Math.min(...xs), x1 = Math.max(...xs);
  if (!(x1 > x0)) { x0 -= 0.5; x1 += 0.5; }
  let y0 = Math.min(...pts.map((p) => p[1])), y1 = Math.max(...pts.map((p) => p[1]));
  if (!pts.length) { y0 = 0; y1 = 1; }
  if (!(y1 > y0)) { const c = y0; y0 = c - (Math.abs(c) * 0.05 || 0.5); y1 = c + (Math.abs(c) * 0.05 || 0.5); }
  const X = (x) => PAD.l + (x - x0) / (x1 - x0) * (W - PAD.l - PAD.r);
  const Y = (y) => H - PAD.b - (y - y0) / (y1 - y0) * (H - PAD.t - PAD.b);
  ctx.strokeStyle = "#555"; ctx.lineWidth = 1;
  ctx.strokeRect(PAD.l + 0.5, PAD.t + 0.5, W - PAD.l - PAD.r, H - PAD.t - PAD.b);
  ctx.fillStyle = "#aaa"; ctx.font = "10px sans-serif";
  ctx.textAlign = "right"; ctx.textBaseline = "middle";
  ctx.fillText(fmt(y1), PAD.l - 3, Y(y1)); ctx.fillText(fmt(y0), PAD.l - 3, Y(y0));
  ctx.textAlign = "left"; ctx.textBaseline = "bottom";
  ctx.fillText(fmt(x0), PAD.l, H); ctx.textAlign = "right"; ctx.fillText(fmt(x1), W - PAD.r, H);
  if (label) { ctx.textAlign = "left"; ctx.textBaseline = "top"; ctx.fillText(label, PAD.l + 3, PAD.t + 2); }
  ctx.strokeStyle = color; ctx.fillStyle = color; ctx.lineWidth = 1.5;
  ctx.beginPath();
  let pen = false;
  xs.forEach((x, i) => {
    const y = ys[i];
    if (y === null || !Number.isFinite(y)) { pen = false; return; }
    if (pen) ctx.lineTo(X(x), Y(y)); else ctx.moveTo(X(x), Y(y));
    pen = true;
  });
  ctx.stroke();
  for (const [x, y] of pts) { ctx.beginPath(); ctx.arc(X(x), Y(y), 2, 0, 2 * Math.PI); ctx.fill(); }
  if (playhead !== null && playhead !== undefined && Number.isFinite(playhead)) {
    ctx.strokeStyle = "#fff"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(X(playhead) + 0.5, PAD.t); ctx.lineTo(X(playhead) + 0.5, H - PAD.b); ctx.stroke();
  }
  return pts.length;
}
