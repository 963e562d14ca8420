"""How ``run_voxelize`` uses a Dask cluster: options checked, a local cluster started
early, and whether its workers get the model itself or a loader."""

from __future__ import annotations

import os

import numpy as np

from ...errors import IgavoxError

__all__ = ["check_dask", "start_cluster_early", "may_have_work", "send_model_instead"]


#: a model in memory up to this size goes to a local cluster's workers as it is
_SENT_MODEL_BYTES = 512 << 20


def send_model_instead(dask, model) -> bool:
    """Whether a local cluster's workers get this process's model rather than each
    loading it again: the heart demo takes a worker 1-1.6 s to build and 0.3-0.5 s to
    receive (125 MB over loopback), and the workers of one machine read it while this
    process could only wait.  Not for a model read frame by frame from its files, nor
    for one so large that a copy per worker costs more than loading it."""
    from .distributed import parse_dask_address
    if parse_dask_address(dask)[0] != "local" or not isinstance(model.frames, np.ndarray):
        return False
    values = [f.values for f in model.fields.values()]
    if not all(isinstance(v, np.ndarray) for v in values):
        return False
    return model.frames.nbytes + sum(v.nbytes for v in values) <= _SENT_MODEL_BYTES


def check_dask(dask, mode: str, backend: str) -> None:
    """Refuse a bad ``dask`` address, and options that do not apply to it, before any work."""
    if dask is None:
        return
    from .distributed import parse_dask_address
    parse_dask_address(dask)
    if mode == "batch":
        raise IgavoxError("--mode batch does not apply to --dask (each worker writes "
                          "one frame at a time; use more workers)")
    if backend != "cpu":
        raise IgavoxError("--backend cuda|auto does not apply to --dask (the workers "
                          "run the CPU kernels)")


def start_cluster_early(dask, path, *, mode: str = "sequential", backend: str = "cpu",
                        wait: bool = False):
    """The local cluster of ``dask`` (``"local:N"``) started now, before the model is
    loaded, for :func:`run_voxelize`'s ``cluster``; None for other clusters, or when
    the store at ``path`` has nothing left to write.

    Its processes start and load the kernels while this process reads the model
    (the heart demo: 1.2-1.6 s, which the cluster's start otherwise followed).
    """
    from .distributed import ClusterStart, parse_dask_address
    check_dask(dask, mode, backend)
    if dask is None or parse_dask_address(dask)[0] != "local":
        return None
    if not may_have_work(path, None, wait):
        return None
    return ClusterStart(dask)


def may_have_work(path, frames, wait: bool) -> bool:
    """Whether a run into ``path`` may have frames to write: not when a store there is
    complete with as many frames (``frames`` None: with any number), or held by another
    writer (refused at once unless ``wait``).  A quick look, before a cluster is
    started for nothing."""
    from ...store import VoxelStore
    from ...store import fsio
    from ...store.lock import StoreLockedError
    from ...store.remote_lock import lock_for
    if fsio.is_url(path) or not os.path.isdir(path):
        return True       # (a URL: the lock would be written; the run itself says)
    try:
        if not wait:
            try:
                lock_for(path).acquire().release()
            except StoreLockedError:
                return False
        store = VoxelStore.open(path)
        try:
            return not (store.complete
                        and (frames is None or store.n_frames == len(frames)))
        finally:
            store.close()
    except Exception:  # noqa: BLE001 - anything odd: the run itself says what
        return True
