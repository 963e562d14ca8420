"""Helper of tests/test_cuda.py: every CUDA kernel compiles to PTX, without a GPU.

    NUMBA_ENABLE_CUDASIM=1 python tests/_cuda_sim.py frames SIGS.pkl
    python tests/_cuda_ptx.py compile SIGS.pkl

The simulator run (every interp mode, Gauss-point and control-point fields,
--store-xi) keeps the numba types of every kernel launch's arguments
(:func:`install_recorder`); ``compile`` (a separate process, the real
numba-cuda target) compiles each kernel for those
types to PTX for compute capability 9.0 with NVVM, which needs no driver:
only the device query for the compute capability is answered here.  The
simulator alone would not catch code that the CUDA target rejects (a NumPy
ufunc on scalars, an allocation, an unsupported call), because under it the
kernels call the compiled CPU functions.
"""

from __future__ import annotations

import pickle
import sys

KERNELS = ("raster_count_kernel", "raster_fill_kernel", "infill_kernel", "invert_kernel",
           "scatter_kernel", "gauss_kernel", "point_kernel", "xi_kernel", "failed_kernel",
           "fill_kernel", "status_count_kernel", "extract_kernel", "fold_screen_kernel",
           "fold_exact_kernel")


def install_recorder() -> dict:
    """Wrap every kernel so that each launch records its argument types; returns the record."""
    import numba
    from igavox.voxelize.cuda import kernels as K
    sigs: dict[str, set] = {k: set() for k in KERNELS}

    class Recorder:
        def __init__(self, name, kernel):
            self.name, self.kernel = name, kernel

        def __getitem__(self, config):
            launch = self.kernel[config]

            def call(*args):
                sigs[self.name].add(tuple(numba.typeof(K._plain(a)) for a in args))
                return launch(*args)
            return call

    for name in KERNELS:
        setattr(K, name, Recorder(name, getattr(K, name)))
    return sigs


def save(sigs, path) -> int:
    missing = [k for k, v in sigs.items() if not v]
    if missing:
        raise SystemExit(f"kernels never launched: {missing}")
    with open(path, "wb") as fh:
        pickle.dump({k: sorted(v, key=str) for k, v in sigs.items()}, fh)
    return sum(len(v) for v in sigs.values())


def compile_all(path):
    import time
    import numba.cuda.dispatcher as dispatcher
    from numba import cuda

    class _Device:   # what a device query would answer on an H100
        compute_capability = (9, 0)
    dispatcher.get_current_device = lambda: _Device()
    from igavox.voxelize.cuda import kernels as K
    with open(path, "rb") as fh:
        sigs = pickle.load(fh)
    for name, variants in sigs.items():
        fn = getattr(K, name).py_func
        for sig in variants:
            t0 = time.perf_counter()
            ptx, _ = cuda.compile_ptx(fn, sig, cc=(9, 0))
            assert ".entry" in ptx, name
            print(f"{name}: {len(ptx)} bytes of PTX in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    {"compile": compile_all}[sys.argv[1]](sys.argv[2])
