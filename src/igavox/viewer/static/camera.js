// Camera maths: the spec's camera (position, focal point, up, vertical field
// of view or orthographic scale) and mouse orbit / zoom / pan on it.
// A camera is the spec's camera object: {projection, position, focal_point, up,
// fov, ortho_scale}.

export const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const mul = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
  a[0] * b[1] - a[1] * b[0]];
export const norm = (a) => { const n = Math.hypot(a[0], a[1], a[2]) || 1; return mul(a, 1 / n); };

// Orthonormal view basis: forward (towards the focal point), right, true up.
export function basis(cam) {
  const fwd = norm(sub(cam.focal_point, cam.position));
  let right = cross(fwd, cam.up);
  if (Math.hypot(...right) < 1e-9) right = cross(fwd, Math.abs(fwd[2]) < 0.9 ? [0, 0, 1] : [0, 1, 0]);
  right = norm(right);
  return { fwd, right, up: cross(right, fwd) };
}

// Rotate vector v about unit axis k by angle a (Rodrigues).
function rotate(v, k, a) {
  const c = Math.cos(a), s = Math.sin(a);
  return add(add(mul(v, c), mul(cross(k, v), s)), mul(k, dot(k, v) * (1 - c)));
}

// Orbit about the focal point: dx turns about the view's up, dy about its right.
export function orbit(cam, dx, dy) {
  const b = basis(cam);
  let off = sub(cam.position, cam.focal_point);
  off = rotate(off, b.up, -dx);
  let up = b.up;
  const r = norm(cross(norm(mul(off, -1)), up));
  off = rotate(off, r, -dy);
  up = rotate(up, r, -dy);
  return { ...cam, position: add(cam.focal_point, off), up };
}

// Zoom by a factor (> 1 closer): dolly for perspective, scale for orthographic. With
// diag (the grid box's diagonal) the distance to the focal point, or the scale, stays
// within 1e-4 to 1e3 diagonals: a view beyond is one the server refuses to draw.
export function zoom(cam, f, diag) {
  const clamp = (x) => (diag > 0 ? Math.min(Math.max(x, 1e-4 * diag), 1e3 * diag) : x);
  if (cam.projection === "orthographic") return { ...cam, ortho_scale: clamp(cam.ortho_scale / f) };
  const off = sub(cam.position, cam.focal_point), d = Math.hypot(...off);
  return { ...cam, position: add(cam.focal_point, mul(off, d > 0 ? clamp(d / f) / d : 1 / f)) };
}

// Pan by fractions of the view height (dx right, dy up).
export function pan(cam, dx, dy) {
  const b = basis(cam);
  const h = cam.projection === "orthographic" ? 2 * cam.ortho_scale
    : 2 * Math.hypot(...sub(cam.position, cam.focal_point)) * Math.tan(cam.fov * Math.PI / 360);
  const d = add(mul(b.right, -dx * h), mul(b.up, -dy * h));
  return { ...cam, position: add(cam.position, d), focal_point: add(cam.focal_point, d) };
}
