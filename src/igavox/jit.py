"""numba compilation as the user sees it: one cache, compile time booked apart, a notice.

* :func:`configure_cache` points numba's on-disk cache at one per-user folder
  keyed by igavox's version and the Python version (``NUMBA_CACHE_DIR`` wins
  when set), so the quick start, the test suite and later runs share one
  compile instead of one per install location.  ``igavox/__init__`` calls it
  before anything imports numba.
* :func:`compile_seconds` is the time spent so far in numba's compiler,
  measured through numba's ``numba:compile`` events (a load from the cache
  fires none); :func:`work_clock` is the wall clock less that time, so that phase
  timings and ETAs do not book a one-off compile as frame time.
* :func:`compile_notice` prints one line before a long compile (what, that it
  happens once per machine and Python, the rough time) and then a progress
  line every few seconds while numba compiles.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

__all__ = ["cache_dir", "configure_cache", "compile_seconds", "work_clock", "compile_notice", "HOT", "HOT_EXACT", "BODY", "CONTRACT", "TASK",
           "TASK_CONTRACT",
           "compiled_kernels", "COMPILE_ESTIMATE"]

#: What a cold compile takes on a 2-core machine (a heart voxelize ~100 s, igavox warmup ~3 min).
COMPILE_ESTIMATE = "one to three minutes"


def cache_dir() -> str:
    """The per-user numba cache folder of this igavox and Python version."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    from .version import __version__
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    py = f"py{sys.version_info[0]}{sys.version_info[1]}"
    return os.path.join(base, "igavox", f"numba-{__version__}-{py}")


def configure_cache() -> None:
    """Make numba cache igavox's kernels in :func:`cache_dir` (unless told otherwise)."""
    path = cache_dir()
    os.environ.setdefault("NUMBA_CACHE_DIR", path)
    numba = sys.modules.get("numba")
    if numba is not None and not numba.config.CACHE_DIR:  # numba read its config already
        numba.config.CACHE_DIR = path


class _Monitor:
    """Listens to numba's compile events: total seconds, kernels, the one in progress."""

    def __init__(self):
        self.lock = threading.Lock()
        self.total = 0.0            # seconds in top-level compiles (nested ones inside)
        self.kernels = 0            # top-level compiles finished
        self.started: float | None = None   # start of the top-level compile in progress
        self.name = ""
        self.depth = 0
        self.per_kernel: dict[str, float] = {}   # top-level kernel -> seconds
        self.installed = False

    def install(self) -> None:
        if self.installed:
            return
        from numba.core import event

        monitor = self

        class Listener(event.Listener):
            def on_start(self, ev):
                if threading.current_thread() is not threading.main_thread():
                    return
                with monitor.lock:
                    if monitor.depth == 0:
                        monitor.started = time.perf_counter()
                        monitor.name = _kernel_name(ev.data.get("dispatcher"))
                    monitor.depth += 1

            def on_end(self, ev):
                if threading.current_thread() is not threading.main_thread():
                    return
                with monitor.lock:
                    monitor.depth -= 1
                    if monitor.depth == 0 and monitor.started is not None:
                        spent = time.perf_counter() - monitor.started
                        monitor.total += spent
                        monitor.kernels += 1
                        monitor.per_kernel[monitor.name] = (
                            monitor.per_kernel.get(monitor.name, 0.0) + spent)
                        monitor.started = None

        event.register("numba:compile", Listener())
        self.installed = True

    def seconds(self) -> float:
        with self.lock:
            extra = 0.0 if self.started is None else time.perf_counter() - self.started
            return self.total + extra

    def running_for(self) -> tuple[float, str]:
        with self.lock:
            if self.started is None:
                return 0.0, ""
            return time.perf_counter() - self.started, self.name


def _kernel_name(dispatcher) -> str:
    fn = getattr(dispatcher, "py_func", None)
    if fn is None:
        return "?"
    return f"{fn.__module__.removeprefix('igavox.')}.{fn.__name__}"


_MONITOR = _Monitor()


