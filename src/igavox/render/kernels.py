"""The ray-casting kernels (numba): one image of one frame, all cores.

Every rule (pixel rays, box entry, sample positions, NaN-aware trilinear
filtering, the table lookup, step correction, shading, compositing, early
termination, slices) is written down in docs/view.md; the WebGL viewer
replicates them.  Inputs are normalized by :mod:`igavox.render.raycast`
(fixed dtypes, C-contiguous) so each kernel compiles one signature.

The volumes are **padded** by one voxel on every side (NaN for the field, 0
for the labels): padded index = voxel index + 1, so the 8 neighbours of any
sample inside the box are in the array and the hot loop has no bounds
checks.  Empty-space skipping uses blocks of 8^3 padded voxels
(:func:`block_occupancy`).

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
from numba import njit, prange

__all__ = ["render_image", "block_occupancy", "BLOCK"]

#: edge of an empty-space-skipping block, in (padded) voxels
BLOCK = 8
_CLIP_TOL = 1e-4     # slices on a clip plane stay visible (in voxels)
_FM = {"contract"}   # fused multiply-add only: no reassociation, NaN tests stay exact


@njit(cache=True, inline="always")
def _imin(a, b):
    return a if a < b else b


@njit(cache=True, inline="always")
def _imax(a, b):
    return a if a > b else b


@njit(cache=True, fastmath=_FM)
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


@njit(cache=True, fastmath=_FM)
def _corner(n, u):
    """Padded lower-corner index and fraction of voxel coordinate u (clamped into the array)."""
    f = math.floor(u)
    i = int(f) + 1
    if i < 0:
        return 0, 0.0
    if i > n:
        return n, 1.0
    return i, u - f


@njit(cache=True, fastmath=_FM)
def _nearest(n, u):
    """Padded index of the nearest voxel, floor(u + 0.5) + 1, clamped into the array."""
    return _imin(_imax(int(math.floor(u + 0.5)) + 1, 0), n + 1)


@njit(cache=True, fastmath=_FM)
def _is_hidden(lab, vis, X, Y, Z, ux, uy, uz):
    """Field view: the nearest voxel belongs to a hidden patch (not: is outside)."""
    L = lab[_nearest(Z, uz), _nearest(Y, uy), _nearest(X, ux)]
    return L != 0 and vis[L] == 0


@njit(cache=True, fastmath=_FM)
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


@njit(cache=True, fastmath=_FM)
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


@njit(cache=True, fastmath=_FM)
def _lookup(tf, x, rgba):
    """Linear lookup of the 256-row table at x (clamped to [0, 1]) into rgba."""
    s = 255.0 * min(max(x, 0.0), 1.0)
    i = _imin(int(s), 254)
    f = s - i
    for m in range(4):
        rgba[m] = tf[i, m] + f * (tf[i + 1, m] - tf[i, m])


@njit(cache=True, fastmath=_FM)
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


@njit(cache=True, fastmath=_FM)
def _interval(P, PL, ox, oy, oz, dx, dy, dz, ts, so):
    """Box interval (t0, t1), clipped interval (ca, cb) and the slices (sorted into ts, so)."""
    o, h = P[16:19], P[19]
    t0, t1 = -1e300, 1e300
    for a in range(3):
        oa = ox if a == 0 else (oy if a == 1 else oz)
        da = dx if a == 0 else (dy if a == 1 else dz)
        lo, hi = o[a], o[a] + P[32 + a] * h
        if da == 0.0:
            if oa < lo or oa > hi:
                return 0.0, -1.0, 0.0, -1.0, 0
            continue
        ta, tb = (lo - oa) / da, (hi - oa) / da
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
    if P[15] < 0.5:
        t0 = max(t0, 0.0)
    ca, cb = t0, t1
    ns = 0
    for p in range(PL.shape[0]):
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
    for a in range(ns):                          # sort the (at most 3) slices by t
        for b in range(a + 1, ns):
            if ts[b] < ts[a]:
                ts[a], ts[b] = ts[b], ts[a]
                so[a], so[b] = so[b], so[a]
    return t0, t1, ca, cb, ns


@njit(cache=True, fastmath=_FM)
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


@njit(cache=True, fastmath=_FM)
def _cast(vol, volf, lab, vis, occ, occf, tf, tff, ltab, P, PL, ox, oy, oz, dx, dy, dz, out,
          ts, so, rgba):
    """Composite one ray into out[0:4] (premultiplied RGB, opacity); ts, so, rgba: scratch."""
    t0, t1, ca, cb, ns = _interval(P, PL, ox, oy, oz, dx, dy, dz, ts, so)
    out[0] = out[1] = out[2] = out[3] = 0.0
    if not t0 < t1:
        return
    h, step = P[19], P[20]
    dt = step * h
    # voxel coordinates of the ray: u(t) = U + t D
    Ux, Uy, Uz = (ox - P[16]) / h - 0.5, (oy - P[17]) / h - 0.5, (oz - P[18]) / h - 0.5
    Dx, Dy, Dz = dx / h, dy / h, dz / h
    Qx, Qy, Qz = Ux + 1.0, Uy + 1.0, Uz + 1.0
    iDx = 1.0 / Dx if Dx != 0.0 else 0.0
    iDy = 1.0 / Dy if Dy != 0.0 else 0.0
    iDz = 1.0 / Dz if Dz != 0.0 else 0.0
    block_end = -1e300
    X, Y, Z = int(P[32]), int(P[33]), int(P[34])
    labels_view, hidden, shading = P[23] > 0.5, P[25] > 0.5, P[26] > 0.5
    vmin, inv = P[21], 1.0 / (P[22] - P[21])
    stop = P[31]
    Yp, Xp = vol.shape[1], vol.shape[2]
    BY, BX = occ.shape[1], occ.shape[2]
    one, two, three, four = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
    five, six, seven = np.uint64(5), np.uint64(6), np.uint64(7)
    C0 = C1 = C2 = A = 0.0
    k = 0
    if ca > t0:
        k = _imax(int(math.ceil((ca - t0) / dt - 0.5)), 0)
    si = 0
    tnext = ts[0] if ns > 0 else 1e300
    volume = P[24] > 0.5 and ca < cb
    while True:
        t = t0 + (k + 0.5) * dt
        if not volume or t > cb:
            t = 1e300
        while tnext < t:                         # slices in front of this sample
            _slice_rgba(vol, lab, vis, tf, ltab, P, PL, ox, oy, oz, dx, dy, dz, tnext, rgba)
            if rgba[3] >= 0.0:
                a = so[si] * (1.0 - A)
                C0 += a * rgba[0]
                C1 += a * rgba[1]
                C2 += a * rgba[2]
                A += a
            si += 1
            tnext = ts[si] if si < ns else 1e300
        if t >= 1e300 or A >= stop:
            break
        # padded coordinates q = u + 1 >= 0 inside the box: int() is floor
        qx, qy, qz = Qx + t * Dx, Qy + t * Dy, Qz + t * Dz
        ip = _imin(_imax(int(qx), 0), X)
        jp = _imin(_imax(int(qy), 0), Y)
        kp = _imin(_imax(int(qz), 0), Z)
        if t > block_end:                       # entered a new block: where does it end?
            bi, bj, bk = ip >> 3, jp >> 3, kp >> 3
            te = 1e300
            if Dx > 0.0:
                te = min(te, (bi * 8 + 8 - Qx) * iDx)
            elif Dx < 0.0:
                te = min(te, (bi * 8 - Qx) * iDx)
            if Dy > 0.0:
                te = min(te, (bj * 8 + 8 - Qy) * iDy)
            elif Dy < 0.0:
                te = min(te, (bj * 8 - Qy) * iDy)
            if Dz > 0.0:
                te = min(te, (bk * 8 + 8 - Qz) * iDz)
            elif Dz < 0.0:
                te = min(te, (bk * 8 - Qz) * iDz)
            if occf[np.uint64((bk * BY + bj) * BX + bi)] == 0:   # empty: jump past it
                k = _imax(k + 1, int(math.ceil((te - t0) / dt - 0.5)))
                continue
            block_end = te
        k += 1
        ux, uy, uz = qx - 1.0, qy - 1.0, qz - 1.0
        if labels_view:
            L = lab[_nearest(Z, uz), _nearest(Y, uy), _nearest(X, ux)]
            if vis[L] == 0:
                continue
            a = ltab[L, 3]
            if a <= 0.0:
                continue
            for m in range(3):
                rgba[m] = ltab[L, m]
            v = 0.0
        else:
            v, w = _trilinear(volf, Yp, Xp, ip, jp, kp, qx - ip, qy - jp, qz - kp)
            if w < 0.5:
                continue
            if hidden and _is_hidden(lab, vis, X, Y, Z, ux, uy, uz):
                continue
            s = 255.0 * min(max((v - vmin) * inv, 0.0), 1.0)
            i = _imin(int(s), 254)
            f = s - i
            r0 = np.uint64(4 * i)
            a = tff[r0 + three] + f * (tff[r0 + seven] - tff[r0 + three])
            if a <= 0.0:
                continue
            rgba[0] = tff[r0] + f * (tff[r0 + four] - tff[r0])
            rgba[1] = tff[r0 + one] + f * (tff[r0 + five] - tff[r0 + one])
            rgba[2] = tff[r0 + two] + f * (tff[r0 + six] - tff[r0 + two])
        if step != 1.0:
            a = 1.0 - (1.0 - a) ** step
        if shading:
            _shade(vol, lab, vis, P, ux, uy, uz, v, dx, dy, dz, rgba)
        w = a * (1.0 - A)
        C0 += w * rgba[0]
        C1 += w * rgba[1]
        C2 += w * rgba[2]
        A += w
    out[0], out[1], out[2], out[3] = C0, C1, C2, A


@njit(cache=True, fastmath=_FM)
def _render_row(j, vol, lab, vis, occ, tf, ltab, P, PL, img):
    """All pixels of image row ``j`` (0 at the top)."""
    H, W = img.shape[0], img.shape[1]
    th, aspect, scale = P[12], P[13], P[14]
    sy = 1.0 - 2.0 * (j + 0.5) / H
    ts = np.empty(3)
    so = np.empty(3)
    rgba = np.empty(4)
    volf, occf, tff = vol.reshape(-1), occ.reshape(-1), tf.reshape(-1)
    for i in range(W):
        sx = (2.0 * (i + 0.5) / W - 1.0) * aspect
        if P[15] > 0.5:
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
        _cast(vol, volf, lab, vis, occ, occf, tf, tff, ltab, P, PL, ox, oy, oz, dx, dy, dz,
              img[j, i], ts, so, rgba)


@njit(cache=True, parallel=True)
def render_image(vol, lab, vis, occ, tf, ltab, P, PL, rows, img):
    """Ray cast ``img`` (H, W, 4) float64: premultiplied RGB and opacity per pixel.

    ``vol`` (Z+2, Y+2, X+2) float32 and ``lab`` (Z+2, Y+2, X+2) uint32 are
    padded; ``rows`` is a permutation of the image rows that spreads the
    costly middle rows over all threads (prange splits its range into blocks).
    """
    for jj in prange(img.shape[0]):
        _render_row(rows[jj], vol, lab, vis, occ, tf, ltab, P, PL, img)


@njit(cache=True)
def _occ_slab(vol, lab, vis, labels_view, tf, vmin, inv, out, bz):
    BZ, BY, BX = out.shape
    Zp, Yp, Xp = (lab.shape if labels_view else vol.shape)
    for bj in range(BY):
        for bi in range(BX):
            lo, hi, hit = 1e300, -1e300, 0
            for k in range(bz * 8, _imin(bz * 8 + 9, Zp)):
                for jv in range(bj * 8, _imin(bj * 8 + 9, Yp)):
                    for iv in range(bi * 8, _imin(bi * 8 + 9, Xp)):
                        if labels_view:
                            if vis[lab[k, jv, iv]]:
                                hit = 1
                        else:
                            v = vol[k, jv, iv]
                            if v == v:
                                lo, hi = min(lo, v), max(hi, v)
            if not labels_view and hi >= lo:
                # drawn only if the table has opacity somewhere over [lo, hi]
                i0 = _imin(int(255.0 * min(max((lo - vmin) * inv, 0.0), 1.0)), 254)
                i1 = _imin(int(math.ceil(255.0 * min(max((hi - vmin) * inv, 0.0), 1.0))),
                           255)
                for i in range(i0, _imax(i1, i0 + 1) + 1):
                    if tf[i, 3] > 0.0:
                        hit = 1
                        break
            out[bz, bj, bi] = hit


@njit(cache=True, parallel=True)
def block_occupancy(vol, lab, vis, labels_view, tf, vmin, vmax, out):
    """Mark the 8^3 blocks (of the padded arrays) where a sample can have opacity.

    Block ``b`` holds the samples whose padded lower corner lies in
    ``[8b, 8b + 8)``; their neighbours lie in ``[8b, 8b + 8]``.  It is
    occupied when a drawn label is there (label view), or, for a field, when
    the table's opacity is not zero somewhere over the range of the finite
    values there (a sample's value is a convex combination of them).
    """
    inv = 1.0 / (vmax - vmin)
    for bz in prange(out.shape[0]):
        _occ_slab(vol, lab, vis, labels_view, tf, vmin, inv, out, bz)
