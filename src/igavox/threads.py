"""Work split over threads for nogil numba kernels (the renderer, the inversion), no ``prange``.

The kernels release the GIL, so plain Python threads run them in parallel;
numba's ``parallel=True`` would do the same but costs compile time per kernel
(the parfor machinery: seconds for the render kernels, half a minute for the
inversion, whose gufunc links and optimizes its whole per-ray body again).  Threads take chunks of work one at
a time from a shared queue, which keeps them balanced when chunks cost
different amounts (image tiles over the model or over the background).
The thread count is numba's (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``).
"""

from __future__ import annotations

import signal
import threading
from concurrent.futures import ThreadPoolExecutor, wait

__all__ = ["run_chunks", "n_threads"]

_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_lock = threading.Lock()


def n_threads() -> int:
    from numba import get_num_threads
    return max(1, int(get_num_threads()))


def _executor(n: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    with _lock:
        if _pool is None or _pool_size != n:
            if _pool is not None:
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="igavox")
            _pool_size = n
        return _pool


def run_chunks(fn, n_items: int, chunk: int) -> None:
    """:func:`_run_chunks` with Ctrl-C held until every chunk is done, as it was while
    the main thread ran a parfor: the threads write into the caller's arrays, which an
    unwinding caller would free under them."""
    if threading.current_thread() is not threading.main_thread():
        return _run_chunks(fn, n_items, chunk)
    held = []
    try:
        previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    except ValueError:   # not the main interpreter
        return _run_chunks(fn, n_items, chunk)
    try:
        _run_chunks(fn, n_items, chunk)
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        if callable(previous):
            previous(signal.SIGINT, None)
        raise KeyboardInterrupt


def _run_chunks(fn, n_items: int, chunk: int) -> None:
    """Call ``fn(start, stop)`` over ``range(n_items)`` in chunks of ``chunk``, all threads.

    Parameters
    ----------
    fn : callable
        ``fn(start, stop)``, a nogil kernel call; it writes its results itself.
    n_items, chunk : int
    """
    starts = iter(range(0, n_items, max(1, chunk)))
    step = max(1, chunk)
    stop = threading.Event()

    def work():
        try:
            for s in starts:      # next() of a shared range iterator is atomic under the GIL
                if stop.is_set():
                    return
                fn(s, min(s + step, n_items))
        except BaseException:
            stop.set()            # the other threads take no more chunks
            raise

    n = min(n_threads(), -(-n_items // step))
    if n <= 1:
        work()
        return
    futures = [_executor(n_threads()).submit(work) for _ in range(n)]
    try:
        for f in futures:
            f.result()
    except BaseException:
        # Ctrl-C (or an error in one thread) while others still run a kernel that writes
        # into the caller's arrays: hand out no more chunks and let the running ones end
        # before the caller unwinds and frees those arrays (else: a segfault at exit)
        stop.set()
        while True:
            try:
                wait(futures)
                break
            except KeyboardInterrupt:
                continue
        raise


def chunk_tasks(task, n_items: int, chunk: int, *args) -> None:
    """Run the nogil kernel ``task(c0, c1, *args)`` over the chunks of ``range(n_items)``.

    ``task`` handles chunks ``c0 .. c1 - 1`` of ``chunk`` items each (its scratch
    allocated once per call); the threads take a few calls each, so that a call's
    argument unboxing costs nothing and the threads stay balanced.
    """
    n_chunks = -(-int(n_items) // chunk)
    if n_chunks:
        run_chunks(lambda c0, c1: task(c0, c1, *args), n_chunks,
                   max(1, n_chunks // (8 * n_threads())))
