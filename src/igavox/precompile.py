"""A cold first run compiles its numba kernels in parallel worker processes.

numba compiles one kernel at a time in one thread, and a cold ``igavox
voxelize`` needs about 40 of them (about 100 s of compile on one core of a
2-core machine, half of it in the inversion kernel alone).  The kernels are
independent, so :func:`compile_parallel` hands the cold ones to one worker
process per core (``python -m igavox.precompile``), heaviest first, from a
shared queue; each worker compiles its kernels for the signatures recorded in
:data:`igavox.warmup.SIGNATURES_FILE` (the ones every run uses: the signature
test checks it) into numba's on-disk cache, and the run itself then loads them.

:func:`ensure_compiled` is what the command line calls before a command that
needs kernels: a stamp file in the cache folder (igavox's sources, numba and
Python) makes the warm path one ``stat`` per source file; without it the
kernels' cache indexes are probed, and only the cold ones are compiled.
Library code: nothing printed; progress goes to a callback.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import subprocess
import sys
import threading
import time
from typing import Callable, Iterable

__all__ = ["GROUPS", "planned", "cold", "compile_parallel", "ensure_compiled", "default_jobs"]

#: kernels a command needs, by module prefix
GROUPS = {
    "voxelize": ("igavox.spline.", "igavox.voxelize.", "igavox.derived.", "igavox.store."),
    "all": ("igavox.",),
}
#: kernels of those modules that ``voxelize`` runs only on request: ``--intersect newton``
#: (11 s of compile), ``igavox fields add`` (10 s) and ``info``'s checks, or only on rare
#: inputs: the fold check's subdivision of elements whose bounds are in doubt (15 s).
#: ``igavox warmup`` (the quick start's) compiles them; otherwise they compile on first
#: use (with the in-process notice), not on every cold voxelize
EXCLUDED = {"voxelize": ("igavox.voxelize.intersect.newton.", "igavox.voxelize.rays.fields.eval_at",
                         "igavox.spline._kernels.element_summary",
                         "igavox.spline._kernels.net_boxes",
                         "igavox.spline.folds._refine_one")}

#: cold-compile seconds of the heaviest kernels, compiled one after the other in one
#: process on a 2-core machine (nested helpers inside the first kernel that needs
#: them): started first, so that the longest one does not start last.  A name here
#: that is not a recorded kernel fails tests/test_precompile.py.
COSTS = {
    "igavox.voxelize.rays.invert.invert_rays": 35.5,
    "igavox.voxelize.intersect.tessellate._face_plan_task": 17.5,
    "igavox.render.kernels.render_tiles": 14.0,
    "igavox.voxelize.intersect.newton.newton_fill": 10.5,
    "igavox.spline.folds._refine_one": 15.0,
    "igavox.voxelize.rays.fields.eval_at": 9.2,
    "igavox.spline.folds._exact_task": 7.2,
    "igavox.voxelize.rays.fields._gauss_task": 5.8,
    "igavox.voxelize.intersect.order._order_task": 4.6,
    "igavox.voxelize.intersect.watertight._raster_fill_task": 4.4,
    "igavox.voxelize.intersect.tessellate._face_build_task": 3.8,
    "igavox.spline._kernels.element_summary": 3.7,
    "igavox.voxelize.rays.fields._point_task": 2.6,
    "igavox.voxelize.intersect.watertight.raster_count": 2.3,
    "igavox.spline.folds._screen_task": 2.2,
    "igavox.voxelize.rays.infill.infill": 1.9,
}


def planned(group: str = "voxelize", *, uint32: bool = False) -> list[tuple[str, str]]:
    """``(kernel, signature)`` pairs of a command group, heaviest first.

    ``uint32``: include the label kernels' uint32 twins (models of 65,535 patches
    or more; otherwise those compile on first use).
    """
    from .signature_list import LABEL_KERNELS as label_kernels, SIGNATURES_FILE
    with open(SIGNATURES_FILE) as fh:
        sigs = json.load(fh)
    prefixes, skip = GROUPS[group], EXCLUDED.get(group, ())
    out = [(name, s) for name, ss in sigs.items()
           if name.startswith(prefixes) and not name.startswith(skip) for s in ss
           if uint32 or name not in label_kernels or "uint32" not in s]
    return sorted(out, key=lambda item: -COSTS.get(item[0], 1.0))


def _parse(sig: str) -> tuple:
    """A signature string of :data:`~igavox.warmup.SIGNATURES_FILE` as numba types."""
    from numba import types
    names = {n: getattr(types, n) for n in ("Array", "float32", "float64", "int32",
                                            "int64", "uint8", "uint16", "uint32")}
    names["bool"] = types.boolean
    return eval(sig, {"__builtins__": {}, "True": True, "False": False}, names)  # noqa: S307


def _dispatcher(name: str):
    module, func = name.rsplit(".", 1)
    return getattr(importlib.import_module(module), func)


def _is_cached(disp, sig: tuple) -> bool:
    """Whether numba's cache holds a fresh entry of ``disp`` for ``sig`` (no load)."""
    cache = disp._cache
    key = cache._index_key(sig, disp.targetctx.codegen())
    return key in cache._cache_file._load_index()


def cold(items: Iterable[tuple[str, str]]) -> list[tuple[str, str]]:
    """The pairs of ``items`` that numba's cache does not hold (or cannot tell)."""
    out = []
    for name, sig in items:
        try:
            if _is_cached(_dispatcher(name), _parse(sig)):
                continue
        except Exception:  # noqa: BLE001 - a numba without these internals: compile it
            pass
        out.append((name, sig))
    return out


