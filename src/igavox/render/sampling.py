"""Per-sample rules of the ray caster off its hot loop (numba): filtering, shading, slices.

:func:`igavox.render.kernels.render_tiles` writes the plain field view's sample
loop out in full; the rarer paths call these helpers: the NaN-aware trilinear
filter (rule 5 of docs/view.md), the nearest voxel and hidden patches (rules 5,
7), the Phong headlight on a central-difference gradient (rule 9), the sample
index where a ray's samples reach a given ray parameter (rule 4) and a slice's
colour (rule 11).  The volumes are padded by one voxel, as the ray caster's
are; ``P`` and ``PL`` are read through the names of :mod:`igavox.render.params`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..jit import CONTRACT
from .params import (AMBIENT, DIFFUSE, GRID_ORIGIN, GRID_SHAPE, HIDDEN_ON, LABELS_VIEW,
                     PLANE_KIND, PLANE_NORMAL, PLANE_POINT, SHININESS, SPECULAR, VMAX, VMIN,
                     VOXEL_SIZE)

__all__ = ["imin", "imax", "trilinear", "shade", "first_at", "slice_rgba", "value_at"]

_CLIP_TOL = 1e-4     # slices on a clip plane stay visible (in voxels)
_FM = CONTRACT       # fused multiply-add only: no reassociation, NaN tests stay exact


@njit(cache=True, inline="always")
def imin(a, b):
    """The smaller of a and b (a scalar min that numba inlines)."""
    return a if a < b else b


@njit(cache=True, inline="always")
def imax(a, b):
    """The larger of a and b (a scalar max that numba inlines)."""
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
def trilinear(flat, Yp, Xp, ip, jp, kp, ax, ay, az):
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
def value_at(vol, ux, uy, uz):
    """Rule 5 at voxel coordinates u of a padded volume: (value, weight sum)."""
    Z, Y, X = vol.shape[0] - 2, vol.shape[1] - 2, vol.shape[2] - 2
    ip, ax = _corner(X, ux)
    jp, ay = _corner(Y, uy)
    kp, az = _corner(Z, uz)
    return trilinear(vol.reshape(-1), vol.shape[1], vol.shape[2], ip, jp, kp, ax, ay, az)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _nearest(n, u):
    """Padded index of the nearest voxel, floor(u + 0.5) + 1, clamped into the array."""
    return imin(imax(int(math.floor(u + 0.5)) + 1, 0), n + 1)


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
    v, w = trilinear(vol.reshape(-1), vol.shape[1], vol.shape[2], ip, jp, kp, ax, ay, az)
    if w < 0.5:
        return centre
    if hidden and _is_hidden(lab, vis, X, Y, Z, ux, uy, uz):
        return centre
    return v


@njit(cache=True, fastmath=_FM, error_model="numpy")
def shade(vol, lab, vis, P, ux, uy, uz, centre, dx, dy, dz, rgba):
    """Phong with a headlight on ``rgba[:3]`` (in place); gradient by central differences."""
    lv, hid = P[LABELS_VIEW] > 0.5, P[HIDDEN_ON] > 0.5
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
    lit = P[AMBIENT] + P[DIFFUSE] * c
    spec = P[SPECULAR] * c ** P[SHININESS]
    for m in range(3):
        rgba[m] = min(rgba[m] * lit + spec, 1.0)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _lookup(tf, x, rgba):
    """Linear lookup of the 256-row table at x (clamped to [0, 1]) into rgba."""
    s = 255.0 * min(max(x, 0.0), 1.0)
    i = imin(int(s), 254)
    f = s - i
    for m in range(4):
        rgba[m] = tf[i, m] + f * (tf[i + 1, m] - tf[i, m])


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _sample_at(vol, lab, vis, tf, ltab, P, ux, uy, uz, rgba):
    """RGBA (one-voxel alpha) and value at voxel coordinates u; rgba[3] = -1 when empty."""
    X, Y, Z = int(P[GRID_SHAPE]), int(P[GRID_SHAPE + 1]), int(P[GRID_SHAPE + 2])
    if P[LABELS_VIEW] > 0.5:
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
    v, w = trilinear(vol.reshape(-1), vol.shape[1], vol.shape[2], ip, jp, kp, ax, ay, az)
    if w < 0.5 or (P[HIDDEN_ON] > 0.5 and _is_hidden(lab, vis, X, Y, Z, ux, uy, uz)):
        rgba[3] = -1.0
        return 0.0
    _lookup(tf, (v - P[VMIN]) / (P[VMAX] - P[VMIN]), rgba)
    return v


@njit(cache=True, fastmath=_FM, error_model="numpy")
def first_at(t0, dt, x, strict):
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
def slice_rgba(vol, lab, vis, tf, ltab, P, PL, ox, oy, oz, dx, dy, dz, tsl, rgba):
    """The slice's colour at ray parameter tsl (rgba[3] = -1 when not drawn)."""
    o, h = P[GRID_ORIGIN:GRID_ORIGIN + 3], P[VOXEL_SIZE]
    px, py, pz = ox + tsl * dx, oy + tsl * dy, oz + tsl * dz
    for p in range(PL.shape[0]):
        if PL[p, PLANE_KIND] < 0.5:                     # a clip plane
            s = (px - PL[p, PLANE_POINT]) * PL[p, PLANE_NORMAL] + \
                (py - PL[p, PLANE_POINT + 1]) * PL[p, PLANE_NORMAL + 1] + \
                (pz - PL[p, PLANE_POINT + 2]) * PL[p, PLANE_NORMAL + 2]
            if s < -_CLIP_TOL * h:
                rgba[3] = -1.0
                return
    _sample_at(vol, lab, vis, tf, ltab, P, (px - o[0]) / h - 0.5, (py - o[1]) / h - 0.5,
               (pz - o[2]) / h - 0.5, rgba)
