"""One frame in slabs of whole rays: a grid too large to hold whole, a slab at a time.

A frame's crossings are found once for the whole grid (their buffers are per
ray, a few hundred bytes each); infill, inversion and fields then run on the
rays of one slab at a time.  A slab is a range of rows ``[r0, r1)`` along the
first cross axis of the ray grid (``grid.cross_axes[0]``; array axis 1, ``Y``,
with the default ray axis ``z``): its rays are consecutive in the crossings'
CSR order, every one of its voxels lies on one of its rays, and every ray
kernel is a function of the ray alone, so a slab's arrays are exactly the
region ``[:, r0:r1, :]`` of the whole frame's, bit for bit (the same kernels
on sub-arrays: nothing new is compiled).  What is taken of the whole grid:
the ray origins (sliced, not recomputed from a shifted origin) and the
inversion tolerance (relative to the whole grid's longest side).

The ``shepard`` and ``nearest`` modes compute voxel centres from the grid's
origin and a flat voxel index; in a slab's sub-grid that sum rounds
differently, so they are not slabbed (:func:`can_slab`).

:func:`frame_slabs` yields each slab's arrays as a :class:`Slab` and the
frame's statistics at the end, summed as the whole frame's would be; the
store's :class:`~igavox.store.slabs.SlabWriter` writes the slabs and
commits the frame once all are written.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from typing import Any, Iterator

import numpy as np

from ..grid import VoxelGrid
from ..jit import compile_seconds, work_clock
from .intersect.crossings import Crossings
from .options import PHASES
from .outputs import RayLayout

__all__ = ["Slab", "SlabFrame", "can_slab", "slab_rows", "frame_slabs", "slab_axis"]


def slab_axis(grid: VoxelGrid) -> int:
    """The array axis (of ``(Z, Y, X)``) that slabs cut: the ray grid's first cross axis."""
    return 2 - grid.cross_axes[0]


def can_slab(vox) -> str | None:
    """Why the frames of ``vox`` cannot be slabbed, or ``None`` when they can."""
    if vox.backend != "cpu":
        return "the CUDA backend runs whole frames"
    if vox.options.interp != "exact":
        return (f"--interp {vox.options.interp} computes voxel centres from the grid's "
                "origin, which a slab's sub-grid rounds differently")
    return None


def slab_rows(n: int, thickness: int) -> list[tuple[int, int]]:
    """``[(r0, r1), ...]``: ``n`` rows in slabs of ``thickness`` (the last one shorter)."""
    thickness = max(1, int(thickness))
    return [(r0, min(n, r0 + thickness)) for r0 in range(0, n, thickness)]


@dataclass(kw_only=True, eq=False)
class Slab:
    """Rows ``r0:r1`` (along :func:`slab_axis`) of a frame's arrays, shapes ``(Z, r1-r0, X)``
    with the default ray axis (the frame's shape with that axis cut)."""

    r0: int
    r1: int
    labels: np.ndarray
    fields: dict[str, np.ndarray]
    xi: np.ndarray | None
    flags: np.ndarray


@dataclass(kw_only=True, eq=False)
class SlabFrame:
    """What :func:`frame_slabs` gives after the last slab: the frame's stats and timings."""

    stats: dict[str, Any] = dc_field(default_factory=dict)
    timings: dict[str, float] = dc_field(default_factory=dict)


class _SlabGrid:
    """The grid of one slab as the CPU ray stages read it: the whole grid's, with rows
    ``r0:r1`` of the first cross axis, and the whole grid's ray origins of those rows."""

    def __init__(self, g: VoxelGrid, r0: int, r1: int, origins: np.ndarray):
        a, b = g.cross_axes
        shape = list(g.shape)
        shape[a] = r1 - r0
        origin = list(g.origin)
        origin[a] = origin[a] + r0 * g.spacing   # (not used by the exact mode's kernels)
        self.sub = VoxelGrid(origin=tuple(origin), spacing=g.spacing, shape=tuple(shape),
                             ray_axis=g.ray_axis)
        self._origins = origins[r0 * g.shape[b]:r1 * g.shape[b]]

    def __getattr__(self, name):
        return getattr(self.sub, name)

    def ray_origins(self) -> np.ndarray:
        return self._origins


class _SlabVoxelizer:
    """A :class:`~.voxelizer.Voxelizer` seen through one slab's grid (what
    :class:`~.rays.cpu.CpuRays` reads of it): outputs reused ``in_flight`` slabs later."""

    def __init__(self, vox, grid, in_flight: int = 1):
        self._vox, self.grid = vox, grid
        self.reuse_outputs, self.in_flight = True, in_flight

    def __getattr__(self, name):
        return getattr(self._vox, name)


def _slice_crossings(cr: Crossings, ray0: int, ray1: int) -> Crossings:
    c0, c1 = int(cr.ray_ptr[ray0]), int(cr.ray_ptr[ray1])
    return Crossings(ray_ptr=cr.ray_ptr[ray0:ray1 + 1] - c0, t=cr.t[c0:c1],
                     patch=cr.patch[c0:c1], entering=cr.entering[c0:c1],
                     face=cr.face[c0:c1], uv=cr.uv[c0:c1], flags=cr.flags[c0:c1],
                     stats=cr.stats)


