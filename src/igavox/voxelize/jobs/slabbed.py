"""A run whose frames are too large to hold whole: each frame in slabs (the ``voxelize`` job).

:func:`plan_slabs` decides, before anything is created, whether a run's frames
are computed in slabs and how thick: when the whole-frame run
(:func:`~.memory.estimate_run_memory`) does not fit the memory available, in
batch mode also when one whole frame's buffers exceed ``--memory-limit``, or
when the caller forces a thickness.  The thickness is then the largest
multiple of :func:`~igavox.store.slabs.slab_unit`'s rows whose estimate fits
both.  :func:`run_frames_slabs` voxelizes and writes
the pending frames, each slab by slab, one frame at a time, and commits each
frame after its last slab.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ...errors import IgavoxError
from ...jit import work_clock

__all__ = ["plan_slabs", "run_frames_slabs"]


#: compute slabs this thin at the least (a slab's per-call overheads: slicing the
#: crossings, the kernels' thread start)
MIN_COMPUTE_ROWS = 8


def plan_slabs(vox, spec, *, frames, mode: str, memory_limit: float, dtype: str,
               avail: int | None, whole, slab_rows: int | None, dask
               ) -> tuple["SlabPlan | None", object]:
    """``(SlabPlan or None, the run's estimate)``.

    Slabs when the whole-frame run does not fit what is available, or in batch mode
    when one whole frame's grid bytes (:func:`_grid_bytes`) exceed ``memory_limit``;
    then as thick as fit both (the thinnest where none does: the caller refuses
    what does not fit ``avail``), with the writes beside the compute where two
    written slabs fit.

    A frame is written in slabs of a multiple of :func:`~igavox.store.slabs.slab_unit`'s
    rows (whole chunks: each write rewrites the shards it touches) and each of those
    computed in slabs of fewer rows where the budget needs it (their arrays copied
    into the written slab's).

    Parameters
    ----------
    vox : Voxelizer
    spec : StoreSpec
        The store the run writes (its levels and chunks set the slabs' unit).
    whole : MemoryEstimate
        The whole-frame estimate of the run.
    slab_rows : int, optional
        ``None``: slabs where needed (above); ``0``: never;
        ``n > 0``: slabs of ``n`` rows rounded up to the unit, or below the unit,
        written slabs of the unit computed in slabs of ``n`` rows.

    Raises
    ------
    IgavoxError
        Slabs forced where they cannot be (CUDA, ``--dask``, ``--interp`` other than
        exact).
    """
    from ...store.slabs import slab_unit
    from ..slabs import can_slab, slab_axis
    from .memory import estimate_run_memory

    def estimate(rows=None, compute=None, m=mode, overlap=False):
        return estimate_run_memory(vox, frames=frames, mode=m, memory_limit=memory_limit,
                                   dtype=dtype, store_xi=spec.store_xi, overlap=False,
                                   slab_rows=rows, compute_rows=compute,
                                   slab_overlap=overlap)

    def fits(e) -> bool:
        return ((avail is None or e.added <= avail)
                and (mode != "batch" or _grid_bytes(e) <= memory_limit))
    if slab_rows == 0:
        return None, whole
    if slab_rows is None and (avail is None or whole.added <= avail) and (
            mode != "batch" or _grid_bytes(estimate(m="sequential")) <= memory_limit):
        return None, whole
    why = "--dask runs whole frames on its workers" if dask is not None else can_slab(vox)
    if why is not None:
        if slab_rows is not None:
            raise IgavoxError(f"slabs do not apply here: {why}")
        return None, whole          # (refused by the caller with the whole-frame figure)
    n = vox.grid.array_shape[slab_axis(vox.grid)]
    unit, _aligned = slab_unit(spec, slab_axis(vox.grid))
    unit = min(unit, n)
    if slab_rows is not None:
        rows, compute = unit, int(slab_rows)
        if slab_rows >= unit:
            rows = compute = min(n, -(-int(slab_rows) // unit) * unit)
        overlap = fits(estimate(rows, compute, overlap=True))
        return SlabPlan(rows, compute, overlap), estimate(rows, compute, overlap=overlap)

    def search(overlap):
        # the thinnest written slab, computed as thick as fits (halving), then written
        # slabs as thick as fit with computed ones of that thickness
        compute = unit
        est = estimate(unit, compute, overlap=overlap)
        while not fits(est) and compute > MIN_COMPUTE_ROWS:
            compute = max(MIN_COMPUTE_ROWS, compute // 2)
            est = estimate(unit, compute, overlap=overlap)
        rows = unit
        while fits(est) and rows + unit < n:
            nxt = estimate(rows + unit, compute if compute < unit else rows + unit,
                           overlap=overlap)
            if not fits(nxt):
                break
            rows, est = rows + unit, nxt
            if compute == rows - unit:
                compute = rows
        return SlabPlan(rows, compute, overlap), est
    # the writes beside the compute where two written slabs fit, else one at a time
    plan, est = search(True)
    if not fits(est):
        plan, est = search(False)
    return plan, est


def _grid_bytes(e) -> int:
    """What an estimate books for the grid (what ``--memory-limit`` bounds): the frames'
    or slab's dense outputs, the per-voxel buffers and the store write."""
    return e.frames_in_flight * e.frame + e.voxels + e.write


class SlabPlan(NamedTuple):
    """How a run's frames go in slabs."""

    rows: int        # rows of a written slab (the last one of a frame fewer)
    compute: int     # rows of a compute slab (at most ``rows``)
    overlap: bool    # a writer thread writes one slab while the next is computed


class _Buffer:
    """A written slab's arrays, filled from the compute slabs inside it."""

    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def take(self, name, shape, dtype) -> np.ndarray:
        a = self.arrays.get(name)
        if a is None or a.shape != shape or a.dtype != dtype:
            self.arrays.pop(name, None)
            a = self.arrays[name] = np.empty(shape, dtype)
        return a


def _written_slabs(vox, t, written, computed, rays, axis, sets: int = 1):
    """``frame_slabs`` over compute slabs of ``computed`` rows, gathered into the written
    slabs ``written``: yields each written :class:`Slab`, then the :class:`SlabFrame`.

    ``sets``: written slabs alive at once (2: one written while the next is computed);
    a slab's arrays are overwritten ``sets`` slabs later.
    """
    from ..slabs import Slab, frame_slabs, slab_rows as cut
    parts = [p for w0, w1 in written for p in
             ((w0 + a, w0 + b) for a, b in cut(w1 - w0, computed))]
    if computed >= max(w1 - w0 for w0, w1 in written):
        yield from frame_slabs(vox, t, parts, rays, in_flight=sets)
        return
    bufs = [_Buffer() for _ in range(sets)]
    slabs = iter(written)
    w0, w1 = next(slabs)
    cur, k = None, 0
    for part in frame_slabs(vox, t, parts, rays):
        if not isinstance(part, Slab):
            yield part
            continue
        if cur is None:
            buf, k = bufs[k % sets], k + 1
            shape = list(part.labels.shape)
            shape[axis] = w1 - w0
            shape = tuple(shape)
            cur = Slab(r0=w0, r1=w1, labels=buf.take("labels", shape, part.labels.dtype),
                       fields={n: buf.take(n, shape, a.dtype) for n, a in part.fields.items()},
                       xi=None if part.xi is None else buf.take("xi", shape + (3,),
                                                                part.xi.dtype),
                       flags=buf.take("flags", shape, part.flags.dtype))
        sel = [slice(None)] * 3
        sel[axis] = slice(part.r0 - w0, part.r1 - w0)
        sel = tuple(sel)
        cur.labels[sel] = part.labels
        cur.flags[sel] = part.flags
        for n, a in part.fields.items():
            cur.fields[n][sel] = a
        if part.xi is not None:
            cur.xi[sel] = part.xi
        if part.r1 == w1:
            yield cur
            cur = None
            w0, w1 = next(slabs, (None, None))


def run_frames_slabs(vox, store, frames, pending, *, plan: SlabPlan, totals: dict,
                     progress=None, resumed: int = 0) -> int:
    """Voxelize and write the ``pending`` stored frames as ``plan`` says; returns how many
    were written.  With ``plan.overlap`` a writer thread
    (:class:`~igavox.voxelize.jobs.writer.FrameWriter`, two slots) writes each slab while
    the next is computed; the frame is committed on this thread once all are written."""
    from ...store.slabs import SlabWriter
    from ..rays.cpu import CpuRays
    from ..slabs import Slab, slab_axis, slab_rows as cut
    from .writer import FrameWriter
    axis = slab_axis(vox.grid)
    written = cut(vox.grid.array_shape[axis], plan.rows)
    sets = 2 if plan.overlap else 1
    rays = CpuRays(vox)                # the slabs' buffers, kept from frame to frame
    flags = store.spec.store_flags
    done = 0
    t_start = work_clock()
    for i in pending:
        writer = SlabWriter(store, i, axis)

        def write(_, s, writer=writer):
            writer.write(s.r0, s.r1, s.labels, s.fields, xi=s.xi,
                         flags=s.flags if flags else None)
        parts = iter(_written_slabs(vox, frames[i], written, plan.compute, rays, axis, sets))
        last = None
        if plan.overlap:
            with FrameWriter(write, slots=2) as behind:
                while last is None:
                    behind.reserve()           # a free set before the next is computed
                    part = next(parts)
                    if isinstance(part, Slab):
                        behind.submit(i, part)
                    else:
                        last = part
        else:
            for part in parts:
                if isinstance(part, Slab):
                    write(i, part)
                else:
                    last = part
        last.stats["frame"] = frames[i]
        timings = {k: v for k, v in last.timings.items() if k != "store_write"}
        stats = {k: v for k, v in last.stats.items() if k != "intersect"}
        seconds = writer.commit(timings=timings, stats=stats)
        for k, v in last.timings.items():
            totals[k] = totals.get(k, 0.0) + v
        totals["store_write"] += seconds
        done += 1
        if progress is not None:
            progress(resumed + done, store.n_frames, (work_clock() - t_start) / done)
    return done
