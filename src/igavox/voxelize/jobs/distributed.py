"""Frames over a Dask cluster (``igavox voxelize --dask ADDRESS|local:N``).

The driver (the process that runs :func:`~igavox.voxelize.jobs.run.run_voxelize`)
holds the store's writer lock for the whole run.  Each frame is one Dask task:
the worker voxelizes it, writes its chunks straight into the store
(``VoxelStore.write_frame_chunks``: no lock, no metadata) and returns the
frame record; the driver commits records as tasks finish
(``VoxelStore.commit_frames``), so only one process ever writes the frame
list and there is no race.  A worker that dies loses only records the driver
has not committed: Dask runs those tasks again elsewhere, and the frames are
rewritten from scratch.  A run interrupted altogether leaves the uncommitted
frames "not done"; the same command resumes them.

The per-topology setup (Bézier extraction operators, element and face
tables, field tables) is built once per worker process and kept in a cache
keyed by the run (input checksum, options, grid), not once per frame.  The
driver sends the grid and the patch orientations, so every worker voxelizes
exactly as a single process would: the stores are bit-identical.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import pickle
import signal
import socket
import sys
import threading
import time
from typing import Any, Callable

import numpy as np

from ...errors import IgavoxError

__all__ = ["local_cluster", "parse_dask_address", "run_frames_dask", "worker_cache_info",
           "ClusterStart"]

# worker side: run key -> {"vox", "lock", "setup_seconds", "frames"}; one run kept
_CACHE: dict[str, dict[str, Any]] = {}
_CACHE_LOCK = threading.Lock()
# worker side: the model a warm-up loaded before the run's setup arrived: (token, model)
_PRELOADED: list = []


def parse_dask_address(spec) -> tuple[str, Any]:
    """``"local:N"`` -> ``("local", N)``; an address -> ``("address", text)``; a Client.

    Raises
    ------
    IgavoxError
        ``local:`` without a positive worker count, or an empty address.
    """
    if not isinstance(spec, str):
        return "client", spec
    text = spec.strip()
    if text.startswith("local"):
        n = text.partition(":")[2]
        if not n.isdigit() or int(n) < 1:
            raise IgavoxError(f"--dask {spec!r}: expected local:N with N >= 1 worker "
                              "processes, e.g. local:4")
        return "local", int(n)
    if not text:
        raise IgavoxError("--dask: expected a scheduler address (tcp://host:8786) or local:N")
    return "address", text


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise IgavoxError("--dask needs Dask's distributed scheduler: pip install "
                          "'igavox[dask]'") from None
    return distributed


def local_cluster(n_workers: int):
    """The ``--dask local:N`` cluster: N worker processes of one thread each on 127.0.0.1.

    Dask's nanny starts each worker with one BLAS and OpenMP thread
    (``OMP_NUM_THREADS=1`` ...); igavox's results do not depend on that (see
    docs/reliability.md), and the tests run their workers through this function
    so that they see the settings of a real run.
    """
    distributed = _import_distributed()
    with _sigint_blocked():
        # the scheduler serves its health routes over HTTP even without a dashboard, by
        # default on port 8787: a second run on the machine then warned "Port 8787 is
        # already in use"; any free port on loopback instead
        cluster = distributed.LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            # workers log nothing but the critical: a run cut short (a bad model found
            # while they start, Ctrl-C) breaks their connections, which they would log
            # as errors; the failures of a run itself reach the driver as its errors
            dashboard_address=None, silence_logs=logging.CRITICAL,
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
    return cluster


class _NotedInterrupt:
    """While a Dask run lasts, a Ctrl-C is noted as well as raised.

    Python drops an exception raised in a gc callback or a finalizer ("Exception
    ignored in ..."), and the scheduler, in this process, times every garbage
    collection from a gc callback: a Ctrl-C landing there would be lost and the run
    go on.  :meth:`check` raises it again from the driver's waits (and the dropped
    one is not printed).
    """

    def __init__(self):
        self.noted = threading.Event()
        self._previous = None
        self._hook = sys.unraisablehook

        def unraisable(info):
            if not isinstance(info.exc_value, KeyboardInterrupt):
                self._hook(info)
        sys.unraisablehook = unraisable
        if threading.current_thread() is threading.main_thread():
            prev = signal.getsignal(signal.SIGINT)
            if callable(prev):
                def handler(signum, frame):
                    self.noted.set()
                    prev(signum, frame)
                self._previous = prev
                signal.signal(signal.SIGINT, handler)

    def check(self) -> None:
        if self.noted.is_set():
            self.noted.clear()
            raise KeyboardInterrupt

    def restore(self) -> None:
        sys.unraisablehook = self._hook
        if self._previous is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


@contextlib.contextmanager
def _sigint_blocked():
    """SIGINT blocked in this thread while a local cluster starts.

    The threads the cluster creates now and the worker processes they spawn inherit
    the mask (exec keeps it), so a Ctrl-C at the terminal, which the terminal sends
    to the whole process group, reaches this process only: the driver stops the run
    and shuts its workers down, instead of every worker dying mid-import with its own
    traceback and the nanny reporting a failed start.  A Ctrl-C meanwhile waits,
    pending, until the mask is restored (on the main thread).
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    # multiprocessing's resource tracker, started by the first process a thread spawns,
    # blocks and then *unblocks* SIGINT in that thread: started beforehand, it leaves
    # the mask alone
    # (its warning of the nannies' semaphores "leaked" by a stopped run, which ends by
    # os._exit, is no news to the user)
    from multiprocessing import resource_tracker
    given = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = ",".join(
        w for w in (given, "ignore:resource_tracker:UserWarning") if w)
    try:
        resource_tracker.ensure_running()
    finally:
        if given is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = given
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def _client(spec):
    """A distributed Client for ``spec`` (closed afterwards unless it was given)."""
    distributed = _import_distributed()
    kind, value = parse_dask_address(spec)
    if kind == "client":
        yield value, {"address": value.scheduler.address, "cluster": "given"}
        return
    if kind == "local":
        try:
            cluster = local_cluster(value)
        except Exception as exc:  # noqa: BLE001 - any start failure is one user-facing line
            raise IgavoxError(f"--dask local:{value}: cannot start a local cluster "
                              f"({type(exc).__name__}: {exc})") from None
        # not `with Client(...)`: the client may be closed from another thread than the
        # one that opened it (ClusterStart), and as a context manager it is the default
        # client of its thread's context only
        try:
            client = distributed.Client(cluster, set_as_default=False)
            try:
                yield client, {"address": cluster.scheduler_address,
                               "cluster": f"local:{value}"}
            finally:
                client.close()
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(value, timeout="20s", set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError ...
        raise IgavoxError(f"--dask {value}: cannot connect to the Dask scheduler "
                          f"({type(exc).__name__}: {exc})") from None
    try:
        yield client, {"address": value, "cluster": "scheduler"}
    finally:
        client.close()


def _loader_token(loader) -> str | None:
    if loader is None:
        return None
    try:
        return hashlib.sha256(pickle.dumps(loader)).hexdigest()[:24]
    except Exception:  # noqa: BLE001 - an unpicklable loader cannot reach a worker anyway
        return None


def _warm_worker(loader, token) -> float:
    """Worker: load the voxelizer's kernels from numba's cache and the model, before the
    run's setup arrives (while the driver prepares it); returns the seconds spent."""
    t0 = time.perf_counter()
    from ...precompile import _dispatcher, _parse, planned
    for name, sig in planned("voxelize"):
        with contextlib.suppress(Exception):       # a kernel not loaded now loads later
            _dispatcher(name).compile(_parse(sig))
    if loader is not None and token is not None:
        with _CACHE_LOCK:
            if not (_PRELOADED and _PRELOADED[0] == token):
                model = loader()
                _PRELOADED[:] = [token, model]
    return time.perf_counter() - t0


class ClusterStart:
    """Start the cluster of ``--dask`` in a thread while the driver prepares the run.

    The cluster's processes start, and each worker loads igavox's kernels and (with
    a ``loader``) the model, while the driver builds its grid and tables: the first
    frames start on warm workers.  :meth:`get` waits for it; :meth:`close` shuts
    a local cluster down (also one still starting).
    """

    def __init__(self, spec, *, loader=None):
        # imported here, on the caller's thread: a Ctrl-C in the middle of an import on
        # two threads at once can leave a module lock held and hang both
        _import_distributed()
        self.interrupt = _NotedInterrupt()
        self.spec = spec
        self.loader = loader
        self._stack = contextlib.ExitStack()
        self._result = None
        self._error: BaseException | None = None
        self.seconds = {"cluster_start_seconds": 0.0, "warm_seconds": 0.0}
        self._thread = threading.Thread(target=self._start, name="igavox-dask-start",
                                        daemon=True)
        self._thread.start()

    def _start(self) -> None:
        try:
            t0 = time.perf_counter()
            client, where = self._stack.enter_context(_client(self.spec))
            t1 = time.perf_counter()
            self.seconds["cluster_start_seconds"] = t1 - t0
            warm = client.run(_warm_worker, self.loader, _loader_token(self.loader))
            self.seconds["warm_seconds"] = time.perf_counter() - t1
            self.seconds["worker_warm_seconds"] = dict(warm)
            self._result = (client, where)
        except BaseException as exc:  # noqa: BLE001 - raised again by get()
            self._error = exc

    def _join(self) -> None:
        while self._thread.is_alive():       # short waits: Ctrl-C reaches the caller
            self._thread.join(timeout=0.1)
            self.interrupt.check()

    def get(self):
        """``(client, where)`` once the cluster is up and warm; raises what failed."""
        self._join()
        if self._error is not None:
            raise self._error
        return self._result

    def close(self, *, stopped: bool = False) -> None:
        """Shut the cluster down.  ``stopped`` (Ctrl-C, an error): wait at most a few
        seconds for a start still under way; a local cluster's processes end with this
        one anyway."""
        self.interrupt.restore()
        if stopped:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                return
            # a stopped run: the workers and the scheduler log every connection the
            # shutdown breaks (heartbeats, broadcasts) as errors; the user asked for it
            logging.disable(logging.ERROR)
            if self._result is not None:
                with contextlib.suppress(Exception):
                    self._result[0].run(_quiet_worker, wait=True)
        else:
            self._join()
        self._stack.close()


def _quiet_worker() -> None:
    """Worker: no log lines from here on (a run shutting down on Ctrl-C)."""
    logging.disable(logging.ERROR)


def _run_key(checksum: str, options: dict, grid, frames) -> str:
    h = hashlib.sha256()
    h.update(checksum.encode())
    h.update(json.dumps(options, sort_keys=True, default=repr).encode())
    h.update(pickle.dumps(grid))
    h.update(np.asarray(frames, np.int64).tobytes())
    return h.hexdigest()[:24]


def _worker_state(setup: dict, model_ref):
    """The cached per-topology voxelizer of this run on this worker (built on first use)."""
    from ..voxelizer import Voxelizer
    from ..options import VoxelizeOptions
    from ...model import model_checksum
    key = setup["key"]
    with _CACHE_LOCK:
        entry = _CACHE.get(key)
        if entry is not None:
            return entry, False
        t0 = time.perf_counter()
        if setup.get("numba_threads"):
            import numba
            numba.set_num_threads(min(int(setup["numba_threads"]), numba.config.NUMBA_NUM_THREADS))
        model = model_ref
        if model is None:
            token = _loader_token(setup["loader"])
            pre = _PRELOADED[:] if _PRELOADED else [None, None]
            _PRELOADED.clear()
            model = pre[1] if token is not None and pre[0] == token else setup["loader"]()
        got = model_checksum(model)
        if got != setup["checksum"]:
            # another machine may see other files at the same path
            raise IgavoxError(f"{model.source}: on worker {socket.gethostname()} the input has "
                              f"checksum {got}, the driver's has {setup['checksum']} (not the "
                              "same files on every machine?)")
        # as in one process: the handedness of the patches from the run's first frame
        vox = Voxelizer(model, VoxelizeOptions.from_dict(setup["options"]), grid=setup["grid"],
                        reuse_outputs=True, orientation=setup["orientation"])
        entry = {"vox": vox, "lock": threading.Lock(), "frames": 0,
                 "setup_seconds": time.perf_counter() - t0}
        _CACHE.clear()          # one run's topology per worker: memory stays bounded
        _CACHE[key] = entry
        return entry, True


def _frame_task(setup: dict, model_ref, i: int, t: int) -> dict:
    """Worker: voxelize model frame ``t`` into stored frame ``i``; returns its record."""
    from ...store import VoxelStore
    entry, new = _worker_state(setup, model_ref)
    out = {"i": i, "worker": f"{socket.gethostname()}:{os.getpid()}",
           "setup_seconds": entry["setup_seconds"] if new else 0.0}
    if setup.get("storage_options"):     # a worker of another machine: the driver's options
        from ...store.fsio import OPTIONS_ENV
        os.environ[OPTIONS_ENV] = json.dumps(setup["storage_options"])
    store = VoxelStore.open(setup["path"], mode="chunks")
    if store.spec.to_dict() != setup["spec"]:
        # a task left running by an interrupted run must not write into the store
        # that a later run (other settings, --overwrite) put at the same path
        raise IgavoxError(f"{setup['path']}: frame {i}: the store now has other settings "
                          "than the run this task belongs to; not written")
    if store.done_frames()[i]:
        # a rerun of a task whose record the driver already committed
        out["record"] = None
        return out
    with entry["lock"]:       # the voxelizer's buffers serve one frame at a time
        fr = entry["vox"].frame(t)
        fr.stats["frame"] = t
        args, kwargs = fr.store_arguments(store_flags=store.spec.store_flags)
        out["record"] = store.write_frame_chunks(i, *args, **kwargs)
        entry["frames"] += 1
    return out


def worker_cache_info() -> dict[str, int]:
    """Worker side: run key -> frames voxelized with that cached setup (for tests)."""
    with _CACHE_LOCK:
        return {k: v["frames"] for k, v in _CACHE.items()}


def run_frames_dask(vox, store, frames: list[int], pending: list[int], *, dask,
                    loader: Callable[[], Any] | None, totals: dict,
                    tick: Callable[[], None], started: ClusterStart | None = None,
                    on_ready: Callable[[], None] | None = None) -> dict:
    """Driver: voxelize the ``pending`` stored frames on a Dask cluster into ``store``.

    Parameters
    ----------
    vox : Voxelizer
        The driver's (grid, options, model); it voxelizes nothing itself.
    store : VoxelStore
        Open for writing (the driver holds the lock).
    frames, pending : list of int
        Model frame of each stored frame; stored frames to write.
    dask : str or distributed.Client
        ``"local:N"``, a scheduler address, or a connected Client.
    loader : callable, optional
        Picklable; rebuilds the model on a worker (e.g. reads its files there).
        Default: the model is pickled and sent to every worker.
    totals : dict
        Seconds per phase, incremented from each committed record.
    tick : callable
        Called after each committed frame.
    started : ClusterStart, optional
        The cluster of ``dask``, started (and warmed) beforehand; closed by the caller.
    on_ready : callable, optional
        Called once the cluster is up (the frames' clock starts there).

    Returns
    -------
    dict
        ``address``, ``cluster``, ``workers`` (worker -> frames),
        ``setup_seconds`` (worker -> seconds of its one-time setup),
        ``model`` (``"loader"`` or ``"scattered"``).
    """
    distributed = _import_distributed()
    model = vox.model
    first = frames[pending[0]]
    bez = vox.mesh.extract(model.check_frame(first))
    from ...store.fsio import is_url, storage_options
    remote = is_url(store.path)
    setup = {"path": store.path if remote else os.path.abspath(store.path),
             # --storage-option (endpoint, ...): workers elsewhere lack the driver's env
             "storage_options": storage_options() if remote else {},
             "spec": store.spec.to_dict(),
             "checksum": store.spec.input_checksum,
             "options": vox.options.to_dict(), "grid": vox.grid, "loader": loader,
             "orientation": vox.orientation(bez.faces).tolist(),
             "key": _run_key(store.spec.input_checksum, vox.options.to_dict(), vox.grid,
                             frames)}
    kind, n_local = parse_dask_address(dask)
    if kind == "local":
        # N processes share this machine's cores: numba's threads split between them
        setup["numba_threads"] = max(1, (os.cpu_count() or 1) // n_local)
    info: dict[str, Any] = {"workers": {}, "setup_seconds": {},
                            "model": "loader" if loader is not None else "scattered"}
    t0 = time.perf_counter()
    commit_s = 0.0
    with contextlib.ExitStack() as stack:
        if started is not None:
            client, where = started.get()
            started.interrupt.check()
            info.update(started.seconds, waited_for_cluster_seconds=time.perf_counter() - t0)
            if on_ready is not None:
                on_ready()
        else:
            client, where = stack.enter_context(_client(dask))
            info["cluster_start_seconds"] = time.perf_counter() - t0
            if on_ready is not None:
                on_ready()
        info.update(where)
        model_ref = None
        if loader is None:
            model_ref = client.scatter(model, broadcast=True, hash=False)
        token = f"{setup['key'][:12]}-{os.getpid()}-{time.time_ns()}"
        futs = {client.submit(_frame_task, setup, model_ref, i, frames[i], pure=False,
                              key=f"igavox-frame-{i}-{token}"): i for i in pending}
        try:
            for batch in distributed.as_completed(list(futs), loop=client.loop).batches():
                if started is not None:
                    started.interrupt.check()
                records = {}
                for f in batch:
                    i = futs.pop(f)
                    try:
                        out = f.result()
                    except distributed.KilledWorker:
                        raise IgavoxError(
                            f"{store.path}: frame {i}: the workers running it died repeatedly "
                            "(Dask's distributed.scheduler.allowed-failures); the frames "
                            "committed so far are kept, run the same command to resume"
                        ) from None
                    f.release()    # a finished task is not recomputed if its worker dies
                    info["workers"][out["worker"]] = info["workers"].get(out["worker"], 0) + 1
                    if out["setup_seconds"]:
                        info["setup_seconds"][out["worker"]] = out["setup_seconds"]
                    if out["record"] is not None:
                        records[i] = out["record"]
                c0 = time.perf_counter()
                store.commit_frames(records)
                commit_s += time.perf_counter() - c0
                info.setdefault("first_frame_seconds", time.perf_counter() - t0)
                for rec in records.values():
                    for k, v in rec["timings"].items():
                        totals[k] = totals.get(k, 0.0) + v
                    tick()
        finally:
            if futs:
                client.cancel(list(futs))
            if model_ref is not None:
                model_ref.release()
            info["commit_seconds"] = commit_s
    return info