def default_jobs() -> int:
    """One worker per core this process may use, at most 4 (memory: ~0.5 GB each)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def compile_parallel(items: list[tuple[str, str]], *, jobs: int | None = None,
                     progress: Callable[[int, int, list[str]], None] | None = None,
                     tick: float = 1.0) -> dict:
    """Compile ``items`` in ``jobs`` worker processes into numba's cache.

    ``progress(done, total, running)`` is called when a kernel finishes and every
    ``tick`` seconds in between (``running``: the kernels being compiled now).
    Returns ``{"jobs", "wall_s", "kernels": {name: seconds}, "failed": {name: message}}``;
    a kernel that failed in a worker is simply compiled again where it is first used.
    """
    jobs = max(1, min(jobs or default_jobs(), len(items)))
    queue = list(items)
    lock = threading.Lock()
    done_s: dict[str, float] = {}
    failed: dict[str, str] = {}
    running: dict[int, str] = {}
    t0 = time.perf_counter()
    changed = threading.Event()

    def serve(w: int) -> None:
        env = dict(os.environ, NUMBA_NUM_THREADS="1")   # compiling needs no thread pool
        proc = subprocess.Popen([sys.executable, "-m", "igavox.precompile"], env=env,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, bufsize=1)
        try:
            while True:
                with lock:
                    if not queue:
                        break
                    name, sig = queue.pop(0)
                    running[w] = name
                proc.stdin.write(json.dumps([name, sig]) + "\n")
                proc.stdin.flush()
                line = proc.stdout.readline()
                with lock:
                    running.pop(w, None)
                    if not line:   # the worker died: leave the rest to the others
                        failed[name] = "worker exited"
                        break
                    status, seconds, message = json.loads(line)
                    if status == "ok":
                        done_s[name] = done_s.get(name, 0.0) + seconds
                    else:
                        failed[name] = message
                changed.set()
        finally:
            try:
                proc.stdin.close()
            except OSError:
                pass
            proc.wait()

    threads = [threading.Thread(target=serve, args=(w,), daemon=True) for w in range(jobs)]
    for th in threads:
        th.start()
    total = len(items)
    while any(th.is_alive() for th in threads):
        changed.wait(tick)
        changed.clear()
        if progress is not None:
            with lock:
                n, now = len(done_s) + len(failed), sorted(running.values())
            progress(n, total, now)
    for th in threads:
        th.join()
    return {"jobs": jobs, "wall_s": round(time.perf_counter() - t0, 3),
            "kernels": {k: round(v, 3) for k, v in done_s.items()}, "failed": failed}


def _stamp(root: str | None = None) -> str:
    """What numba's cache freshness depends on: igavox's sources (the files under
    ``root``, default the package), numba, Python."""
    return _package_stamp() if root is None else _tree_stamp(root)


@functools.cache
def _package_stamp() -> str:
    # once per process: a command asks twice (its kernels, a demo's cache key)
    return _tree_stamp(os.path.dirname(os.path.abspath(__file__)))


def _tree_stamp(root: str) -> str:
    import numba

    from .version import __version__
    h = hashlib.sha1(f"{__version__} {numba.__version__} {sys.version}".encode())
    for base, dirs, files in os.walk(root):
        dirs.sort()
        for f in sorted(files):
            if f.endswith(".py") or f.endswith(".json"):
                st = os.stat(os.path.join(base, f))
                h.update(f"{os.path.relpath(os.path.join(base, f), root)} {st.st_mtime_ns} "
                         f"{st.st_size}\n".encode())
    return h.hexdigest()[:16]


def ensure_compiled(group: str = "voxelize", *, jobs: int | None = None,
                    notice: Callable[[int, int], None] | None = None,
                    progress: Callable[[int, int, list[str]], None] | None = None
                    ) -> dict | None:
    """Compile the cold kernels of ``group`` in parallel before a command runs them.

    ``notice(n_cold, jobs)`` is called once before compiling.  Returns the report
    of :func:`compile_parallel`, or None when nothing was cold (or one core only:
    then the run compiles as it goes, under the in-process notice).
    """
    from .jit import cache_dir
    stamp = _stamp()
    marker = os.path.join(cache_dir(), f"igavox-{group}-{stamp}.ready")
    if os.path.exists(marker) or os.path.exists(
            os.path.join(cache_dir(), f"igavox-all-{stamp}.ready")):
        return None
    jobs = jobs or default_jobs()
    todo = cold(planned(group, uint32=group == "all"))   # warmup: the uint32 twins too
    report = None
    if todo and jobs > 1:
        if notice is not None:
            notice(len(todo), min(jobs, len(todo)))
        report = compile_parallel(todo, jobs=jobs, progress=progress)
        if report["failed"]:
            return report   # no marker: what failed compiles on first use, and next time
    elif todo:
        return None
    os.makedirs(os.path.dirname(marker), exist_ok=True)
    tmp = f"{marker}.{os.getpid()}.tmp"
    with open(tmp, "w") as fh:
        fh.write(json.dumps({"group": group, "time": time.time()}) + "\n")
    os.replace(tmp, marker)
    return report


def _worker() -> int:  # pragma: no cover - runs in the worker processes
    """Read ``[kernel, signature]`` lines; compile each; answer ``[status, s, message]``."""
    from . import jit
    jit.configure_cache()
    for line in sys.stdin:
        name, sig = json.loads(line)
        t0 = time.perf_counter()
        try:
            _dispatcher(name).compile(_parse(sig))
            answer = ["ok", time.perf_counter() - t0, ""]
        except Exception as exc:  # noqa: BLE001 - reported, compiled later in the run
            answer = ["error", time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"[:300]]
        sys.stdout.write(json.dumps(answer) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_worker())
