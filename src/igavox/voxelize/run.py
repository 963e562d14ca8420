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

import hashlib
import json
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import IgavoxError
from .pipeline import PHASES, Voxelizer, VoxelizeOptions

__all__ = ["parse_frames", "model_checksum", "run_voxelize", "RunReport"]


def parse_frames(spec: str | None, n_frames: int) -> list[int]:
    """``"start:stop:step"`` (Python slice syntax, any part optional) to frame numbers."""
    if spec is None or spec == "":
        return list(range(n_frames))
    parts = spec.split(":")
    try:
        if len(parts) == 1:
            i = int(parts[0])
            frames = [i if i >= 0 else n_frames + i]
        elif len(parts) <= 3:
            vals = [int(p) if p.strip() else None for p in parts]
            frames = list(range(n_frames))[slice(*vals)]
        else:
            raise ValueError
    except ValueError:
        raise IgavoxError(f"--frames {spec!r}: expected start:stop:step") from None
    if not frames or min(frames) < 0 or max(frames) >= n_frames:
        raise IgavoxError(f"--frames {spec!r} selects no frame of the model's "
                          f"{n_frames} (0..{n_frames - 1})")
    return frames


def model_checksum(model) -> str:
    """SHA-256 of the input: its files when the reader names them, a demo's recipe, else
    its arrays (every frame)."""
    h = hashlib.sha256()
    meta = model.metadata
    if str(model.source).startswith("demo:") and "demo" in meta:
        # a built-in demo is a deterministic function of its recipe and the code: hash
        # those (computing every frame of the aorta just to hash it takes 2 s)
        from .. import __version__
        recipe = {"demo": meta["demo"], "options": meta.get("options", {}),
                  "igavox": __version__}
        h.update(json.dumps(recipe, sort_keys=True, default=repr).encode())
        return "sha256:" + h.hexdigest()
    files = meta.get("files")
    if files:
        for f in files:
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
        return "sha256:" + h.hexdigest()
    for p in model.patches:
        h.update(np.asarray(p.degrees, np.int64).tobytes())
        for k in p.knots:
            h.update(np.asarray(k, np.float64).tobytes())
        if p.weights is not None:
            h.update(np.asarray(p.weights, np.float64).tobytes())
    h.update(np.asarray(model.times, np.float64).tobytes())
    # every frame: a resumed run must not mix frames of two different inputs
    for t in range(model.n_frames):
        h.update(np.ascontiguousarray(model.control_points(t)).data)
    for name, f in sorted(model.fields.items()):
        h.update(name.encode())
        for t in range(model.n_frames):
            h.update(np.ascontiguousarray(f.frame(t)).data)
    return "sha256:" + h.hexdigest()


@dataclass(kw_only=True)
class RunReport:
    """What a run did: frames written now and before, totals per phase, stats."""

    store: str
    frames_total: int
    frames_written: int
    frames_resumed: int
    seconds_per_phase: dict
    stats: dict
    grid: dict


