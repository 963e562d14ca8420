"""What a benchmark ran on, and a fixed calibration kernel timed in the same run.

Figures from two machines (or from one machine, quiet and busy) compare as
ratios to :func:`calibrate`'s times: a fixed numba kernel (dense floating
point on every thread, and a memory-bound sweep) that does not change with
igavox's code.
"""

from __future__ import annotations

import os
import platform
import time


def machine_info() -> dict:
    """CPU model and flags that matter to the kernels, cores, load, numba and threading."""
    import numba
    import numpy as np
    info = {"cpu": platform.processor() or "", "cores": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "numba_threads": numba.config.NUMBA_NUM_THREADS}
    try:
        with open("/proc/cpuinfo") as fh:
            text = fh.read()
        for line in text.splitlines():
            if line.startswith("model name") and not info["cpu"].strip(" x86_64"):
                info["cpu"] = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                info["cpu_flags"] = sorted(flags & {"sse4_2", "avx", "avx2", "fma", "avx512f"})
                break
    except OSError:
        pass
    try:
        import llvmlite.binding as ll
        info["llvm_cpu"] = ll.get_host_cpu_name()
    except Exception:  # pragma: no cover
        pass
    try:
        info["load_average_1min"] = os.getloadavg()[0]
    except OSError:  # pragma: no cover
        pass
    info["threading_layer"] = _threading_layer()
    return info


def _threading_layer() -> str:
    import numba
    from numba import njit, prange

    @njit(parallel=True)
    def touch(n):
        s = 0.0
        for i in prange(n):
            s += i
        return s

    touch(4)
    return numba.threading_layer()


def calibrate(repeat: int = 5) -> dict:
    """Milliseconds (best of ``repeat``) of two fixed kernels on all threads.

    ``flops_ms``: 2**21 independent chains of 64 fused multiply-adds (dense
    floating point, like the Bézier contractions); ``stream_ms``: a triad
    ``a = b + s c`` over 2**23 float64 (memory bound, like the store casts).
    """
    import numpy as np
    from numba import njit, prange

    @njit(parallel=True, fastmath={"contract"}, cache=False)
    def flops(x, out):
        for i in prange(x.shape[0]):
            v = x[i]
            acc = 0.0
            for _ in range(64):
                acc = acc * 0.999 + v
            out[i] = acc

    @njit(parallel=True, cache=False)
    def triad(a, b, c, s):
        for i in prange(a.shape[0]):
            a[i] = b[i] + s * c[i]

    x = np.random.default_rng(0).random(1 << 21)
    out = np.empty_like(x)
    b = np.ones(1 << 23)
    c = np.ones(1 << 23)
    a = np.empty_like(b)
    flops(x, out)
    triad(a, b, c, 2.0)
    best_f = best_s = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        flops(x, out)
        best_f = min(best_f, time.perf_counter() - t0)
        t0 = time.perf_counter()
        triad(a, b, c, 2.0)
        best_s = min(best_s, time.perf_counter() - t0)
    return {"flops_ms": round(best_f * 1e3, 3), "stream_ms": round(best_s * 1e3, 3)}


def describe() -> dict:
    """``{"machine": ..., "calibration": ...}`` for a benchmark's JSON."""
    return {"machine": machine_info(), "calibration": calibrate()}
