"""The ray-casting kernel (numba): one image of one frame, all cores.

Every rule (pixel rays, box entry, sample positions, NaN-aware trilinear
filtering, the table lookup, step correction, shading, compositing, early
termination, slices) is written down in docs/view.md; the WebGL viewer
replicates them.  Inputs are normalized by :mod:`igavox.render.raycast`
(fixed dtypes, C-contiguous) so the kernel compiles one signature.

The volumes are **padded** by one voxel on every side (NaN for the field, 0
for the labels): padded index = voxel index + 1, so the 8 neighbours of any
sample inside the box are in the array and the hot loop has no bounds
checks.  Empty-space skipping uses blocks of ``BLOCK``^3 padded voxels
(:func:`igavox.render.occupancy.block_occupancy`): a ray finds the block of
its next sample, the sample index where it leaves that block, and either
jumps there (empty block) or runs a tight loop over the block's samples with
no bookkeeping.  Blocks where every voxel is finite are marked so (code 1)
and sampled by plain trilinear interpolation, without the NaN-aware fallback.

The view comes as the parameter vector ``P`` and the plane rows ``PL``
(float64), whose slots are named in :mod:`igavox.render.params`; the rare
paths (slices, shading, the label view's filtering) call the helpers of
:mod:`igavox.render.sampling`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..jit import CONTRACT
from .params import (ASPECT, CAM_FWD, CAM_POS, CAM_RIGHT, CAM_UP, FOV_TAN, GRID_ORIGIN,
                     GRID_SHAPE, HIDDEN_ON, ISO_COLOR_ON, ISO_ON, ISO_OPACITY, ISO_VALUE, CMIN, CMAX, LABELS_VIEW, ORTHO, ORTHO_SCALE, PLANE_KIND,
                     PLANE_NORMAL, PLANE_OPACITY, PLANE_POINT, SHADE_ON, STEP, STOP_OPACITY,
                     VMAX, VMIN, VOLUME_ON, VOXEL_SIZE)
from .sampling import first_at, shade, slice_rgba, trilinear, value_at

__all__ = ["render_tiles", "BLOCK"]

#: edge of an empty-space-skipping block, in (padded) voxels (VTK's space leaping uses 4)
BLOCK = 4
_SHIFT = 2           # log2(BLOCK)
_FM = CONTRACT       # fused multiply-add only: no reassociation, NaN tests stay exact
FIX = 4294967296.0   # 2^32: fixed-point scale of sample positions in the hot loop


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def render_tiles(vol, cvol, lab, vis, occ, tf, tab, ltab, P, PL, tiles, t0, t1, img):
    """Ray cast tiles ``t0 .. t1 - 1`` of ``img`` (H, W, 4) float64: premultiplied RGB
    and opacity per pixel.  The GIL is released: threads run disjoint tile ranges.

    ``vol`` (Z+2, Y+2, X+2) float32 and ``lab`` (Z+2, Y+2, X+2) uint32 are
    padded, as is ``cvol``, the field colouring the isosurface (a 1^3 dummy
    when none does); ``occ`` is :func:`igavox.render.occupancy.block_occupancy`'s;
    ``tf`` (256, 4) float32 is the transfer function's table and ``tab``
    (256, 8) float64 the same rows followed by the difference to the next
    row (the lerp of rule 6 as one multiply-add).  ``tiles`` (n, 4) int64
    are image tiles ``j0, j1, i0, i1`` (row 0 at the top): the rays of a
    small tile share their voxels in the caches.  ``P`` (N_PARAMS,) and ``PL``
    (n, PLANE_WIDTH) float64 are the view and its enabled planes, read by the
    slot names of :mod:`igavox.render.params`.

    The whole hot path is in this one function.

    Everything a pixel does per sample is written out here rather than in
    helpers: a numba call that passes arrays costs two atomic reference-count
    updates per array (and the threads fight over those cache lines), which
    would be most of the time per sample.  Helpers taking arrays are only called
    on the rare paths (slices, shading).
    """
    H, W = img.shape[0], img.shape[1]
    th, aspect, scale = P[FOV_TAN], P[ASPECT], P[ORTHO_SCALE]
    ortho = P[ORTHO] > 0.5
    h, step, stop = P[VOXEL_SIZE], P[STEP], P[STOP_OPACITY]
    dt = step * h
    ox0, oy0, oz0 = P[GRID_ORIGIN], P[GRID_ORIGIN + 1], P[GRID_ORIGIN + 2]
    X, Y, Z = int(P[GRID_SHAPE]), int(P[GRID_SHAPE + 1]), int(P[GRID_SHAPE + 2])
    hx, hy, hz = ox0 + X * h, oy0 + Y * h, oz0 + Z * h
    labels_view, hidden, shading = P[LABELS_VIEW] > 0.5, P[HIDDEN_ON] > 0.5, P[SHADE_ON] > 0.5
    iso_on, iso, iso_op = P[ISO_ON] > 0.5, P[ISO_VALUE], P[ISO_OPACITY]
    iso_color, cmin, cmax = P[ISO_COLOR_ON] > 0.5, P[CMIN], P[CMAX]
    fast = not (labels_view or hidden or shading or iso_on)
    volume = P[VOLUME_ON] > 0.5
    vmin, s255 = P[VMIN], 255.0 / (P[VMAX] - P[VMIN])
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
                  ox = P[CAM_POS] + scale * (sx * P[CAM_RIGHT] + sy * P[CAM_UP])
                  oy = P[CAM_POS + 1] + scale * (sx * P[CAM_RIGHT + 1] + sy * P[CAM_UP + 1])
                  oz = P[CAM_POS + 2] + scale * (sx * P[CAM_RIGHT + 2] + sy * P[CAM_UP + 2])
                  dx, dy, dz = P[CAM_FWD], P[CAM_FWD + 1], P[CAM_FWD + 2]
              else:
                  ox, oy, oz = P[CAM_POS], P[CAM_POS + 1], P[CAM_POS + 2]
                  dx = P[CAM_FWD] + th * (sx * P[CAM_RIGHT] + sy * P[CAM_UP])
                  dy = P[CAM_FWD + 1] + th * (sx * P[CAM_RIGHT + 1] + sy * P[CAM_UP + 1])
                  dz = P[CAM_FWD + 2] + th * (sx * P[CAM_RIGHT + 2] + sy * P[CAM_UP + 2])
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
                  n0 = PL[p, PLANE_NORMAL]
                  n1, n2 = PL[p, PLANE_NORMAL + 1], PL[p, PLANE_NORMAL + 2]
                  num = (ox - PL[p, PLANE_POINT]) * n0 + (oy - PL[p, PLANE_POINT + 1]) * n1 + \
                      (oz - PL[p, PLANE_POINT + 2]) * n2
                  den = dx * n0 + dy * n1 + dz * n2
                  if PL[p, PLANE_KIND] < 0.5:              # clip: keep num + t den >= 0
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
                          ts[ns], so[ns] = tsl, PL[p, PLANE_OPACITY]
                          ns += 1
              for a in range(ns):
                  for b in range(a + 1, ns):
                      if ts[b] < ts[a]:
                          ts[a], ts[b] = ts[b], ts[a]
                          so[a], so[b] = so[b], so[a]
              # -- samples t_k = t0 + (k + 0.5) dt in [ca, cb] (rule 4)
              if volume and ca <= cb:
                  k = first_at(t0, dt, ca, False)
                  kend = first_at(t0, dt, cb, True)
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
              kprev, vprev = -2, 0.0       # the isosurface view's last non-empty sample
              for si in range(ns + 1):
                  # the samples in front of the next slice, then the slice (rule 11)
                  klim = kend if si == ns else max(min(first_at(t0, dt, ts[si], False), kend), k)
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
                          # (drift over a ray < 1e-7 voxel): float<->int conversions would
                          # be the bottleneck, and for that reason too the lerps are float32
                          # like the volume (weights to 6e-8), the table lookup float64.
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
                              v, wsum = trilinear(volf, Yp, Xp, ip, jp, kp, qx - ip, qy - jp,
                                                   qz - kp)
                              if wsum < 0.5:
                                  continue
                              if iso_on:
                                  # a crossing of the iso value between this sample and
                                  # the previous one, both drawn (rule 14)
                                  kc = k - 1
                                  if kc == kprev + 1 and (vprev >= iso) != (v >= iso):
                                      fr = (iso - vprev) / (v - vprev)
                                      thit = t0 + (kprev + 0.5 + fr) * dt
                                      s = min(max((iso - vmin) * s255, 0.0), 255.0)
                                      if iso_color:
                                          # the colour field at the surface (rule 14)
                                          cv, cw = value_at(cvol, Qx + thit * Dx - 1.0,
                                                            Qy + thit * Dy - 1.0,
                                                            Qz + thit * Dz - 1.0)
                                          if cw >= 0.5:
                                              s = min(max((cv - cmin) * 255.0 / (cmax - cmin),
                                                          0.0), 255.0)
                                      ti = min(int(s), 254)
                                      f = s - ti
                                      r0 = np.uint64(8 * ti)
                                      rgba[0] = tff[r0] + f * tff[r0 + four]
                                      rgba[1] = tff[r0 + one] + f * tff[r0 + five]
                                      rgba[2] = tff[r0 + two] + f * tff[r0 + six]
                                      shade(vol, lab, vis, P, Qx + thit * Dx - 1.0,
                                            Qy + thit * Dy - 1.0, Qz + thit * Dz - 1.0, iso,
                                            dx, dy, dz, rgba)
                                      w = iso_op * (1.0 - A)
                                      C0 += w * rgba[0]
                                      C1 += w * rgba[1]
                                      C2 += w * rgba[2]
                                      A += w
                                  kprev, vprev = kc, v
                                  if A >= stop:
                                      break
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
                              shade(vol, lab, vis, P, qx - 1.0, qy - 1.0, qz - 1.0, v, dx, dy,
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
                  slice_rgba(vol, lab, vis, tf, ltab, P, PL, ox, oy, oz, dx, dy, dz, ts[si], rgba)
                  if rgba[3] >= 0.0:
                      a = so[si] * (1.0 - A)
                      C0 += a * rgba[0]
                      C1 += a * rgba[1]
                      C2 += a * rgba[2]
                      A += a
              img[j, i, 0], img[j, i, 1], img[j, i, 2], img[j, i, 3] = C0, C1, C2, A