def run_voxelize(model, path: str, *, options: VoxelizeOptions, frames: list[int],
                 mode: str = "sequential", memory_limit: float = 2.0e9,
                 dtype: str = "float32", overwrite: bool = False,
                 progress: Callable[[int, int, float], None] | None = None) -> RunReport:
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
        Replace an existing store with different settings.
    progress : callable, optional
        ``progress(done, total, seconds_per_frame)`` after each frame.

    Returns
    -------
    RunReport
    """
    from .. import __version__
    from ..store import FieldSpec, StoreSpec, VoxelStore, labels_dtype_for
    if mode not in ("sequential", "batch"):
        raise IgavoxError(f"--mode must be sequential or batch, not {mode!r}")
    # the grid covers every frame of the model, not only the selected ones, so that
    # stores of different frame ranges of one animation line up voxel for voxel
    vox = Voxelizer(model, options, reuse_outputs=(mode == "sequential"))
    spec = StoreSpec(
        grid=vox.grid, frame_indices=tuple(frames),
        times=tuple(float(model.times[t]) for t in frames),
        fields=tuple(FieldSpec(name=p.name, units=p.units, dtype=dtype,
                               source_field=p.source, quantity=p.quantity)
                     for p in vox.plans),
        labels_dtype=labels_dtype_for(model.n_patches), store_xi=options.store_xi,
        parameters={**options.to_dict(), "dtype": dtype, "grid": vox.grid.to_dict()},
        input_checksum=model_checksum(model), igavox_version=__version__,
        length_unit=str(model.metadata.get("length_unit", "")),
        time_unit=str(model.metadata.get("time_unit", "")))
    store = VoxelStore.create_or_resume(path, spec, overwrite=overwrite)
    pending = store.pending()
    resumed = spec.n_frames - len(pending)
    totals = dict.fromkeys(PHASES + ("store_write",), 0.0)
    stats_total = {"parity_defects": 0, "overlap_voxels": 0, "inversion_failures": 0,
                   "extended_voxels": 0, "inside_voxels": 0}
    folded: dict[int, list[int]] = {}
    overlaps: dict[tuple[int, int], list] = {}  # (p, q) -> [voxels, frames]

    def account(fr, write_s):
        for k, v in fr.timings.items():
            totals[k] += v
        totals["store_write"] += write_s
        for k in stats_total:
            stats_total[k] += int(fr.stats.get(k, 0))
        if fr.stats.get("folded_patches"):
            folded[fr.stats["frame"]] = fr.stats["folded_patches"]
        for p, q, n in fr.stats.get("overlapping_patches", ()):
            entry = overlaps.setdefault((p, q), [0, []])
            entry[0] += n
            entry[1].append(fr.stats["frame"])

    done = 0
    t_start = time.perf_counter()

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(resumed + done, spec.n_frames,
                     (time.perf_counter() - t_start) / max(done, 1))

    def write(i, fr):
        fr.stats["frame"] = frames[i]
        t0 = time.perf_counter()
        fr.timings["store_write"] = 0.0
        store.write_frame(i, fr.labels, fr.fields, xi=fr.xi,
                          flags=fr.flags if fr.xi is not None else None, timings=fr.timings,
                          stats={k: v for k, v in fr.stats.items() if k != "intersect"})
        return time.perf_counter() - t0

    if mode == "sequential" or len(pending) < 2:
        for i in pending:
            fr = vox.frame(frames[i])
            account(fr, write(i, fr))
            tick()
    else:
        Z, Y, X = vox.grid.array_shape
        per_frame = Z * Y * X * (2 + 4 * max(len(vox.plans), 1) + (12 if options.store_xi else 0))
        depth = int(max(1, min(8, memory_limit // max(per_frame, 1) - 1)))
        q: queue.Queue = queue.Queue(maxsize=depth)
        failure: list[BaseException] = []

        def writer():
            while True:
                item = q.get()
                if item is None:
                    return
                i, fr = item
                try:
                    if not failure:
                        account(fr, write(i, fr))
                        tick()
                except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread
                    failure.append(exc)

        th = threading.Thread(target=writer, name="igavox-store-writer", daemon=True)
        th.start()
        try:
            for i in pending:
                if failure:
                    break
                q.put((i, vox.frame(frames[i])))
        finally:
            q.put(None)
            th.join()
        if failure:
            raise failure[0]
    if not store.pending():
        store.finalize()
    stats_total["folded_frames"] = folded
    stats_total["overlapping_patches"] = [
        {"patches": [p, q], "voxels": n, "frames": sorted(f)}
        for (p, q), (n, f) in sorted(overlaps.items(), key=lambda kv: -kv[1][0])]
    return RunReport(store=os.fspath(path), frames_total=spec.n_frames, frames_written=done,
                     frames_resumed=resumed, seconds_per_phase=totals, stats=stats_total,
                     grid=vox.grid.to_dict())