def _merge_pairs(pairs: dict, rows: np.ndarray) -> None:
    for p, q, n in rows.tolist():
        pairs[(p, q)] = pairs.get((p, q), 0) + n


def frame_slabs(vox, t: int, rows: list[tuple[int, int]], rays=None, *, in_flight: int = 1
                ) -> Iterator[Slab | SlabFrame]:
    """Voxelize frame ``t`` of ``vox`` slab by slab.

    Parameters
    ----------
    vox : Voxelizer
        A CPU one (see :func:`can_slab`).
    t : int
    rows : list of (r0, r1)
        The slabs, rows along :func:`slab_axis`, covering it in order.
    rays : CpuRays, optional
        The slabs' ray stages, kept across frames for their buffers (a fresh
        one by default).
    in_flight : int
        Slabs alive at once: a slab's arrays are overwritten ``in_flight`` slabs
        later (2: one written while the next is computed).

    Yields
    ------
    Slab
        Each slab in turn; its arrays are overwritten by the next one's.
    SlabFrame
        Last: the frame's statistics (as :meth:`Voxelizer.frame` gives them)
        and timings (each phase summed over the slabs).
    """
    from .intersect.faces import find_crossings
    from .rays.cpu import CpuRays
    from .rays.infill import overlap_pairs
    o, g = vox.options, vox.grid
    Z, Y, X = g.array_shape
    timings = dict.fromkeys(PHASES, 0.0)
    clock, compile0 = work_clock, compile_seconds()
    c0 = clock()
    pts = vox.model.check_frame(t)
    bez, nets, net_ptr = vox.rays.extract(pts, vox.field_inputs.extraction_columns(t))
    orient = vox.orientation(bez.faces)
    c1 = clock()
    cr = find_crossings(vox.mesh, bez, g, method=o.intersect, orientation=orient,
                        tolerance=o.tolerance, seed=o.seed, raster=None)
    folds = vox.rays.folds()
    c2 = clock()
    timings.update(extraction=c1 - c0, intersection=c2 - c1)
    tol = RayLayout.of(g, o.inversion_tolerance).tol
    n_b = g.shape[g.cross_axes[1]]
    rays = rays if rays is not None else CpuRays(vox)
    V = defects = defect_rays = overlaps = failed = extended = iters = 0
    pairs: dict[tuple[int, int], int] = {}
    cut = slab_axis(g)
    origins = g.ray_origins()
    for r0, r1 in rows:
        a0 = clock()
        sg = _SlabGrid(g, r0, r1, origins)
        rays.vox = _SlabVoxelizer(vox, sg, in_flight)
        rays.layout = RayLayout.of(sg.sub, o.inversion_tolerance)._replace(tol=tol)
        scr = _slice_crossings(cr, r0 * n_b, r1 * n_b)
        rays.allocate()           # (new buffers for a slab of another thickness)
        timings["allocation"] += clock() - a0
        out = rays.run(t, pts, bez, nets, net_ptr, scr, clock)
        for k, v in out.seconds.items():
            timings[k] += v
        V += out.V
        defects += int(out.counters[:, 0].sum())
        defect_rays += int((out.counters[:, 0] > 0).sum())
        overlaps += int(out.counters[:, 1].sum())
        _merge_pairs(pairs, overlap_pairs(scr.ray_ptr, scr.patch, out.k0, out.k1,
                                          out.counters))
        failed += out.n_failed
        extended += out.n_extended
        iters += int(out.iters.sum())
        shape = list(g.array_shape)
        shape[cut] = r1 - r0
        shape = tuple(shape)
        yield Slab(r0=r0, r1=r1, labels=out.labels.reshape(shape),
                   fields={p.name: out.dense[j].reshape(shape) for j, p in enumerate(vox.plans)},
                   xi=None if out.xi is None else out.xi.reshape(shape + (3,)),
                   flags=out.flags.reshape(shape))
    # as Voxelizer._assemble and overlap_pairs order them: most voxels first, then (p, q)
    ordered = sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0]))
    stats = {
        "inside_voxels": V, "crossings": cr.n_crossings,
        "folded_patches": list(folds.folded),
        "fold_uncertain_patches": list(folds.uncertain),
        "parity_defects": defects, "defect_rays": defect_rays, "overlap_voxels": overlaps,
        "overlapping_patches": [[p, q, n] for (p, q), n in ordered],
        "inversion_failures": failed, "extended_voxels": extended,
        "newton_iterations_per_voxel": (float(iters / V) if V and vox.need_u else 0.0),
        "backend": vox.backend_name, "intersect": dict(cr.stats)}
    timings["compile"] = compile_seconds() - compile0
    yield SlabFrame(stats=stats, timings=timings)
