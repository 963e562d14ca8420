"""Kernels of the viewer's probes of a frame (numba): a value histogram, a plane resampled.

:func:`histogram` counts a frame's finite values in equal bins exactly as
``numpy.histogram`` does (the same edges and the same corrections at them), in
one pass without the temporary arrays; :func:`resample_plane` samples a field on
a plane at any normal, by the nearest voxel or by the renderers' NaN-aware
trilinear rule (rule 5 of docs/view.md: NaN where the inside weight is below 1/2).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import linalg

__all__ = ["histogram", "resample_plane", "plane_axes", "NEAREST", "LINEAR"]

#: sampling of :func:`resample_plane`
NEAREST, LINEAR = 0, 1


@njit(cache=True, nogil=True)
def _hist(flat, edges, counts):
    n = counts.shape[0]
    lo, hi = edges[0], edges[n]
    norm = n / (np.float64(hi) - np.float64(lo))
    for v in flat:
        if not (v >= lo and v <= hi):        # NaN and values outside the edges
            continue
        k = int((np.float64(v) - np.float64(lo)) * norm)
        if k < 0:
            k = 0
        if k >= n:
            k = n - 1
        # numpy's corrections: the index is settled on the edges themselves
        if v < edges[k]:
            k -= 1
        elif k != n - 1 and v >= edges[k + 1]:
            k += 1
        counts[k] += 1


def histogram(values: np.ndarray, lo: float, hi: float, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Counts of the finite values in ``bins`` equal bins over ``[lo, hi]``.

    Parameters
    ----------
    values : ndarray of float
        Any shape; NaN (outside the model) and values beyond ``[lo, hi]`` are not counted.
    lo, hi : float
        ``hi > lo``.
    bins : int

    Returns
    -------
    counts : (bins,) int64
        As ``numpy.histogram(f[finite], bins, (lo, hi))[0]`` of ``f`` the values
        as float32 (float64 values as they are).
    edges : (bins + 1,) float
        float32 (float64 for float64 values), as numpy's for float32 values:
        values are placed by comparisons with these edges.
    """
    values = np.asarray(values)
    # float16 frames are widened to float32 (exactly): numba has no float16 arithmetic
    dtype = np.float64 if values.dtype == np.float64 else np.float32
    values = values.astype(dtype, copy=False)
    edges = np.linspace(lo, hi, int(bins) + 1).astype(dtype)
    counts = np.zeros(int(bins), np.int64)
    _hist(np.ascontiguousarray(values).reshape(-1), edges, counts)
    return counts, edges


def plane_axes(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ``(n, u, v)`` of a plane: ``v`` the world z (y when the normal is within
    about 25 degrees of z) made orthogonal to ``n``, ``u = v x n``: normal z gives
    u = x, v = y; normal x gives u = y, v = z; normal y gives u = -x, v = z."""
    n = np.asarray(normal, np.float64)
    n = n / linalg.norm(n)
    up = np.array([0.0, 1.0, 0.0]) if abs(n[2]) > 0.9 else np.array([0.0, 0.0, 1.0])
    v = up - linalg.dot(up, n) * n
    v /= linalg.norm(v)
    u = np.cross(v, n)
    return n, u, v


@njit(cache=True, nogil=True)
def _plane(vol, origin, spacing, corner, du, dv, mode, out):
    Z, Y, X = vol.shape
    H, W = out.shape
    for j in range(H):
        for i in range(W):
            # voxel coordinates u = (p - origin) / h - 0.5 of the pixel's centre
            ux = (corner[0] + (i + 0.5) * du[0] - (j + 0.5) * dv[0] - origin[0]) / spacing - 0.5
            uy = (corner[1] + (i + 0.5) * du[1] - (j + 0.5) * dv[1] - origin[1]) / spacing - 0.5
            uz = (corner[2] + (i + 0.5) * du[2] - (j + 0.5) * dv[2] - origin[2]) / spacing - 0.5
            if mode == 0:
                a, b, c = math.floor(ux + 0.5), math.floor(uy + 0.5), math.floor(uz + 0.5)
                if 0 <= a < X and 0 <= b < Y and 0 <= c < Z:
                    out[j, i] = vol[int(c), int(b), int(a)]
                else:
                    out[j, i] = np.nan
                continue
            fx, fy, fz = math.floor(ux), math.floor(uy), math.floor(uz)
            ax, ay, az = ux - fx, uy - fy, uz - fz
            acc, w = 0.0, 0.0
            for dk in range(2):
                k = int(fz) + dk
                if k < 0 or k >= Z:
                    continue
                wz = az if dk else 1.0 - az
                for dj in range(2):
                    jj = int(fy) + dj
                    if jj < 0 or jj >= Y:
                        continue
                    wzy = wz * (ay if dj else 1.0 - ay)
                    for di in range(2):
                        ii = int(fx) + di
                        if ii < 0 or ii >= X:
                            continue
                        x = vol[k, jj, ii]
                        if x == x:
                            ww = wzy * (ax if di else 1.0 - ax)
                            acc += ww * x
                            w += ww
            out[j, i] = acc / w if w >= 0.5 else np.nan


def resample_plane(values: np.ndarray, grid, *, origin, normal, size, spacing=None,
                   mode: int = LINEAR) -> tuple[np.ndarray, dict]:
    """A field frame sampled on a plane: ``(H, W)`` float32, NaN outside the model.

    Parameters
    ----------
    values : (Z, Y, X) float
        The frame's field (NaN outside).
    grid : VoxelGrid
    origin : (3,) float
        World point at the image's centre.
    normal : (3,) float
        The plane's normal (any direction, not zero).
    size : (2,) int
        ``(W, H)`` pixels; pixel ``(i, j)`` (row ``j`` from the top) is at
        ``origin + (i + 1/2 - W/2) s u + (H/2 - j - 1/2) s v`` with ``(u, v)``
        of :func:`plane_axes` and ``s`` the spacing.
    spacing : float, optional
        World units per pixel; default: the grid's box projected on the plane fits.
    mode : {NEAREST, LINEAR}

    Returns
    -------
    image : (H, W) float32
    description : dict
        ``u``, ``v``, ``normal`` (unit), ``origin``, ``spacing``, ``corner`` (the
        world point of the image's top-left corner).
    """
    n, u, v = plane_axes(normal)
    W, H = (int(x) for x in size)
    h = float(grid.spacing)
    ext = np.asarray(grid.shape, np.float64) * h          # box edges (x, y, z)
    if spacing is None:
        spacing = max(linalg.dot(np.abs(u), ext) / W, linalg.dot(np.abs(v), ext) / H)
    s = float(spacing)
    o = np.asarray(origin, np.float64)
    corner = o - 0.5 * W * s * u + 0.5 * H * s * v
    out = np.empty((H, W), np.float32)
    _plane(np.ascontiguousarray(values, np.float32), np.asarray(grid.origin, np.float64), h,
           corner, s * u, s * v, int(mode), out)
    return out, {"u": u.tolist(), "v": v.tolist(), "normal": n.tolist(),
                 "origin": o.tolist(), "spacing": s, "corner": corner.tolist()}
