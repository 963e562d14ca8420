"""The ray-casting kernels (numba): one image of one frame, all cores.

Every rule (pixel rays, box entry, sample positions, NaN-aware trilinear
filtering, the table lookup, step correction, shading, compositing, early
termination, slices) is written down in docs/view.md; the WebGL viewer
replicates them.  Inputs are normalized by :mod:`igavox.render.raycast`
(fixed dtypes, C-contiguous) so each kernel compiles one signature.

The volumes are **padded** by one voxel on every side (NaN for the field, 0
for the labels): padded index = voxel index + 1, so the 8 neighbours of any
sample inside the box are in the array and the hot loop has no bounds
checks.  Empty-space skipping uses blocks of ``BLOCK``^3 padded voxels
(:func:`block_occupancy`): a ray finds the block of its next sample, the
sample index where it leaves that block, and either jumps there (empty
block) or runs a tight loop over the block's samples with no bookkeeping.
Blocks where every voxel is finite are marked so (code 2) and sampled by
plain trilinear interpolation, without the NaN-aware fallback.

Parameter vector ``P`` (float64), filled by ``raycast._params``:
  0-2 camera position, 3-5 forward, 6-8 right, 9-11 up, 12 tan(fov/2),
  13 aspect, 14 ortho scale, 15 orthographic (1/0), 16-18 grid origin,
  19 voxel size h, 20 step (voxels), 21 vmin, 22 vmax, 23 mode (0 field,
  1 labels), 24 volume on (1/0), 25 hidden patches (1/0), 26 shading on,
  27 ambient, 28 diffuse, 29 specular, 30 shininess, 31 early-stop opacity,
  32-34 grid shape (X, Y, Z).
Planes ``PL`` (n, 8): normal (3), point (3), kind (0 clip, 1 slice), opacity.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["render_tiles", "BLOCK"]

#: edge of an empty-space-skipping block, in (padded) voxels (VTK's space leaping uses 4)
BLOCK = 4
_SHIFT = 2           # log2(BLOCK)
_CLIP_TOL = 1e-4     # slices on a clip plane stay visible (in voxels)
_FM = {"contract"}   # fused multiply-add only: no reassociation, NaN tests stay exact
FIX = 4294967296.0   # 2^32: fixed-point scale of sample positions in the hot loop


@njit(cache=True, inline="always")
def _imin(a, b):
    return a if a < b else b


@njit(cache=True, inline="always")
def _imax(a, b):
    return a if a > b else b


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _nan_trilinear(v000, v001, v010, v011, v100, v101, v110, v111, ax, ay, az):
    """Rule 5 when a corner is NaN: (sum of w v over the finite corners / sum of w, sum of w)."""
    bx, by, bz = 1.0 - ax, 1.0 - ay, 1.0 - az
    acc = 0.0
    w = 0.0
    if v000 == v000:
        acc += bz * by * bx * v000
        w += bz * by * bx
    if v001 == v001:
        acc += bz * by * ax * v001
        w += bz * by * ax
    if v010 == v010:
        acc += bz * ay * bx * v010
        w += bz * ay * bx
    if v011 == v011:
        acc += bz * ay * ax * v011
        w += bz * ay * ax
    if v100 == v100:
        acc += az * by * bx * v100
        w += az * by * bx
    if v101 == v101:
        acc += az * by * ax * v101
        w += az * by * ax
    if v110 == v110:
        acc += az * ay * bx * v110
        w += az * ay * bx
    if v111 == v111:
        acc += az * ay * ax * v111
        w += az * ay * ax
    if w > 0.0:
        return acc / w, w
    return 0.0, 0.0


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _trilinear(flat, Yp, Xp, ip, jp, kp, ax, ay, az):
    """NaN-aware trilinear at padded lower corner (ip, jp, kp) of the flattened padded
    volume (rows of ``Xp``, planes of ``Yp`` rows); returns (value, weight sum)."""
    # unsigned offsets: no negative-index wraparound code on the 8 loads
    b = np.uint64((kp * Yp + jp) * Xp + ip)
    one, sy, sz = np.uint64(1), np.uint64(Xp), np.uint64(Xp * Yp)
    v000 = flat[b]
    v001 = flat[b + one]
    v010 = flat[b + sy]
    v011 = flat[b + sy + one]
    v100 = flat[b + sz]
    v101 = flat[b + sz + one]
    v110 = flat[b + sz + sy]
    v111 = flat[b + sz + sy + one]
    s = v000 + v001 + v010 + v011 + v100 + v101 + v110 + v111
    if s == s:                              # all 8 finite: plain trilinear
        c00 = v000 + ax * (v001 - v000)
        c01 = v010 + ax * (v011 - v010)
        c10 = v100 + ax * (v101 - v100)
        c11 = v110 + ax * (v111 - v110)
        c0 = c00 + ay * (c01 - c00)
        c1 = c10 + ay * (c11 - c10)
        return c0 + az * (c1 - c0), 1.0
    return _nan_trilinear(v000, v001, v010, v011, v100, v101, v110, v111, ax, ay, az)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _corner(n, u):
    """Padded lower-corner index and fraction of voxel coordinate u (clamped into the array)."""
    f = math.floor(u)
    i = int(f) + 1
    if i < 0:
        return 0, 0.0
    if i > n:
        return n, 1.0
    return i, u - f


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _nearest(n, u):
    """Padded index of the nearest voxel, floor(u + 0.5) + 1, clamped into the array."""
    return _imin(_imax(int(math.floor(u + 0.5)) + 1, 0), n + 1)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _is_hidden(lab, vis, X, Y, Z, ux, uy, uz):
    """Field view: the nearest voxel belongs to a hidden patch (not: is outside)."""
    L = lab[_nearest(Z, uz), _nearest(Y, uy), _nearest(X, ux)]
    return L != 0 and vis[L] == 0


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _value_safe(vol, lab, vis, labels_view, hidden, ux, uy, uz, centre):
    """The shading value at u (any u): the field (empty -> ``centre``) or the label mask."""
    Z, Y, X = lab.shape[0] - 2, lab.shape[1] - 2, lab.shape[2] - 2
    if labels_view:
        acc = 0.0
        fx, fy, fz = math.floor(ux), math.floor(uy), math.floor(uz)
        for dk in range(2):
            k = int(fz) + 1 + dk
            if k < 0 or k > Z + 1:
                continue
            wz = (uz - fz) if dk else 1.0 - (uz - fz)
            for dj in range(2):
                j = int(fy) + 1 + dj
                if j < 0 or j > Y + 1:
                    continue
                wzy = wz * ((uy - fy) if dj else 1.0 - (uy - fy))
                for di in range(2):
                    i = int(fx) + 1 + di
                    if 0 <= i <= X + 1 and vis[lab[k, j, i]]:
                        acc += wzy * ((ux - fx) if di else 1.0 - (ux - fx))
        return acc
    Z, Y, X = vol.shape[0] - 2, vol.shape[1] - 2, vol.shape[2] - 2
    if not (-1.0 <= ux < X and -1.0 <= uy < Y and -1.0 <= uz < Z):
        return centre
    ip, ax = _corner(X, ux)
    jp, ay = _corner(Y, uy)
    kp, az = _corner(Z, uz)
    v, w = _trilinear(vol.reshape(-1), vol.shape[1], vol.shape[2], ip, jp, kp, ax, ay, az)
    if w < 0.5:
        return centre
    if hidden and _is_hidden(lab, vis, X, Y, Z, ux, uy, uz):
        return centre
    return v


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _shade(vol, lab, vis, P, ux, uy, uz, centre, dx, dy, dz, rgba):
    """Phong with a headlight on ``rgba[:3]`` (in place); gradient by central differences."""
    lv, hid = P[23] > 0.5, P[25] > 0.5
    gx = _value_safe(vol, lab, vis, lv, hid, ux + 1.0, uy, uz, centre) - \
        _value_safe(vol, lab, vis, lv, hid, ux - 1.0, uy, uz, centre)
    gy = _value_safe(vol, lab, vis, lv, hid, ux, uy + 1.0, uz, centre) - \
        _value_safe(vol, lab, vis, lv, hid, ux, uy - 1.0, uz, centre)
    gz = _value_safe(vol, lab, vis, lv, hid, ux, uy, uz + 1.0, centre) - \
        _value_safe(vol, lab, vis, lv, hid, ux, uy, uz - 1.0, centre)
    g = math.sqrt(gx * gx + gy * gy + gz * gz)
    if not g > 0.0:
        return
    c = abs(gx * dx + gy * dy + gz * dz) / g
    lit = P[27] + P[28] * c
    spec = P[29] * c ** P[30]
    for m in range(3):
        rgba[m] = min(rgba[m] * lit + spec, 1.0)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _lookup(tf, x, rgba):
    """Linear lookup of the 256-row table at x (clamped to [0, 1]) into rgba."""
    s = 255.0 * min(max(x, 0.0), 1.0)
    i = _imin(int(s), 254)
    f = s - i
    for m in range(4):
        rgba[m] = tf[i, m] + f * (tf[i + 1, m] - tf[i, m])


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _sample_at(vol, lab, vis, tf, ltab, P, ux, uy, uz, rgba):
    """RGBA (one-voxel alpha) and value at voxel coordinates u; rgba[3] = -1 when empty."""
    X, Y, Z = int(P[32]), int(P[33]), int(P[34])
    if P[23] > 0.5:
        L = lab[_nearest(Z, uz), _nearest(Y, uy), _nearest(X, ux)]
        if vis[L] == 0:
            rgba[3] = -1.0
            return 0.0
        for m in range(4):
            rgba[m] = ltab[L, m]
        return 0.0
    ip, ax = _corner(X, ux)
    jp, ay = _corner(Y, uy)
    kp, az = _corner(Z, uz)
    v, w = _trilinear(vol.reshape(-1), vol.shape[1], vol.shape[2], ip, jp, kp, ax, ay, az)
    if w < 0.5 or (P[25] > 0.5 and _is_hidden(lab, vis, X, Y, Z, ux, uy, uz)):
        rgba[3] = -1.0
        return 0.0
    _lookup(tf, (v - P[21]) / (P[22] - P[21]), rgba)
    return v


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _first_at(t0, dt, x, strict):
    """Smallest k >= 0 with t_k = t0 + (k + 0.5) dt >= x (> x when ``strict``), exactly."""
    r = (x - t0) / dt - 0.5
    if not r > 0.0:
        k = 0
    elif r > 4e18:
        return 1 << 62
    else:
        k = int(math.ceil(r))
    # the estimate can be one off by rounding: settle it on the sample positions themselves
    while k > 0 and (t0 + (k - 0.5) * dt > x if strict else t0 + (k - 0.5) * dt >= x):
        k -= 1
    while t0 + (k + 0.5) * dt < x or (strict and t0 + (k + 0.5) * dt == x):
        k += 1
    return k


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _slice_rgba(vol, lab, vis, tf, ltab, P, PL, ox, oy, oz, dx, dy, dz, tsl, rgba):
    """The slice's colour at ray parameter tsl (rgba[3] = -1 when not drawn)."""
    o, h = P[16:19], P[19]
    px, py, pz = ox + tsl * dx, oy + tsl * dy, oz + tsl * dz
    for p in range(PL.shape[0]):
        if PL[p, 6] < 0.5:
            s = (px - PL[p, 3]) * PL[p, 0] + (py - PL[p, 4]) * PL[p, 1] + \
                (pz - PL[p, 5]) * PL[p, 2]
            if s < -_CLIP_TOL * h:
                rgba[3] = -1.0
                return
    _sample_at(vol, lab, vis, tf, ltab, P, (px - o[0]) / h - 0.5, (py - o[1]) / h - 0.5,
               (pz - o[2]) / h - 0.5, rgba)


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def render_tiles(vol, lab, vis, occ, tf, tab, ltab, P, PL, tiles, t0, t1, img):
    """Ray cast tiles ``t0 .. t1 - 1`` of ``img`` (H, W, 4) float64: premultiplied RGB
    and opacity per pixel.  The GIL is released: threads run disjoint tile ranges.

    ``vol`` (Z+2, Y+2, X+2) float32 and ``lab`` (Z+2, Y+2, X+2) uint32 are
    padded; ``occ`` is :func:`igavox.render.occupancy.block_occupancy`'s;
    ``tf`` (256, 4) float32 is the transfer function's table and ``tab``
    (256, 8) float64 the same rows followed by the difference to the next
    row (the lerp of rule 6 as one multiply-add).  ``tiles`` (n, 4) int64
    are image tiles ``j0, j1, i0, i1`` (row 0 at the top): the rays of a
    small tile share their voxels in the caches.

    The whole hot path is in this one function.

    Everything a pixel does per sample is written out here rather than in
    helpers: a numba call that passes arrays costs two atomic reference-count
    updates per array (and the threads fight over those cache lines), which
    was most of the time per sample.  Helpers taking arrays are only called
    on the rare paths (slices, shading).
    """
    H, W = img.shape[0], img.shape[1]
    th, aspect, scale = P[12], P[13], P[14]
    ortho = P[15] > 0.5
    h, step, stop = P[19], P[20], P[31]
    dt = step * h
    ox0, oy0, oz0 = P[16], P[17], P[18]
    X, Y, Z = int(P[32]), int(P[33]), int(P[34])
    hx, hy, hz = ox0 + X * h, oy0 + Y * h, oz0 + Z * h
    labels_view, hidden, shading = P[23] > 0.5, P[25] > 0.5, P[26] > 0.5
    fast = not (labels_view or hidden or shading)
    volume = P[24] > 0.5
    vmin, s255 = P[21], 255.0 / (P[22] - P[21])
    ts = np.empty(3)
    so = np.empty(3)
    rgba = np.empty(4)
    volf, labf, occf, tff = vol.reshape(-1), lab.reshape(-1), occ.reshape(-1), tab.reshape(-1)
    Yp, Xp = vol.shape[1], vol.shape[2]              # field (a 1^3 dummy in the label view)
    LYp, LXp = lab.shape[1], lab.shape[2]
    BY, BX = occ.shape[1], occ.shape[2]
    one, sY, sZ = np.uint64(1), np.uint64(Xp), np.uint64(Xp * Yp)
    two, three, four = np.uint64(2), np.uint64(3), np.uint64(4)
    five, six, seven = np.uint64(5), np.uint64(6), np.uint64(7)
    z32, o32 = np.float32(0.0), np.float32(1.0)
    LOW, IFIX = np.int64(0xFFFFFFFF), np.float32(1.0 / FIX)
    B = BLOCK
    idt = 1.0 / dt
    npl = PL.shape[0]
    for tt in range(t0, t1):
        j0, j1, i0, i1 = tiles[tt, 0], tiles[tt, 1], tiles[tt, 2], tiles[tt, 3]
        for j in range(j0, j1):
          sy = 1.0 - 2.0 * (j + 0.5) / H
          for i in range(i0, i1):
              # -- the pixel's ray (rule 2)
              sx = (2.0 * (i + 0.5) / W - 1.0) * aspect
              if ortho:
                  ox = P[0] + scale * (sx * P[6] + sy * P[9])
                  oy = P[1] + scale * (sx * P[7] + sy * P[10])
                  oz = P[2] + scale * (sx * P[8] + sy * P[11])
                  dx, dy, dz = P[3], P[4], P[5]
              else:
                  ox, oy, oz = P[0], P[1], P[2]
                  dx = P[3] + th * (sx * P[6] + sy * P[9])
                  dy = P[4] + th * (sx * P[7] + sy * P[10])
                  dz = P[5] + th * (sx * P[8] + sy * P[11])
                  n = math.sqrt(dx * dx + dy * dy + dz * dz)
                  dx, dy, dz = dx / n, dy / n, dz / n
              img[j, i, 0] = img[j, i, 1] = img[j, i, 2] = img[j, i, 3] = 0.0
              # -- box interval by slabs (rule 3)
              t0, t1 = -1e300, 1e300
              miss = False
              for a in range(3):
                  oa = ox if a == 0 else (oy if a == 1 else oz)
                  da = dx if a == 0 else (dy if a == 1 else dz)
                  lo = ox0 if a == 0 else (oy0 if a == 1 else oz0)
                  hi = hx if a == 0 else (hy if a == 1 else hz)
                  if da == 0.0:
                      if oa < lo or oa > hi:
                          miss = True
                      continue
                  ta, tb = (lo - oa) / da, (hi - oa) / da
                  if ta > tb:
                      ta, tb = tb, ta
                  t0, t1 = max(t0, ta), min(t1, tb)
              if not ortho:
                  t0 = max(t0, 0.0)
              if miss or not t0 < t1:
                  continue
              # -- clip planes cut [ca, cb]; slices inside the box, sorted by t (rules 3, 11)
              ca, cb = t0, t1
              ns = 0
              for p in range(npl):
                  n0, n1, n2 = PL[p, 0], PL[p, 1], PL[p, 2]
                  num = (ox - PL[p, 3]) * n0 + (oy - PL[p, 4]) * n1 + (oz - PL[p, 5]) * n2
                  den = dx * n0 + dy * n1 + dz * n2
                  if PL[p, 6] < 0.5:                       # clip: keep num + t den >= 0
                      if abs(den) < 1e-12:
                          if num < 0.0:
                              cb = -1e300
                      elif den > 0.0:
                          ca = max(ca, -num / den)
                      else:
                          cb = min(cb, -num / den)
                  elif abs(den) >= 1e-12:
                      tsl = -num / den
                      if t0 <= tsl <= t1:
                          ts[ns], so[ns] = tsl, PL[p, 7]
                          ns += 1
              for a in range(ns):
                  for b in range(a + 1, ns):
                      if ts[b] < ts[a]:
                          ts[a], ts[b] = ts[b], ts[a]
                          so[a], so[b] = so[b], so[a]
              # -- samples t_k = t0 + (k + 0.5) dt in [ca, cb] (rule 4)
              if volume and ca <= cb:
                  k = _first_at(t0, dt, ca, False)
                  kend = _first_at(t0, dt, cb, True)
              else:
                  k = kend = 0
              # padded voxel coordinates along the ray: q(t) = Q + t D (= u + 1, >= 0 in the box)
              Qx, Qy, Qz = (ox - ox0) / h + 0.5, (oy - oy0) / h + 0.5, (oz - oz0) / h + 0.5
              Dx, Dy, Dz = dx / h, dy / h, dz / h
              iDx = 1.0 / Dx if Dx != 0.0 else 0.0
              iDy = 1.0 / Dy if Dy != 0.0 else 0.0
              iDz = 1.0 / Dz if Dz != 0.0 else 0.0
              # one step in fixed point (rounded: the drift is then < 1e-7 voxel per 1000 steps)
              FSx = np.int64(math.floor(dt * Dx * FIX + 0.5))
              FSy = np.int64(math.floor(dt * Dy * FIX + 0.5))
              FSz = np.int64(math.floor(dt * Dz * FIX + 0.5))
              C0 = C1 = C2 = A = 0.0
              for si in range(ns + 1):
                  # the samples in front of the next slice, then the slice (rule 11)
                  klim = kend if si == ns else max(min(_first_at(t0, dt, ts[si], False), kend), k)
                  while k < klim and A < stop:
                      # -- the block of sample k (the block of its padded lower corner)
                      t = t0 + (k + 0.5) * dt
                      ip = min(max(int(Qx + t * Dx), 0), X)
                      jp = min(max(int(Qy + t * Dy), 0), Y)
                      kp = min(max(int(Qz + t * Dz), 0), Z)
                      bi, bj, bk = ip >> _SHIFT, jp >> _SHIFT, kp >> _SHIFT
                      o = occf[np.uint64((bk * BY + bj) * BX + bi)]
                      if o > 2 or (o == 2 and not fast):
                          # empty, and so is the cube of blocks within hw = o - 2 of it: jump
                          # to the first sample past the cube (rule 12; see igavox.render.
                          # occupancy on rounding at the exit face)
                          hw = o - 2
                          te = 1e300
                          if Dx > 0.0:
                              te = min(te, ((bi + hw + 1) * B - Qx) * iDx)
                          elif Dx < 0.0:
                              te = min(te, ((bi - hw) * B - Qx) * iDx)
                          if Dy > 0.0:
                              te = min(te, ((bj + hw + 1) * B - Qy) * iDy)
                          elif Dy < 0.0:
                              te = min(te, ((bj - hw) * B - Qy) * iDy)
                          if Dz > 0.0:
                              te = min(te, ((bk + hw + 1) * B - Qz) * iDz)
                          elif Dz < 0.0:
                              te = min(te, ((bk - hw) * B - Qz) * iDz)
                          r = (te - t0) * idt - 0.5
                          k = klim if r >= klim else min(max(int(math.ceil(r)), k + 1), klim)
                          continue
                      # the sample loops look up each sample's block themselves and stop
                      # only where the kind of block changes, not at every block face
                      if fast:
                          # -- the hot loop: drawn blocks, plain field view (the NaN-aware
                          # trilinear only in blocks with a NaN in their window).
                          # Positions in fixed point, 32 fraction bits (q > 0 in the box): the
                          # voxel is a shift, the weight a mask, and a step three integer adds
                          # (drift over a ray < 1e-7 voxel).  Float<->int conversions were the
                          # bottleneck; for that reason too the lerps are float32 like the
                          # volume (weights to 6e-8), the table lookup float64.
                          kin = k
                          t = t0 + (k + 0.5) * dt
                          px = np.int64((Qx + t * Dx) * FIX)
                          py = np.int64((Qy + t * Dy) * FIX)
                          pz = np.int64((Qz + t * Dz) * FIX)
                          while k < klim:
                              ip = min(px >> 32, X)
                              jp = min(py >> 32, Y)
                              kp = min(pz >> 32, Z)
                              ob = occf[np.uint64(((kp >> _SHIFT) * BY + (jp >> _SHIFT)) * BX +
                                                  (ip >> _SHIFT))]
                              if ob >= 2:
                                  if ob > 2:
                                      break          # far from anything drawn: jump
                                  # an empty block next to a drawn one: stepping through it
                                  # costs less than leaving the loop for a jump of <= 4 voxels
                                  k += 1
                                  px, py, pz = px + FSx, py + FSy, pz + FSz
                                  continue
                              k += 1
                              ax = np.float32(px & LOW) * IFIX
                              ay = np.float32(py & LOW) * IFIX
                              az = np.float32(pz & LOW) * IFIX
                              px, py, pz = px + FSx, py + FSy, pz + FSz
                              bb = np.uint64((kp * Yp + jp) * Xp + ip)
                              v000 = volf[bb]
                              v001 = volf[bb + one]
                              v010 = volf[bb + sY]
                              v011 = volf[bb + sY + one]
                              v100 = volf[bb + sZ]
                              v101 = volf[bb + sZ + one]
                              v110 = volf[bb + sZ + sY]
                              v111 = volf[bb + sZ + sY + one]
                              wsum = o32
                              if ob == 0:
                                  s8 = v000 + v001 + v010 + v011 + v100 + v101 + v110 + v111
                                  if s8 != s8:
                                      # rule 5 without branches: trilinear(v m) /
                                      # trilinear(m), m the inside mask
                                      m000 = o32 if v000 == v000 else z32
                                      m001 = o32 if v001 == v001 else z32
                                      m010 = o32 if v010 == v010 else z32
                                      m011 = o32 if v011 == v011 else z32
                                      m100 = o32 if v100 == v100 else z32
                                      m101 = o32 if v101 == v101 else z32
                                      m110 = o32 if v110 == v110 else z32
                                      m111 = o32 if v111 == v111 else z32
                                      c00 = m000 + ax * (m001 - m000)
                                      c01 = m010 + ax * (m011 - m010)
                                      c10 = m100 + ax * (m101 - m100)
                                      c11 = m110 + ax * (m111 - m110)
                                      c0 = c00 + ay * (c01 - c00)
                                      c1 = c10 + ay * (c11 - c10)
                                      wsum = c0 + az * (c1 - c0)
                                      if wsum < 0.5:
                                          continue
                                      v000 = v000 if v000 == v000 else z32
                                      v001 = v001 if v001 == v001 else z32
                                      v010 = v010 if v010 == v010 else z32
                                      v011 = v011 if v011 == v011 else z32
                                      v100 = v100 if v100 == v100 else z32
                                      v101 = v101 if v101 == v101 else z32
                                      v110 = v110 if v110 == v110 else z32
                                      v111 = v111 if v111 == v111 else z32
                              c00 = v000 + ax * (v001 - v000)
                              c01 = v010 + ax * (v011 - v010)
                              c10 = v100 + ax * (v101 - v100)
                              c11 = v110 + ax * (v111 - v110)
                              c0 = c00 + ay * (c01 - c00)
                              c1 = c10 + ay * (c11 - c10)
                              v = np.float64(c0 + az * (c1 - c0))
                              if wsum != o32:
                                  v /= np.float64(wsum)
                              s = min(max((v - vmin) * s255, 0.0), 255.0)
                              ti = min(int(s), 254)
                              f = s - ti
                              r0 = np.uint64(8 * ti)   # rgba, then next row - this
                              a = tff[r0 + three] + f * tff[r0 + seven]
                              if a <= 0.0:
                                  continue
                              if step != 1.0:
                                  a = 1.0 - (1.0 - a) ** step
                              w = a * (1.0 - A)
                              C0 += w * (tff[r0] + f * tff[r0 + four])
                              C1 += w * (tff[r0 + one] + f * tff[r0 + five])
                              C2 += w * (tff[r0 + two] + f * tff[r0 + six])
                              A += w
                              if A >= stop:
                                  break
                          if k == kin:
                              # the fixed-point position put sample k in a far empty block
                              # (rounding at a face): it is empty there, skip it, so that
                              # the loop always moves on
                              k += 1
                          continue
                      # -- drawn blocks in any other view: hidden patches, shading, labels
                      while k < klim:
                          t = t0 + (k + 0.5) * dt
                          qx, qy, qz = Qx + t * Dx, Qy + t * Dy, Qz + t * Dz
                          ip = min(max(int(qx), 0), X)
                          jp = min(max(int(qy), 0), Y)
                          kp = min(max(int(qz), 0), Z)
                          o = occf[np.uint64(((kp >> _SHIFT) * BY + (jp >> _SHIFT)) * BX +
                                             (ip >> _SHIFT))]
                          if o >= 2:
                              break
                          k += 1
                          v = 0.0
                          if labels_view or hidden:
                              # nearest voxel: floor(u + 0.5) + 1 = floor(q + 0.5) (rules 5, 7)
                              L = labf[np.uint64((min(max(int(qz + 0.5), 0), Z + 1) * LYp +
                                                  min(max(int(qy + 0.5), 0), Y + 1)) * LXp +
                                                 min(max(int(qx + 0.5), 0), X + 1))]
                              if labels_view:
                                  a = ltab[L, 3]
                                  if vis[L] == 0 or a <= 0.0:
                                      continue
                                  rgba[0], rgba[1], rgba[2] = ltab[L, 0], ltab[L, 1], ltab[L, 2]
                              elif L != 0 and vis[L] == 0:
                                  continue
                          if not labels_view:
                              # (a call, so array reference counts: this path also shades or
                              # looks labels up per sample, and one copy of the loop body
                              # keeps compile time down)
                              v, wsum = _trilinear(volf, Yp, Xp, ip, jp, kp, qx - ip, qy - jp,
                                                   qz - kp)
                              if wsum < 0.5:
                                  continue
                              s = min(max((v - vmin) * s255, 0.0), 255.0)
                              ti = min(int(s), 254)
                              f = s - ti
                              r0 = np.uint64(8 * ti)
                              a = tff[r0 + three] + f * tff[r0 + seven]
                              if a <= 0.0:
                                  continue
                              rgba[0] = tff[r0] + f * tff[r0 + four]
                              rgba[1] = tff[r0 + one] + f * tff[r0 + five]
                              rgba[2] = tff[r0 + two] + f * tff[r0 + six]
                          if step != 1.0:
                              a = 1.0 - (1.0 - a) ** step
                          if shading:
                              _shade(vol, lab, vis, P, qx - 1.0, qy - 1.0, qz - 1.0, v, dx, dy,
                                     dz, rgba)
                          w = a * (1.0 - A)
                          C0 += w * rgba[0]
                          C1 += w * rgba[1]
                          C2 += w * rgba[2]
                          A += w
                          if A >= stop:
                              break
                  if A >= stop or si == ns:
                      break
                  _slice_rgba(vol, lab, vis, tf, ltab, P, PL, ox, oy, oz, dx, dy, dz, ts[si], rgba)
                  if rgba[3] >= 0.0:
                      a = so[si] * (1.0 - A)
                      C0 += a * rgba[0]
                      C1 += a * rgba[1]
                      C2 += a * rgba[2]
                      A += a
              img[j, i, 0], img[j, i, 1], img[j, i, 2], img[j, i, 3] = C0, C1, C2, A
