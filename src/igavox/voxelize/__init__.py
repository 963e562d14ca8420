"""Voxelization: IGA frames to owner labels, parametric coordinates and field values.

Pipeline per frame (paper Sections 3-4): Bézier extraction -> axis-aligned ray
grid -> ray/face crossings (``newton`` or ``watertight``) -> per-patch infill
-> parametric coordinates by Newton continuation along each ray -> fields.

``igavox.voxelize`` is both this subpackage and a function: calling it,
``igavox.voxelize(model, frame, resolution=128)``, voxelizes one frame (see
:func:`igavox.voxelize.voxelizer.voxelize`), while ``igavox.voxelize.voxelizer``
and the other modules stay importable.  The numba kernels load on first use,
so ``import igavox`` stays fast.
"""

import sys
import types

__all__ = ["voxelize", "Voxelizer", "VoxelizeOptions", "VoxelGrid", "run_voxelize"]

_LAZY = {"voxelize": "voxelize.voxelizer", "Voxelizer": "voxelize.voxelizer",
         "VoxelizeOptions": "voxelize.options", "VoxelFrame": "voxelize.outputs",
         "VoxelGrid": "grid", "run_voxelize": "voxelize.jobs.run"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f"igavox.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _CallableModule(types.ModuleType):
    # a module whose call is the one-frame function: the public API is
    # ``igavox.voxelize(model, ...)`` and the pipeline's package is ``voxelize/``
    def __call__(self, model, frame: int = 0, **options):
        """Voxelize one frame; see :func:`igavox.voxelize.voxelizer.voxelize`."""
        from .voxelizer import voxelize
        return voxelize(model, frame, **options)


sys.modules[__name__].__class__ = _CallableModule
