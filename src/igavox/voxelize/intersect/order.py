"""Per-ray order of the crossings, and the watertight method's parity repair.

:func:`order_crossings` sorts every ray's crossings by ``t`` with exits
before entries on ties.  With ``repair`` (the watertight method) it first
walks each patch's crossings in the order of their triangle depths, which a
closed polyhedron orders consistently: near-ties are swapped so that entries
and exits alternate, then the intervals are formed on the refined depths and
pairs whose refined interval is empty or overlaps the previous one (grazing
hits, refined onto one root) are dropped, so that the kept crossings of each
patch alternate strictly in ``t``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...threads import chunk_tasks

__all__ = ["order_crossings", "slots"]


def slots(starts, n):
    """Indices ``starts[i] .. starts[i] + n[i] - 1`` for every ``i``, concatenated."""
    n = np.asarray(n, np.int64)
    return np.repeat(np.asarray(starts, np.int64) - (np.cumsum(n) - n), n) + np.arange(n.sum())


def order_crossings(rows, n_rays, repair, eps_tie):
    """Order (and optionally repair) crossings.

    Parameters
    ----------
    rows : dict
        ``ray (H,) int64``, ``t, ttri (H,) float64`` (refined and triangle
        depths), ``patch (H,) int32``, ``ent (H,) bool``.
    n_rays : int
    repair : bool
    eps_tie : float
        Triangle depths closer than this are ties.

    Returns
    -------
    ray_ptr : (n_rays + 1,) int64
    order : (H',) int64
        Kept rows in output order.
    dropped : int
        Crossings dropped by the repair.
    unpaired : int
        Patch groups left unpaired (not alternating even by triangle depth).
    """
    ptr, perm = _bucket(rows["ray"], n_rays)
    nk = np.zeros(n_rays, np.int64)
    info = np.zeros((n_rays, 2), np.int64)
    _order_rays(ptr, perm, rows["t"], rows["ttri"], rows["patch"], rows["ent"], repair,
                eps_tie, nk, info)
    out_ptr = np.r_[0, np.cumsum(nk)].astype(np.int64)
    keep = slots(ptr[:-1], nk)
    return out_ptr, perm[keep], info[:, 0].sum(), info[:, 1].sum()


@njit(cache=True)
def _bucket(ray, n_rays):
    """Counting sort by ray (stable): ``ptr (n_rays + 1,)``, ``perm (H,)``."""
    ptr = np.zeros(n_rays + 1, np.int64)
    for r in ray:
        ptr[r + 1] += 1
    for r in range(n_rays):
        ptr[r + 1] += ptr[r]
    pos = ptr[:-1].copy()
    perm = np.empty(len(ray), np.int64)
    for i in range(len(ray)):
        perm[pos[ray[i]]] = i
        pos[ray[i]] += 1
    return ptr, perm


@njit(cache=True)
def _isort(idx, n, major, minor, k2):
    """Insertion sort of ``idx[:n]`` by ``(major, minor, k2)`` (all arrays indexed by value)."""
    for i in range(1, n):
        v = idx[i]
        j = i - 1
        while j >= 0:
            u = idx[j]
            if major[u] < major[v] or (major[u] == major[v] and (
                    minor[u] < minor[v] or (minor[u] == minor[v] and k2[u] <= k2[v]))):
                break
            idx[j + 1] = u
            j -= 1
        idx[j + 1] = v


_RAYS_PER_CHUNK = 512


def _order_rays(ptr, perm, t, ttri, patch, ent, repair, eps_tie, nk, info):
    """Per ray: (watertight) parity repair per patch, then sort by ``(t, exits first)``.

    Kept crossings of ray ``r`` end up first in ``perm[ptr[r]:ptr[r+1]]``,
    ``nk[r]`` of them; ``info[r]`` counts dropped crossings and patch groups
    left unpaired.  Threads over nogil calls of :func:`_order_task` (a parfor
    here compiled a third slower).
    """
    chunk_tasks(_order_task, ptr.shape[0] - 1, _RAYS_PER_CHUNK, ptr, perm, t, ttri, patch,
                ent, bool(repair), float(eps_tie), nk, info)


@njit(nogil=True, cache=True)
def _order_task(c0, c1, ptr, perm, t, ttri, patch, ent, repair, eps_tie, nk, info):
    """:func:`_order_rays` of chunks ``c0 .. c1 - 1`` of rays (one thread's call)."""
    n_rays = ptr.shape[0] - 1
    for r in range(c0 * _RAYS_PER_CHUNK, min(n_rays, c1 * _RAYS_PER_CHUNK)):
        a = ptr[r]
        n = ptr[r + 1] - a
        if n == 0:
            continue
        idx = perm[a:a + n]
        keep = np.ones(n, np.bool_)
        if repair:
            _isort(idx, n, patch, ttri, ent)
            g0 = 0
            while g0 < n:
                g1 = g0
                while g1 < n and patch[idx[g1]] == patch[idx[g0]]:
                    g1 += 1
                ok = _alternate(idx, g0, g1, ttri, ent, eps_tie)
                if ok:
                    info[r, 0] += _merge(idx, g0, g1, t, keep)
                else:
                    info[r, 1] += 1
                g0 = g1
        m = 0
        for i in range(n):
            if keep[i]:
                idx[m], idx[i] = idx[i], idx[m]
                m += 1
        _isort_t(idx, m, t, ent)
        nk[r] = m


@njit(cache=True)
def _isort_t(idx, n, t, ent):
    for i in range(1, n):
        v = idx[i]
        j = i - 1
        while j >= 0:
            u = idx[j]
            if t[u] < t[v] or (t[u] == t[v] and (not ent[u] or ent[v])):
                break
            idx[j + 1] = u
            j -= 1
        idx[j + 1] = v


@njit(cache=True)
def _alternate(idx, g0, g1, ttri, ent, eps_tie):
    """Reorder near-ties of one patch's crossings (by triangle depth) so that they alternate."""
    expect = True
    for k in range(g0, g1):
        if ent[idx[k]] != expect:
            found = -1
            for j in range(k + 1, g1):
                if ttri[idx[j]] - ttri[idx[k]] > eps_tie:
                    break
                if ent[idx[j]] == expect:
                    found = j
                    break
            if found < 0:
                return False
            v = idx[found]
            for j in range(found, k, -1):
                idx[j] = idx[j - 1]
            idx[k] = v
        expect = not expect
    return expect


@njit(cache=True)
def _merge(idx, g0, g1, t, keep):
    """Union of one patch's intervals on the refined depths; returns crossings dropped.

    ``keep`` is indexed by position in ``idx`` (relative to the ray start).
    """
    n_int = (g1 - g0) // 2
    order = np.empty(n_int, np.int64)
    m = 0
    dropped = 0
    for q in range(n_int):
        i_in = g0 + 2 * q
        if t[idx[i_in + 1]] <= t[idx[i_in]]:
            keep[i_in] = False
            keep[i_in + 1] = False
            dropped += 2
        else:
            order[m] = i_in
            m += 1
    # insertion sort of the surviving intervals by entry depth
    for i in range(1, m):
        v = order[i]
        j = i - 1
        while j >= 0 and t[idx[order[j]]] > t[idx[v]]:
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = v
    if m == 0:
        return dropped
    cur = order[0]
    cur_out = cur + 1
    for q in range(1, m):
        nx = order[q]
        if t[idx[nx]] < t[idx[cur_out]]:
            keep[nx] = False
            dropped += 1
            if t[idx[nx + 1]] > t[idx[cur_out]]:
                keep[cur_out] = False
                cur_out = nx + 1
            else:
                keep[nx + 1] = False
            dropped += 1
        else:
            cur = nx
            cur_out = nx + 1
    return dropped
