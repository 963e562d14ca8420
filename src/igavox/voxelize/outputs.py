"""What one frame's voxelization gives, and what its ray stages take and give.

:class:`VoxelFrame` is a frame's voxel arrays (and what the store's write
takes of them); :class:`RayLayout` the ray grid as the ray kernels take it;
:class:`RayOutputs` the ray stages' results on either backend
(:class:`~igavox.voxelize.rays.cpu.CpuRays`,
:class:`~igavox.voxelize.cuda.rays.CudaRays`).
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from typing import Any, NamedTuple

import numpy as np

from ..grid import VoxelGrid

__all__ = ["VoxelFrame", "RayLayout", "RayOutputs"]


@dataclass(kw_only=True, eq=False)
class VoxelFrame:
    """Voxel arrays of one frame (shapes ``(Z, Y, X)``)."""

    labels: np.ndarray
    fields: dict[str, np.ndarray]
    xi: np.ndarray | None
    #: (Z, Y, X) uint8: 0 where inversion converged (or was not needed), else the
    #: ``STATUS_*`` code of :mod:`igavox.voxelize.rays.pointinv` (failed: 1 max iterations,
    #: 2 singular, 3 kept leaving the domain, with NaN fields and xi; 4 solved on the
    #: extension just outside the patch, counted as ``extended_voxels``)
    flags: np.ndarray | None = None
    stats: dict[str, Any] = dc_field(default_factory=dict)
    timings: dict[str, float] = dc_field(default_factory=dict)
    _finish: Any = dc_field(default=None, repr=False)

    def finish_later(self, finish) -> None:
        """Leave the frame incomplete until :meth:`ready` calls ``finish()`` (a GPU frame
        whose copies to the host are still running)."""
        self._finish = finish

    def ready(self) -> "VoxelFrame":
        """Wait for a frame still in flight on the GPU (batch mode); returns ``self``."""
        finish, self._finish = self._finish, None
        if finish is not None:
            finish()
        return self

    def store_arguments(self, *, store_flags: bool) -> tuple[tuple, dict]:
        """``(args, kwargs)`` of the store's frame writes (``write_frame``,
        ``write_frame_chunks``) after the frame index: the arrays, and the record's
        timings and statistics (the store times its own write)."""
        return ((self.labels, self.fields),
                dict(xi=self.xi, flags=self.flags if store_flags else None,
                     timings={k: v for k, v in self.timings.items() if k != "store_write"},
                     stats={k: v for k, v in self.stats.items() if k != "intersect"}))


class RayLayout(NamedTuple):
    """The ray grid as the ray kernels (infill, inversion) take it, on either backend."""

    n_b: int          # rays along the second cross axis (ray r = ia * n_b + ib)
    stride_a: int     # flat strides of the two cross axes and of the ray axis
    stride_b: int
    stride_k: int
    n_k: int          # voxels along a ray
    t0: float         # the grid's lower face along the ray axis
    h: float          # voxel size
    axis: int         # the ray axis
    cross: np.ndarray  # (2,) int64: the cross axes
    tol: float        # inversion tolerance, world units

    @classmethod
    def of(cls, g: VoxelGrid, inversion_tolerance: float) -> "RayLayout":
        Z, Y, X = g.array_shape
        strides = {0: 1, 1: X, 2: X * Y}  # flat strides of world axes x, y, z
        a, b = g.cross_axes
        return cls(n_b=g.shape[b], stride_a=strides[a], stride_b=strides[b],
                   stride_k=strides[g.axis], n_k=g.shape[g.axis], t0=float(g.origin[g.axis]),
                   h=g.spacing, axis=g.axis, cross=np.array([a, b], np.int64),
                   tol=inversion_tolerance * g.spacing * max(g.shape))


@dataclass(kw_only=True, eq=False)
class RayOutputs:
    """What the ray stages (infill, inversion, fields) of one frame give, on any backend.

    ``labels`` (Z*Y*X,), ``dense`` (n_fields, Z*Y*X) float32, ``xi`` (Z*Y*X, 3) or
    None, ``flags`` (Z*Y*X,) uint8; ``counters`` (n_rays, 3), ``k0``, ``k1`` (H,),
    ``iters`` (n_rays,) as the kernels of :mod:`igavox.voxelize.rays.infill` and
    :mod:`igavox.voxelize.rays.invert` define them.
    """

    labels: Any = None
    dense: Any = None
    xi: Any = None
    flags: Any = None
    V: int = 0
    counters: Any = None
    k0: Any = None
    k1: Any = None
    iters: Any = None
    need_u: bool = True
    n_failed: int = 0
    n_extended: int = 0
    seconds: dict[str, float] = dc_field(default_factory=dict)
    #: arrays are the backend's own fresh copies (no copy needed without reuse_outputs)
    fresh: bool = False
    _wait: Any = dc_field(default=None, repr=False)

    @property
    def in_flight(self) -> bool:
        """Copies to the host still running (a GPU frame in batch mode): call :meth:`wait`."""
        return self._wait is not None

    def wait(self) -> None:
        w, self._wait = self._wait, None
        if w is not None:
            w(self)
