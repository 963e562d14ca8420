"""Voxelize a frame range into a resumable store (the CLI's ``voxelize`` job).

``--mode sequential`` holds one frame at a time (the paper's low-memory
mode).  ``--mode batch`` keeps several frames in flight within
``--memory-limit``: while the kernels compute the next frames, a writer
thread compresses and writes the finished ones (zstd releases the GIL), so
computation and store writes overlap.  Either way every frame is marked done
only after its data is written, so an interrupted run resumes from the frames
it finished.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ...errors import IgavoxError
from ...jit import compile_seconds, work_clock
from ...model import model_checksum
from ..options import PHASES, VoxelizeOptions
from ..voxelizer import Voxelizer
from .cluster_use import check_dask, may_have_work, send_model_instead

__all__ = ["run_voxelize", "RunReport", "store_totals"]


@dataclass(kw_only=True)
class RunReport:
    """What a run did: frames written now and before, totals per phase, the store's stats.

    ``seconds_per_phase`` covers the frames written by this run; ``stats`` the
    whole store (every done frame, also those of earlier runs).  ``how`` is
    the store's :attr:`~igavox.store.VoxelStore.how` (``"kept"``: ``overwrite``
    was asked for, but the settings are the same, so the store was resumed).
    """

    store: str
    frames_total: int
    frames_written: int
    frames_resumed: int
    seconds_per_phase: dict
    stats: dict
    grid: dict
    how: str = "created"
    memory: dict | None = None
    #: with ``dask``: the scheduler ``address``, ``cluster``, ``workers`` (worker -> frames
    #: written), ``setup_seconds`` (worker -> its one-time setup), ``model`` (how it got there)
    dask: dict | None = None
    #: where the ray stages ran ("cpu", or "cuda: <GPU name>")
    backend: str = "cpu"
    #: seconds from the first frame started to the last frame committed: what the user
    #: waited for the frames (compiles included), less than the phases' sum when the
    #: store writes overlap the compute
    wall_seconds: float = 0.0
    #: whether the store writes ran beside the compute (a writer thread)
    overlapped: bool = False
    #: seconds of phase work the overlap hid: the phases' sum (compiles apart) less the
    #: wall time (its compiles apart)
    hidden_seconds: float = 0.0


def _refusal(path, est, avail, limit_name, *, options, mode, store_xi, n_fields) -> str:
    from .memory import format_bytes
    g = est.grid_voxels
    tips = []
    scaled = max(est.added - est.model, 1)
    room = (avail or 0) - est.model
    ratio = (room / scaled) ** (1 / 3) if room > 0 else 0.0
    if options.resolution is not None and ratio > 0:
        r = int(options.resolution * ratio) // 8 * 8
        tips.append(f"-r {r}" if r >= 8 else "a much smaller -r")
    elif options.voxel_size is not None and ratio > 0:
        tips.append(f"--voxel-size {options.voxel_size / ratio:.3g}")
    else:
        tips.append("a smaller -r")
    # (a batch of one frame in flight holds no more than a sequential run)
    if mode == "batch" and est.frames_in_flight > 1:
        tips.append("--mode sequential or a lower --memory-limit")
    if store_xi:
        tips.append("no --store-xi")
    if n_fields > 1:
        tips.append("fewer --field")
    return (f"{path}: this run needs about {format_bytes(est.peak)} ({format_bytes(est.added)} "
            f"beyond the {format_bytes(est.base)} in use: {g:,} voxels per frame, "
            f"{est.frames_in_flight} frame(s) in flight) but {limit_name} leaves "
            f"{format_bytes(avail)}; use {', '.join(tips)} (--dtype float16 shrinks the store, "
            "not the run); nothing was created")


def _remove_new_store(store) -> None:
    """Remove a store this run created (or swapped in) when no frame got done."""
    if store.how in ("created", "replaced") and not store.done_frames().any():
        store.close()
        with contextlib.suppress(Exception):   # best effort: the run's own error stands
            store.discard(store.path)


def store_totals(store) -> dict:
    """Voxelizer diagnostics summed over every done frame of ``store``."""
    total = {"parity_defects": 0, "overlap_voxels": 0, "inversion_failures": 0,
             "extended_voxels": 0, "inside_voxels": 0, "frames": 0}
    folded: dict[int, list[int]] = {}
    overlaps: dict[tuple[int, int], list] = {}  # (p, q) -> [voxels, frames]
    for i, rec in enumerate(store.attrs["frames"]):
        if rec is None:
            continue
        fr = rec.get("frame", {})
        total["frames"] += 1
        for k in ("parity_defects", "overlap_voxels", "inversion_failures", "extended_voxels",
                  "inside_voxels"):
            total[k] += int(fr.get(k, 0) or 0)
        t = int(fr.get("frame", store.spec.frame_indices[i]))
        if fr.get("folded_patches"):
            folded[t] = list(fr["folded_patches"])
        for p, q, n in fr.get("overlapping_patches", ()):
            entry = overlaps.setdefault((p, q), [0, []])
            entry[0] += n
            entry[1].append(t)
    total["folded_frames"] = folded
    total["overlapping_patches"] = [
        {"patches": [p, q], "voxels": n, "frames": sorted(f)}
        for (p, q), (n, f) in sorted(overlaps.items(), key=lambda kv: -kv[1][0])]
    return total


def run_voxelize(model, path: str, *, options: VoxelizeOptions, frames: list[int],
                 mode: str = "sequential", memory_limit: float = 2.0e9,
                 dtype: str = "float32", overwrite: bool = False, wait: bool = False,
                 check_memory: bool = True,
                 progress: Callable[[int, int, float], None] | None = None,
                 dask=None, loader: Callable[[], object] | None = None,
                 backend: str = "cpu", store_layout: dict | None = None,
                 source: dict | None = None, cluster=None,
                 slab_rows: int | None = None) -> RunReport:
    """Voxelize ``frames`` of ``model`` into the store at ``path`` (resuming it).

    Parameters
    ----------
    model : Model
    path : str
        Zarr store directory.
    options : VoxelizeOptions
    frames : list of int
        Model frames to store (stored frame ``i`` is ``frames[i]``).
    mode : {"sequential", "batch"}
    memory_limit : float
        Bytes that frames in flight may use in batch mode.
    dtype : {"float32", "float16"}
    overwrite : bool
        Replace an existing store made with different settings (one with the
        same settings is resumed).
    wait : bool
        Wait for another writer of the store to finish instead of failing.
    check_memory : bool
        Refuse (before creating anything) a run whose estimated peak memory
        exceeds what the process may allocate.
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)`` after each frame.
    dask : str or distributed.Client, optional
        Spread the frames over a Dask cluster: ``"local:N"`` (a LocalCluster
        of N worker processes, one thread each), a scheduler address
        (``"tcp://host:8786"``), or a connected ``distributed.Client``.
        Workers write their frames straight into the store (a path every
        worker sees); this process holds the writer lock and commits the
        frame records.  Bit-identical to a run without it.  See
        :mod:`igavox.voxelize.jobs.distributed`.
    loader : callable, optional
        With ``dask``: a picklable callable that rebuilds ``model`` on a
        worker (``igavox voxelize`` passes the file names); default: the
        model is pickled and sent to every worker.
    backend : {"cpu", "cuda", "auto"}
        Where the ray stages run (:mod:`igavox.voxelize.cuda`).  Recorded in the
        store's parameters and in every frame record; a store may be resumed on
        another backend (the values agree to float rounding).
    store_layout : dict, optional
        ``levels``, ``shards``, ``chunks`` of the store (:class:`~igavox.store.StoreSpec`;
        default: an automatic pyramid, automatic sharding).
    source : dict, optional
        How the model was loaded (:func:`igavox.io.recorded.source_record`),
        recorded in the store's parameters so that probes find the model for
        exact values; default: a built-in demo's recipe, else nothing.  Not
        compared on resume.
    cluster : ClusterStart, optional
        The cluster of ``dask``, started by the caller before it loaded the
        model (:func:`~.cluster_use.start_cluster_early`); this run closes it.
    slab_rows : int, optional
        Frames in slabs of rays (:mod:`igavox.voxelize.jobs.slabbed`): ``None``
        where a whole frame does not fit the memory available or, in batch mode,
        ``memory_limit`` (as thick as fit), ``0`` never, ``n`` in slabs of ``n`` rows
        (see :func:`~igavox.voxelize.jobs.slabbed.plan_slabs`).  Bit-identical to a
        run without slabs.

    Returns
    -------
    RunReport

    Raises
    ------
    IgavoxError
        Bad options, a store with other settings or held by another writer,
        not enough memory (by the estimate, or when an allocation fails).
    """
    if mode not in ("sequential", "batch"):
        raise IgavoxError(f"--mode must be sequential or batch, not {mode!r}")
    check_dask(dask, mode, backend)
    compile_start = compile_seconds()   # numba compiles (a first run) book apart
    if dask is not None and loader is not None and send_model_instead(dask, model):
        loader = None
    started = cluster
    if started is None and dask is not None and may_have_work(path, frames, wait):
        # the cluster starts and its workers load the kernels (and the model) while
        # this process builds the grid and the tables
        from .distributed import ClusterStart
        started = ClusterStart(dask, loader=loader)
    try:
        report = _run(model, path, options=options, frames=frames, mode=mode,
                      memory_limit=memory_limit, dtype=dtype, overwrite=overwrite, wait=wait,
                      check_memory=check_memory, progress=progress, dask=dask,
                      loader=loader, backend=backend, started=started,
                      compile_start=compile_start, store_layout=store_layout,
                      source=source, slab_rows=slab_rows)
    except BaseException:
        if started is not None:
            started.close(stopped=True)
        raise
    if started is not None:
        started.close()
    return report


#: what a store's layout defaults to when a run names none and no store is there
_LAYOUT_DEFAULTS = {"levels": None, "shards": "auto", "chunks": 128}


def _kept_layout(path, layout: dict, overwrite: bool, units: dict) -> dict:
    """The spec's ``levels``, ``shards``, ``chunks`` and units for a run into ``path``.

    What the run names is taken as named.  What it leaves to the default is, when a
    store of an earlier igavox is there to resume, what that store has: its pyramid
    and chunking (stores written before the pyramid have one level and "legacy"
    chunks), and a unit it had no name for (empty) stays empty.  None of these
    changes a stored value, and a resume across an upgrade should not need
    ``--overwrite``.  With ``overwrite`` the defaults: a store of another layout is
    replaced by one of today's.
    """
    out = {**_LAYOUT_DEFAULTS, **units, **layout}
    if overwrite:
        return out
    try:
        from ...store import VoxelStore
        with VoxelStore.open(path) as old:
            stored = old.spec
    except Exception:  # noqa: BLE001 - no store there (or a broken one: the run says)
        return out
    for key in _LAYOUT_DEFAULTS:
        if key not in layout:
            out[key] = getattr(stored, key)
    for key in units:
        if not getattr(stored, key):
            out[key] = ""
    return out


def _source_parameter(model, source) -> dict:
    from ...io.recorded import SOURCE_KEY, source_of
    record = source if source is not None else source_of(model)
    return {SOURCE_KEY: record} if record else {}


def _run(model, path, *, options, frames, mode, memory_limit, dtype, overwrite, wait,
         check_memory, progress, dask, loader, backend, started, compile_start,
         store_layout=None, source=None, slab_rows=None) -> RunReport:
    """:func:`run_voxelize` once its options are checked (and the cluster is starting)."""
    from ...version import __version__
    from ...store import FieldSpec, StoreSpec, VoxelStore, labels_dtype_for
    from .memory import (
        available_memory,
        batch_depth,
        estimate_run_memory,
        format_bytes,
        frame_bytes,
    )
    # the grid covers every frame of the model, not only the selected ones, so that
    # stores of different frame ranges of one animation line up voxel for voxel
    vox = Voxelizer(model, options, reuse_outputs=(mode == "sequential"), backend=backend,
                    defer=(mode == "batch"))
    spec = StoreSpec(
        grid=vox.grid, frame_indices=tuple(frames),
        times=tuple(float(model.times[t]) for t in frames),
        fields=tuple(FieldSpec(name=p.name, units=p.units, dtype=dtype,
                               source_field=p.source, quantity=p.quantity)
                     for p in vox.plans),
        labels_dtype=labels_dtype_for(model.n_patches), store_xi=options.store_xi,
        store_flags=True,   # every voxel's inversion status, failures included
        parameters={**options.to_dict(), "dtype": dtype, "grid": vox.grid.to_dict(),
                    "backend": vox.backend_name,
                    **_source_parameter(model, source)},
        input_checksum=model_checksum(model), igavox_version=__version__,
        **_kept_layout(path, store_layout or {}, overwrite, {
            "length_unit": str(model.metadata.get("length_unit", "")),
            "time_unit": str(model.metadata.get("time_unit", ""))}))
    # memory: estimated from the grid, fields and mode before anything is allocated; a
    # sequential run writes one frame while it computes the next when two fit
    overlap = dask is None and len(frames) > 1
    est = estimate_run_memory(vox, frames=frames, mode=mode, memory_limit=memory_limit,
                              dtype=dtype, store_xi=options.store_xi, overlap=overlap)
    avail, limit_name = available_memory()
    if overlap and mode == "sequential" and avail is not None and est.added > avail:
        overlap = False
        est = estimate_run_memory(vox, frames=frames, mode=mode, memory_limit=memory_limit,
                                  dtype=dtype, store_xi=options.store_xi, overlap=False)
    from .slabbed import plan_slabs, run_frames_slabs
    slabs, est = plan_slabs(vox, spec, frames=frames, mode=mode, memory_limit=memory_limit,
                            dtype=dtype, avail=avail, whole=est, slab_rows=slab_rows,
                            dask=dask)
    if check_memory and avail is not None and est.added > avail:
        raise IgavoxError(_refusal(path, est, avail, limit_name, options=options, mode=mode,
                                   store_xi=options.store_xi, n_fields=len(vox.plans)))

    store = VoxelStore.create_or_resume(path, spec, overwrite=overwrite, wait=wait)
    try:
        pending = store.pending()
        resumed = spec.n_frames - len(pending)
        totals = dict.fromkeys(PHASES + ("store_write",), 0.0)
        dask_info = None
        t_frames, compile_frames = time.perf_counter(), compile_seconds()
        if dask is not None:
            done, dask_info = _run_frames_dask(vox, store, frames, pending, dask=dask,
                                               loader=loader, totals=totals,
                                               progress=progress, resumed=resumed,
                                               started=started)
        elif slabs:
            done = run_frames_slabs(vox, store, frames, pending, plan=slabs, totals=totals,
                                    progress=progress, resumed=resumed)
        else:
            depth = batch_depth(frame_bytes(vox.grid, len(vox.plans), options.store_xi),
                                memory_limit)
            # output slots: the frames queued, the one being written, the one computed
            if vox.defer:
                vox.in_flight = depth + 2
            elif mode == "sequential":
                vox.in_flight = 2 if overlap else 1
            done = _run_frames(vox, store, frames, pending, mode=mode, totals=totals,
                               progress=progress, resumed=resumed, depth=depth,
                               overlap=overlap)
        wall = time.perf_counter() - t_frames
        if dask_info:      # the frames' time, not the wait for the cluster
            wall -= dask_info.get("waited_for_cluster_seconds",
                                  dask_info.get("cluster_start_seconds", 0.0))
        work = sum(v for k, v in totals.items() if k != "compile")
        hidden = max(0.0, work - (wall - (compile_seconds() - compile_frames)))
        if not store.pending():
            store.finalize()
        # the setup's compiles too (grid, tables), not only those inside the frames
        totals["compile"] = compile_seconds() - compile_start
    except MemoryError:
        _remove_new_store(store)
        raise IgavoxError(f"{path}: out of memory while voxelizing (estimated peak "
                          f"{format_bytes(est.peak)}, {limit_name} {format_bytes(avail)}"
                          " at the start); use a smaller -r, --mode sequential or fewer "
                          "--field; finished frames are kept") from None
    except BaseException:
        _remove_new_store(store)
        raise
    finally:
        store.close()
    return RunReport(store=os.fspath(path), frames_total=spec.n_frames, frames_written=done,
                     frames_resumed=resumed, seconds_per_phase=totals,
                     stats=store_totals(store), grid=vox.grid.to_dict(), how=store.how,
                     memory={**est.to_dict(), "available": avail, "limit": limit_name,
                             "slab_rows": slabs and [slabs.rows, slabs.compute],
                             "slab_overlap": bool(slabs and slabs.overlap)},
                     dask=dask_info, backend=vox.backend_name, wall_seconds=wall,
                     overlapped=(slabs.overlap and done > 0 if slabs
                                 else overlap and done > 1),
                     hidden_seconds=hidden)


def _run_frames_dask(vox, store, frames, pending, *, dask, loader, totals, progress,
                     resumed, started=None) -> tuple[int, dict | None]:
    """The ``pending`` frames on a Dask cluster; returns (frames written, cluster info)."""
    from .distributed import run_frames_dask
    if not pending:
        return 0, None             # nothing to do: no cluster is started
    done = 0
    t_start = time.perf_counter()

    def ready():   # the ETA counts from the cluster up, not its start
        nonlocal t_start
        t_start = time.perf_counter()

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(resumed + done, store.n_frames,
                     (time.perf_counter() - t_start) / max(done, 1))

    info = run_frames_dask(vox, store, frames, pending, dask=dask, loader=loader,
                           totals=totals, tick=tick, started=started,
                           on_ready=ready)
    return done, info


def _run_frames(vox, store, frames, pending, *, mode, totals, progress, resumed, depth,
                overlap=True) -> int:
    """Voxelize and write the ``pending`` stored frames; returns how many were written.

    With ``overlap`` (and two frames or more), a writer thread writes each frame
    while the next is computed (:class:`~igavox.voxelize.jobs.writer.FrameWriter`):
    sequential mode keeps two frames alive, batch mode ``depth + 2``.
    """
    from .writer import FrameWriter
    done = 0
    t_start = work_clock()   # the ETA counts frame time, not a first run's compile
    n_total = store.n_frames

    def write(i, fr):
        fr.ready()   # a GPU frame in flight: its copies to the host are done
        fr.stats["frame"] = frames[i]
        # the store times its own write (validation, cast, compression, chunks) and
        # books it in the frame record: the table and the store show the same figure
        args, kwargs = fr.store_arguments(store_flags=store.spec.store_flags)
        seconds = store.write_frame(i, *args, **kwargs)
        for k, v in fr.timings.items():
            totals[k] = totals.get(k, 0.0) + v
        totals["store_write"] += seconds

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(resumed + done, n_total, (work_clock() - t_start) / max(done, 1))

    if not overlap or len(pending) < 2:
        for i in pending:
            write(i, vox.frame(frames[i]))
            tick()
    else:
        slots = 2 if mode == "sequential" else depth + 2
        with FrameWriter(write, slots=slots, done=tick) as writer:
            for i in pending:
                writer.reserve()
                writer.submit(i, vox.frame(frames[i]))
    return done