def compile_seconds() -> float:
    """Seconds spent in numba's compiler in this process so far (cache loads fire no event)."""
    _MONITOR.install()
    return _MONITOR.seconds()


def compiled_kernels() -> dict[str, float]:
    """Seconds per top-level kernel compiled in this process (not those loaded from the cache)."""
    _MONITOR.install()
    with _MONITOR.lock:
        return dict(_MONITOR.per_kernel)


def work_clock() -> float:
    """``time.perf_counter()`` less the compile time so far: a clock for phase timings."""
    return time.perf_counter() - compile_seconds()


@contextlib.contextmanager
def compile_notice(stream=None, *, after: float = 1.5, every: float = 10.0,
                   what: str = "igavox's numba kernels"):
    """Tell the user when numba compiles for longer than ``after`` seconds.

    Prints one line when a compile has run ``after`` seconds (a cache load
    takes milliseconds, so warm runs print nothing), then a progress line
    every ``every`` seconds (``\\r``-updated on a terminal) with the compile
    time so far and the kernel being compiled.
    """
    _MONITOR.install()
    stream = sys.stderr if stream is None else stream
    tty = getattr(stream, "isatty", lambda: False)()
    stop = threading.Event()
    state = {"told": False, "last": 0.0, "start": _MONITOR.seconds()}

    def tick():
        while not stop.wait(0.5):
            running, name = _MONITOR.running_for()
            if running < after:
                continue
            spent = _MONITOR.seconds() - state["start"]
            if not state["told"]:
                state["told"] = True
                state["last"] = spent
                print(f"igavox: compiling {what} (once per machine and Python version, "
                      f"{COMPILE_ESTIMATE} on 2 cores; `igavox warmup` does it ahead); "
                      f"cached in {cache_dir()}", file=stream, flush=True)
            if tty:
                print(f"\rcompiling: {spent:5.0f} s  {name:<40.40}", end="", file=stream,
                      flush=True)
            elif spent - state["last"] >= every:
                state["last"] = spent
                print(f"compiling: {spent:.0f} s so far ({name})", file=stream, flush=True)

    thread = threading.Thread(target=tick, name="igavox-compile-notice", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        if state["told"] and tty:
            print("", file=stream, flush=True)


#: LLVM fused multiply-add contraction (no reassociation): the voxel kernels' fastmath.
CONTRACT = {"contract"}
#: njit options of the small helpers that the kernels call in their hot loops.  LLVM
#: inlines them (``forceinline``) where numba's IR inliner (``inline="always"``) used
#: to copy them into every caller: those copies, re-processed by the parfor passes,
#: made the voxel kernels take minutes to compile.  ``_nrt=False``: they allocate
#: nothing, so no reference counting of their array arguments (as plain calls that
#: cost more than the evaluation itself).  ``error_model="numpy"`` and the FMA
#: contraction: the semantics of the parfor bodies they run in (numba compiles those
#: with NumPy's division semantics, no zero check per division).
HOT = dict(cache=True, forceinline=True, _nrt=False, fastmath=CONTRACT, error_model="numpy")
#: :data:`HOT` without the FMA contraction, for kernels compiled without it.
HOT_EXACT = dict(cache=True, forceinline=True, _nrt=False, error_model="numpy")
#: njit options of the task kernels that :mod:`igavox.threads` runs over chunks of work
#: in place of parfors: nogil, and the semantics of a parfor body (NumPy's division
#: rules, no zero check per division).
TASK = dict(nogil=True, cache=True, error_model="numpy")
#: :data:`TASK` with the voxel kernels' FMA contraction.
TASK_CONTRACT = dict(TASK, fastmath=CONTRACT)
#: :data:`HOT` without ``forceinline``, for a large per-ray body that a CPU kernel calls
#: once per chunk of rays and the CUDA kernel once per thread: compiled once, called.
#: Inlined, LLVM optimized the whole body again inside the parfor (the inversion's
#: cold compile went from 34 s to 105 s).
BODY = dict(cache=True, _nrt=False, fastmath=CONTRACT, error_model="numpy")

