"""A run whose frames are too large to hold whole: each frame in slabs (the ``voxelize`` job).

:func:`plan_slabs` decides, before anything is created, whether a run's frames
are computed in slabs and how thick: only when the whole-frame estimate
(:func:`~.memory.estimate_run_memory`) exceeds the memory available, or when
the caller forces a thickness.  The thickness is then the largest multiple of
:func:`~igavox.store.slabs.slab_unit`'s rows whose estimate fits the budget:
``--memory-limit`` in batch mode (at most what is available), what is
available in sequential mode.  :func:`run_frames_slabs` voxelizes and writes
the pending frames, each slab by slab, one frame at a time, and commits each
frame after its last slab.
"""

from __future__ import annotations

from ...errors import IgavoxError
from ...jit import work_clock

__all__ = ["plan_slabs", "run_frames_slabs"]


def plan_slabs(vox, spec, *, frames, mode: str, memory_limit: float, dtype: str,
               avail: int | None, whole, slab_rows: int | None, dask) -> tuple[int | None, object]:
    """``(thickness or None, the run's estimate)``.

    Parameters
    ----------
    vox : Voxelizer
    spec : StoreSpec
        The store the run writes (its levels and chunks set the slabs' unit).
    whole : MemoryEstimate
        The whole-frame estimate of the run.
    slab_rows : int, optional
        ``None``: slabs only when ``whole`` does not fit ``avail``; ``0``: never;
        ``n > 0``: slabs of ``n`` rows, rounded up to the unit.

    Raises
    ------
    IgavoxError
        Slabs forced where they cannot be (CUDA, ``--dask``, ``--interp`` other than
        exact).
    """
    from ...store.slabs import slab_unit
    from ..slabs import can_slab, slab_axis
    from .memory import estimate_run_memory
    if slab_rows == 0 or (slab_rows is None and (avail is None or whole.added <= avail)):
        return None, whole
    why = "--dask runs whole frames on its workers" if dask is not None else can_slab(vox)
    if why is not None:
        if slab_rows is not None:
            raise IgavoxError(f"slabs do not apply here: {why}")
        return None, whole          # (refused by the caller with the whole-frame figure)
    n = vox.grid.array_shape[slab_axis(vox.grid)]
    unit, _aligned = slab_unit(spec, slab_axis(vox.grid))

    def estimate(rows):
        return estimate_run_memory(vox, frames=frames, mode=mode, memory_limit=memory_limit,
                                   dtype=dtype, store_xi=spec.store_xi, slab_rows=rows)
    if slab_rows is not None:
        rows = min(n, -(-int(slab_rows) // unit) * unit)
        return rows, estimate(rows)
    budget = min(memory_limit, avail) if mode == "batch" else avail
    rows, est = unit, estimate(unit)
    while rows + unit < n:
        nxt = estimate(rows + unit)
        if nxt.added > budget:
            break
        rows, est = rows + unit, nxt
    return rows, est


def run_frames_slabs(vox, store, frames, pending, *, rows: int, totals: dict,
                     progress=None, resumed: int = 0) -> int:
    """Voxelize and write the ``pending`` stored frames in slabs of ``rows`` rows; returns
    how many were written."""
    from ...store.slabs import SlabWriter
    from ..rays.cpu import CpuRays
    from ..slabs import Slab, frame_slabs, slab_axis, slab_rows as cut
    axis = slab_axis(vox.grid)
    plan = cut(vox.grid.array_shape[axis], rows)
    rays = CpuRays(vox)                # the slabs' buffers, kept from frame to frame
    done = 0
    t_start = work_clock()
    for i in pending:
        writer = SlabWriter(store, i, axis)
        for part in frame_slabs(vox, frames[i], plan, rays):
            if isinstance(part, Slab):
                writer.write(part.r0, part.r1, part.labels, part.fields, xi=part.xi,
                             flags=part.flags if store.spec.store_flags else None)
                continue
            part.stats["frame"] = frames[i]
            timings = {k: v for k, v in part.timings.items() if k != "store_write"}
            stats = {k: v for k, v in part.stats.items() if k != "intersect"}
            seconds = writer.commit(timings=timings, stats=stats)
            for k, v in part.timings.items():
                totals[k] = totals.get(k, 0.0) + v
            totals["store_write"] += seconds
        done += 1
        if progress is not None:
            progress(resumed + done, store.n_frames, (work_clock() - t_start) / done)
    return done
