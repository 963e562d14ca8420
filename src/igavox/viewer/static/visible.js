// Which field bricks a view needs (bricks.js): those holding the model (the
// occupancy) whose box meets the view frustum, is not wholly on the clipped side of
// a clip plane and, when the volume is off, is crossed by a slice plane; nearest to
// the eye first (a budget smaller than the view takes the nearest).

import { basis, dot, sub } from "./camera.js";

// occupied bricks from the occupancy grid (Uint8Array, blocks of `block` voxels,
// shape [oz, oy, ox]): 1 where a block inside the brick holds the model (a block is
// grown by one voxel: the brick's apron is covered). Bricks are a whole number of blocks.
export function occupiedBricks(occ, occShape, block, size, counts) {
  const [oz, oy, ox] = occShape, k = size / block, [nz, ny, nx] = counts;
  const out = new Uint8Array(nz * ny * nx);
  for (let z = 0; z < oz; z++) {
    const bz = Math.floor(z / k);
    for (let y = 0; y < oy; y++) {
      const by = Math.floor(y / k), row = (z * oy + y) * ox;
      for (let x = 0; x < ox; x++) {
        if (occ[row + x]) out[(bz * ny + by) * nx + Math.floor(x / k)] = 1;
      }
    }
  }
  return out;
}

// the brick indices [z, y, x] a view of spec needs on a W x H picture, nearest first
export function visibleBricks(spec, meta, size, counts, occupied, W, H) {
  const g = meta.grid, h = g.spacing, [nz, ny, nx] = counts;
  const [X, Y, Z] = g.shape;         // voxels per axis (x, y, z)
  const cam = spec.camera, b = basis(cam), eye = cam.position;
  const aspect = W / H, ortho = cam.projection === "orthographic";
  const th = Math.tan(cam.fov * Math.PI / 360), os = cam.ortho_scale || 1;
  const planes = (spec.planes || []).filter((p) => p.enabled).slice(0, 3);
  const clips = planes.filter((p) => p.mode !== "slice"), slices = planes.filter((p) => p.mode === "slice");
  const volumeOn = spec.volume !== false;
  const out = [];
  const c = new Array(8);
  for (let bz = 0; bz < nz; bz++) for (let by = 0; by < ny; by++) for (let bx = 0; bx < nx; bx++) {
    if (!occupied[(bz * ny + by) * nx + bx]) continue;
    // the brick's box in world coordinates (its apron reaches half a voxel beyond:
    // a sample there filters with its texels)
    const lo = [g.origin[0] + (bx * size - 0.5) * h, g.origin[1] + (by * size - 0.5) * h, g.origin[2] + (bz * size - 0.5) * h];
    const hi = [g.origin[0] + (Math.min((bx + 1) * size, X) + 0.5) * h, g.origin[1] + (Math.min((by + 1) * size, Y) + 0.5) * h,
      g.origin[2] + (Math.min((bz + 1) * size, Z) + 0.5) * h];
    for (let i = 0; i < 8; i++) c[i] = [i & 1 ? hi[0] : lo[0], i & 2 ? hi[1] : lo[1], i & 4 ? hi[2] : lo[2]];
    if (!inFrustum(c, eye, b, ortho, th, os, aspect)) continue;
    if (clips.some((p) => c.every((q) => dot(sub(q, p.point), p.normal) < 0))) continue;
    if (!volumeOn && !slices.some((p) => crosses(c, p))) continue;
    const mid = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2], d = sub(mid, eye);
    out.push({ b: [bz, by, bx], d: dot(d, d) });
  }
  out.sort((p, q) => p.d - q.d);
  return out.map((p) => p.b);
}

const crosses = (c, p) => {
  let neg = false, pos = false;
  for (const q of c) { const s = dot(sub(q, p.point), p.normal); if (s <= 0) neg = true; if (s >= 0) pos = true; }
  return neg && pos;
};

// a box (its corners) not wholly outside one plane of the frustum (conservative)
function inFrustum(c, eye, b, ortho, th, os, aspect) {
  const r = [], u = [], f = [];
  for (const q of c) { const d = sub(q, eye); r.push(dot(d, b.right)); u.push(dot(d, b.up)); f.push(dot(d, b.fwd)); }
  if (ortho) {
    const ex = os * aspect;
    return !(r.every((v) => v > ex) || r.every((v) => v < -ex) || u.every((v) => v > os) || u.every((v) => v < -os));
  }
  if (f.every((v) => v <= 0)) return false;
  const ex = th * aspect;
  return !(r.every((v, i) => v > f[i] * ex) || r.every((v, i) => v < -f[i] * ex)
    || u.every((v, i) => v > f[i] * th) || u.every((v, i) => v < -f[i] * th));
}
