"""Owner labels from the crossings along each ray (paper Section 4).

:func:`infill`: per ray, pair every patch's entering and leaving crossings
and give the voxels whose centres lie in the half-open interval
``[t_in, t_out)`` to that patch (label ``patch + 1``).  A voxel already
owned by another patch stays with its first owner and counts as an overlap;
an entering crossing of a patch that is already open, a leaving crossing of a
patch that is not, or an interval still open at the end of the ray count as
parity defects.  Ownership is decided here and nowhere else.
:func:`overlap_pairs` names the patches that claim the same voxels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ...jit import HOT

__all__ = ["infill", "infill_ray", "overlap_pairs", "ray_base", "MAX_OPEN"]

MAX_OPEN = 64


@njit(**HOT)
def ray_base(r, nb, stride_a, stride_b):
    return (r // nb) * stride_a + (r % nb) * stride_b


@njit(parallel=True, cache=True)
def infill(ray_ptr, t, patch, entering, n_b, stride_a, stride_b, stride_k, n_k,
           t0, h, labels, interval_k0, interval_k1, n_owned, counters):
    """Pass 1: owner labels from crossings.

    Parameters
    ----------
    ray_ptr, t, patch, entering : crossings (see :class:`Crossings`)
    n_b : int
        Rays along the second cross axis (ray ``r = ia * n_b + ib``).
    stride_a, stride_b, stride_k : int
        Flat-array strides of the two cross axes and of the ray axis.
    n_k : int
        Voxels along the ray.
    t0, h : float
        World coordinate of the grid's lower face along the ray axis; voxel size.
    labels : (Z*Y*X,) uint16 or uint32
        Output, zeroed by the caller.
    interval_k0, interval_k1 : (H,) int64
        Output: the voxel range ``[k0, k1)`` of the interval opened by each
        entering crossing (``k1 <= k0`` where none).
    n_owned : (n_rays,) int64
        Output: voxels owned along each ray.
    counters : (n_rays, 3) int64
        Output per ray: parity defects, overlapping voxels, open intervals at the end.
    """
    n_rays = ray_ptr.shape[0] - 1
    n_chunks = (n_rays + _INFILL_CHUNK - 1) // _INFILL_CHUNK
    for chunk in prange(n_chunks):   # scratch once per chunk of rays
        open_patch = np.empty(MAX_OPEN, np.int64)
        open_idx = np.empty(MAX_OPEN, np.int64)
        for r in range(chunk * _INFILL_CHUNK, min(n_rays, (chunk + 1) * _INFILL_CHUNK)):
            infill_ray(r, ray_ptr, t, patch, entering, n_b, stride_a, stride_b, stride_k, n_k,
                       t0, h, labels, interval_k0, interval_k1, n_owned, counters, open_patch,
                       open_idx)


_INFILL_CHUNK = 64


@njit(**HOT)
def infill_ray(r, ray_ptr, t, patch, entering, n_b, stride_a, stride_b, stride_k, n_k, t0, h,
               labels, interval_k0, interval_k1, n_owned, counters, open_patch, open_idx):
    """:func:`infill` of ray ``r``: the body that the CPU and CUDA kernels share.

    ``open_patch``, ``open_idx`` : (MAX_OPEN,) int64 scratch of the caller's thread.
    """
    base = ray_base(r, n_b, stride_a, stride_b)
    n_open = 0
    defects = 0
    overlaps = 0
    owned = 0
    for c in range(ray_ptr[r], ray_ptr[r + 1]):
        interval_k0[c] = 0
        interval_k1[c] = 0
        p = patch[c]
        slot = -1
        for s in range(n_open):
            if open_patch[s] == p:
                slot = s
                break
        if entering[c]:
            if slot >= 0 or n_open == MAX_OPEN:
                defects += 1
                continue
            open_patch[n_open] = p
            open_idx[n_open] = c
            n_open += 1
        else:
            if slot < 0:
                defects += 1
                continue
            ce = open_idx[slot]
            # remove the slot
            n_open -= 1
            open_patch[slot] = open_patch[n_open]
            open_idx[slot] = open_idx[n_open]
            # voxel centres t0 + (k + 0.5) h in [t_in, t_out)
            k0 = int(math.ceil((t[ce] - t0) / h - 0.5))
            k1 = int(math.ceil((t[c] - t0) / h - 0.5))
            if k0 < 0:
                k0 = 0
            if k1 > n_k:
                k1 = n_k
            interval_k0[ce] = k0
            interval_k1[ce] = k1
            lab = p + 1
            for k in range(k0, k1):
                v = base + k * stride_k
                if labels[v] == 0:
                    labels[v] = lab
                    owned += 1
                elif labels[v] != lab:
                    overlaps += 1
    counters[r, 0] = defects + n_open
    counters[r, 1] = overlaps
    counters[r, 2] = n_open
    n_owned[r] = owned



def overlap_pairs(ray_ptr, patch, interval_k0, interval_k1, counters) -> np.ndarray:
    """Which patches claim the same voxels, from the intervals :func:`infill` wrote.

    Only rays with overlaps are looked at, so the cost is nil on clean models.

    Parameters
    ----------
    ray_ptr, patch : crossings (see :class:`Crossings`)
    interval_k0, interval_k1 : (H,) int64
        The voxel ranges written by :func:`infill`.
    counters : (n_rays, 3) int64
        Its per-ray counters (column 1: overlapping voxels).

    Returns
    -------
    (P, 3) int64
        Rows ``(p, q, n)`` with patch indices ``p < q`` and ``n`` the voxels
        whose centres lie in an interval of both, most voxels first.  With
        three patches over one voxel it counts once per pair, so the sum may
        exceed the ``overlap_voxels`` count.
    """
    rays = np.flatnonzero(counters[:, 1] > 0)
    if len(rays) == 0:
        return np.zeros((0, 3), np.int64)
    lengths = ray_ptr[rays + 1] - ray_ptr[rays]
    c = np.repeat(ray_ptr[rays] - np.r_[0, np.cumsum(lengths)[:-1]], lengths) \
        + np.arange(lengths.sum())
    ray_of = np.repeat(rays, lengths)
    keep = interval_k1[c] > interval_k0[c]  # the intervals (opened at entering crossings)
    c, ray_of = c[keep], ray_of[keep]
    if len(c) == 0:
        return np.zeros((0, 3), np.int64)
    k0, k1, pa = interval_k0[c], interval_k1[c], patch[c].astype(np.int64)
    n_patches = int(pa.max()) + 1
    keys, counts = [], []
    # intervals are grouped by ray: pair each with the next d on the same ray
    for d in range(1, int(np.bincount(ray_of - rays[0]).max())):
        i = np.flatnonzero(ray_of[:-d] == ray_of[d:])
        if len(i) == 0:
            break
        j = i + d
        n = np.minimum(k1[i], k1[j]) - np.maximum(k0[i], k0[j])
        sel = (n > 0) & (pa[i] != pa[j])
        lo = np.minimum(pa[i], pa[j])[sel]
        hi = np.maximum(pa[i], pa[j])[sel]
        keys.append(lo * n_patches + hi)
        counts.append(n[sel])
    if not keys:
        return np.zeros((0, 3), np.int64)
    u, inv = np.unique(np.concatenate(keys), return_inverse=True)
    n = np.bincount(inv, weights=np.concatenate(counts)).astype(np.int64)
    order = np.lexsort((u, -n))
    u, n = u[order], n[order]
    return np.stack([u // n_patches, u % n_patches, n], axis=1)
