"""How much memory a voxelize run needs, and how much the process may still take.

:func:`estimate_run_memory` adds up what a run allocates from the grid, the
fields, the mode and the model, *before* anything is allocated or created;
:func:`available_memory` reads what the process may still take (the kernel's
``MemAvailable``, the address-space limit ``ulimit -v``, the data-segment
limit ``ulimit -d`` and a cgroup v2 ``memory.max``), without psutil.  The run
refuses, with both figures and what to change, when the first exceeds the
second.  The estimate is an upper bound by construction (every buffer at its
largest; inside voxels from the model's volume with a margin); the tests
check it against measured peak RSS.
"""

from __future__ import annotations

import math
import os
import resource
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["MemoryEstimate", "estimate_run_memory", "available_memory", "frame_bytes",
           "batch_depth", "format_bytes", "current_rss"]

_FIXED = 64 << 20
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def format_bytes(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def _status(key: str) -> int | None:
    """A ``kB`` line of /proc/self/status (``VmSize``, ``VmRSS``, ``VmData``) in bytes."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def current_rss() -> int:
    """Resident set size of this process now, in bytes."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def available_memory() -> tuple[int | None, str]:
    """Bytes this process may still allocate, and which limit sets it.

    Returns
    -------
    (int or None, str)
        The smallest of the limits found (``None`` when none can be read) and
        its description, e.g. ``"the address-space limit (ulimit -v)"``.
    """
    found: list[tuple[int, str]] = []
    try:
        with open("/proc/meminfo") as fh:
            info = {ln.split(":")[0]: int(ln.split()[1]) * 1024 for ln in fh if ln.strip()}
        if "MemAvailable" in info:
            found.append((info["MemAvailable"], "available physical memory (MemAvailable)"))
    except (OSError, ValueError, IndexError):
        try:
            found.append((os.sysconf("SC_AVPHYS_PAGES") * _PAGE, "free physical memory"))
        except (OSError, ValueError, AttributeError):
            pass
    for lim, key, what in ((resource.RLIMIT_AS, "VmSize", "the address-space limit "
                            "(ulimit -v)"),
                           (getattr(resource, "RLIMIT_DATA", None), "VmData",
                            "the data-segment limit (ulimit -d)")):
        if lim is None:
            continue
        soft = resource.getrlimit(lim)[0]
        if soft != resource.RLIM_INFINITY and soft > 0:
            used = _status(key) or 0
            found.append((max(0, soft - used), what))
    try:
        with open("/proc/self/cgroup") as fh:
            rel = next((ln.strip().split("::", 1)[1] for ln in fh if ln.startswith("0::")), None)
        if rel is not None:
            base = os.path.join("/sys/fs/cgroup", rel.lstrip("/"))
            with open(os.path.join(base, "memory.max")) as fh:
                mx = fh.read().strip()
            if mx != "max":
                with open(os.path.join(base, "memory.current")) as fh:
                    cur = int(fh.read().strip())
                found.append((max(0, int(mx) - cur), "the cgroup memory limit (memory.max)"))
    except (OSError, ValueError, StopIteration):
        pass
    if not found:
        return None, "unknown"
    return min(found)


def frame_bytes(grid, n_fields: int, store_xi: bool, labels_itemsize: int = 2) -> int:
    """Bytes of one frame's dense outputs: labels, flags, float32 fields, xi."""
    Z, Y, X = grid.array_shape
    return Z * Y * X * (labels_itemsize + 1 + 4 * max(n_fields, 1) + (12 if store_xi else 0))


def batch_depth(per_frame: int, memory_limit: float) -> int:
    """Frames the batch writer's queue may hold within ``memory_limit`` (1 to 8)."""
    return int(max(1, min(8, memory_limit // max(per_frame, 1) - 1)))


@dataclass(frozen=True, kw_only=True)
class MemoryEstimate:
    """Peak memory of a run (bytes): ``base`` (the process now) plus what the run adds."""

    base: int
    fixed: int
    frames_in_flight: int
    frame: int
    voxels: int
    write: int
    model: int
    inside_voxels: int
    grid_voxels: int

    @property
    def added(self) -> int:
        """Bytes the run allocates beyond the process as it is now."""
        return (self.fixed + self.frames_in_flight * self.frame + self.voxels + self.write
                + self.model)

    @property
    def peak(self) -> int:
        return self.base + self.added

    def to_dict(self) -> dict[str, Any]:
        return {"base": self.base, "fixed": self.fixed, "frames_in_flight": self.frames_in_flight,
                "frame": self.frame, "voxels": self.voxels, "write": self.write,
                "model": self.model, "inside_voxels": self.inside_voxels,
                "grid_voxels": self.grid_voxels, "added": self.added, "peak": self.peak}


def _inside_voxels(vox, frames) -> int:
    """Upper estimate of the inside voxels: the largest model volume over a few
    frames, in voxels, with 25 % for the boundary layer, overlaps and frames between."""
    from ...spline.quadrature import face_signed_volumes
    g, m = vox.grid, vox.model
    N = math.prod(g.array_shape)
    pick = sorted({frames[0], frames[len(frames) // 2], frames[-1]})
    vol = 0.0
    try:
        for t in pick:
            v = face_signed_volumes(vox.mesh, vox.mesh.extract_faces(m.control_points(t)),
                                    m.n_patches)
            vol = max(vol, float(np.abs(v).sum()))
    except Exception:  # noqa: BLE001 - an estimate: fall back to "everything inside"
        return N
    try:
        surface = 6.0 * (vol ** (2 / 3)) / g.spacing ** 2 if vol > 0 else 0.0
        return int(min(N, 1.25 * vol / g.spacing ** 3 + 2 * surface))
    except (OverflowError, ValueError):   # coordinates near the float range: bound by N
        return N


#: a slab holds at most this many times its share (by thickness) of the inside voxels: a
#: ball's middle slab holds 1.5 times its share; the heart's fullest slab at 512R holds
#: 1.08 times its share in slabs of 128 rows, 1.47-1.48 in slabs of 4-8 rows
SLAB_PEAK = 2.0
#: bytes of a stored (compressed) float32 field per inside voxel at most: a slab's write
#: reads the shard it rewrites and writes it anew (the heart: 1.9-2.3 at 512R, 1.9-2.7 at
#: 1024R)
_SHARD_BYTES_PER_INSIDE = 3


def estimate_run_memory(vox, *, frames, mode: str, memory_limit: float, dtype: str,
                        store_xi: bool, overlap: bool = True,
                        slab_rows: int | None = None, compute_rows: int | None = None,
                        slab_overlap: bool = False) -> MemoryEstimate:
    """Peak memory of voxelizing ``frames`` with the :class:`Voxelizer` ``vox``.

    Parameters
    ----------
    vox : Voxelizer
        Its grid and plans are used; nothing is allocated.
    frames : list of int
    mode : {"sequential", "batch"}
    memory_limit : float
        The batch queue's budget (bytes).
    dtype : {"float32", "float16"}
    store_xi : bool
    overlap : bool
        Sequential mode: one frame is written while the next is computed (two
        frames' outputs alive).
    slab_rows, compute_rows : int, optional
        Frames written in slabs of ``slab_rows`` rows, each computed in slabs of
        ``compute_rows`` (default: as many; :mod:`igavox.voxelize.slabs`): one slab's
        dense outputs and one compute slab's buffers are alive at once, with the
        whole frame's crossings and the shard a slab's write rewrites.
    slab_overlap : bool
        With ``slab_rows``: one written slab is written while the next is computed (two
        slabs' dense outputs alive).

    Returns
    -------
    MemoryEstimate
    """
    g = vox.grid
    Z, Y, X = g.array_shape
    N = Z * Y * X
    P = len(vox.plans)
    L = np.dtype(vox.labels_dtype).itemsize
    frame = frame_bytes(g, P, store_xi, L)
    if slab_rows:
        return _slab_estimate(vox, frames, slab_rows, compute_rows or slab_rows, dtype,
                              store_xi, frame, 2 if slab_overlap else 1)
    if mode == "batch" and len(frames) > 1:
        # queued frames + the one being written + the one being computed (fresh arrays),
        # and the voxelizer's own labels buffer
        in_flight = batch_depth(frame_bytes(g, P, store_xi), memory_limit) + 2
        labels_own = N * L
    else:
        # sequential: the frame computed and, with the overlap, the one being written
        in_flight, labels_own = (2 if overlap and len(frames) > 1 else 1), 0
    V = _inside_voxels(vox, frames)
    nf = vox.field_inputs.n_cp_columns if vox.options.interp == "exact" else 0
    # compact per-voxel buffers (voxel, patch, u, status, field columns), grown by 1.25,
    # twice: the field evaluation's temporaries are as large again (measured: without
    # this factor the heart at 128R and the cube at 200R peak 16-30 % above the sum);
    # per ray: counters, ownership, iterations, origins, about 8 crossings of 48 bytes
    voxels = (int(2 * 1.25 * V * (8 + 4 + 24 + 1 + 8 * nf)) + g.n_rays * (56 + 8 * 48)
              + labels_own)
    # store write: the float16 casts of every field at once, then for the largest array
    # blosc's output and the crc32c copy (zarr encodes a whole-chunk frame as it is)
    largest = N * max(12 if store_xi else 0, 4 if P else 0, L)
    write = (P * N * 2 if dtype == "float16" else 0) + 2 * largest
    # Bezier nets of a frame: the extraction, its flat copy and the fold check's work
    coeffs = sum(b.n_elements * math.prod(b.net_shape) for b in vox.mesh.blocks)
    model = 4 * coeffs * (4 + vox.field_inputs.n_cp_columns) * 8
    # the first frame loads the compiled kernels and starts zarr's and numba's threads:
    # 41-47 MB measured at 16R on the cube and the heart, whatever the grid
    return MemoryEstimate(base=current_rss(), fixed=_FIXED, frames_in_flight=in_flight, frame=frame,
                          voxels=voxels, write=write, model=model, inside_voxels=V,
                          grid_voxels=N)


def _slab_estimate(vox, frames, rows: int, compute: int, dtype: str, store_xi: bool,
                   frame: int, in_flight: int = 1) -> MemoryEstimate:
    """:func:`estimate_run_memory` of a run written in slabs of ``rows`` rows computed in
    slabs of ``compute`` rows (one frame, ``in_flight`` written slabs and one compute
    slab alive at a time)."""
    from ..slabs import slab_axis
    g = vox.grid
    N = math.prod(g.array_shape)
    n_cut = g.array_shape[slab_axis(g)]
    share = min(1.0, int(rows) / n_cut)
    part = min(share, int(compute) / n_cut)
    N_s = int(math.ceil(N * share))
    N_c = int(math.ceil(N * part))
    P = len(vox.plans)
    L = np.dtype(vox.labels_dtype).itemsize
    V = _inside_voxels(vox, frames)
    V_c = int(min(N_c, SLAB_PEAK * V * part))
    nf = vox.field_inputs.n_cp_columns
    rays_c = int(math.ceil(g.n_rays * part))
    # the compute slab's compact buffers as a frame's (see estimate_run_memory) and its
    # dense outputs (copied into the written slab's); the whole frame's crossings and
    # ray origins, the compute slab's per-ray counters
    voxels = (int(2 * 1.25 * V_c * (8 + 4 + 24 + 1 + 8 * nf)) + g.n_rays * (16 + 8 * 48)
              + rays_c * 56 + (int(math.ceil(frame * part)) if compute < rows else 0))
    largest = N_s * max(12 if store_xi else 0, 4 if P else 0, L)
    # the slab's casts and coarser levels (1/7 of it), zarr's and blosc's copies of its
    # largest array, and the shard its write rewrites, read and written
    write = ((P * N_s * 2 if dtype == "float16" else 0) + (P * 4 + L) * N_s // 7
             + 3 * largest + 2 * _SHARD_BYTES_PER_INSIDE * V)
    coeffs = sum(b.n_elements * math.prod(b.net_shape) for b in vox.mesh.blocks)
    model = 4 * coeffs * (4 + vox.field_inputs.n_cp_columns) * 8
    return MemoryEstimate(base=current_rss(), fixed=_FIXED, frames_in_flight=in_flight,
                          frame=int(math.ceil(frame * share)), voxels=voxels, write=write,
                          model=model, inside_voxels=V, grid_voxels=N)
