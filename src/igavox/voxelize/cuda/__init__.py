"""The CUDA backend of the voxelizer (``--backend cuda|auto``).

The GPU runs the extraction of the element nets and the certified fold check
(:mod:`.geometry`), the watertight rasterization and the ray stages, which are
most of a frame's time on the CPU: infill, continuation inversion with the
exact fields, the Shepard and nearest modes, the Gauss-point fields and the
derived quantities.  The host keeps what is branchy and per face: the boundary
faces' extraction, the tessellation, the Newton intersection method and the
order of the crossings along each ray, and it classifies the patches from the
fold check's per-element bounds.  The kernels call the CPU kernels' own
per-row, per-element, per-ray and per-voxel functions (see :mod:`.kernels`),
so both backends compute the same numbers from one source.

Needs the extra ``igavox[cuda]`` (numba-cuda with its CUDA 12 runtime wheels)
and an NVIDIA driver; ``NUMBA_ENABLE_CUDASIM=1`` runs the same kernels in
numba's CUDA simulator (slowly, for tests).
"""

from __future__ import annotations

import os

from ...errors import IgavoxError

__all__ = ["BACKENDS", "resolve_backend", "cuda_status"]

BACKENDS = ("cpu", "cuda", "auto")


def cuda_status() -> tuple[bool, str]:
    """``(usable, description)``: the GPU's name, or why there is none."""
    if os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1":
        return True, "CUDA simulator (NUMBA_ENABLE_CUDASIM=1)"
    try:
        from numba import cuda
    except Exception as exc:  # noqa: BLE001 - any import failure means no CUDA
        return False, f"numba.cuda cannot be imported ({exc}); pip install 'igavox[cuda]'"
    try:
        if not cuda.is_available():
            return False, ("no CUDA driver or GPU found (install an NVIDIA driver and "
                           "'igavox[cuda]')")
        dev = cuda.get_current_device()
        name = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
        cc = ".".join(str(c) for c in dev.compute_capability)
        return True, f"{name} (compute capability {cc})"
    except Exception as exc:  # noqa: BLE001 - a broken driver or runtime
        return False, f"CUDA is not usable here: {str(exc).strip().splitlines()[0]}"


def resolve_backend(name: str) -> tuple[str, str]:
    """``(backend, description)`` for ``--backend name``.

    ``cpu`` always; ``cuda`` or an :class:`IgavoxError` saying why there is no
    GPU; ``auto`` the GPU when one is usable, else the CPU.
    """
    if name not in BACKENDS:
        raise IgavoxError(f"--backend must be one of {', '.join(BACKENDS)}, not {name!r}")
    if name == "cpu":
        return "cpu", "cpu"
    ok, what = cuda_status()
    if ok:
        return "cuda", f"cuda: {what}"
    if name == "auto":
        return "cpu", f"cpu (auto: {what})"
    raise IgavoxError(f"--backend cuda: {what}")
