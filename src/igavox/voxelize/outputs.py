"""What one frame's voxelization gives: :class:`VoxelFrame`, and :class:`RayOutputs`
(the ray stages' results on either backend); :func:`model_bounds`, the box the grid
is sized from.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from typing import Any, Sequence

import numpy as np

__all__ = ["VoxelFrame", "RayOutputs", "model_bounds"]


@dataclass(kw_only=True, eq=False)
class VoxelFrame:
    """Voxel arrays of one frame (shapes ``(Z, Y, X)``)."""

    labels: np.ndarray
    fields: dict[str, np.ndarray]
    xi: np.ndarray | None
    #: (Z, Y, X) uint8: 0 where inversion converged (or was not needed), else the
    #: ``STATUS_*`` code of :mod:`igavox.voxelize.pointinv` (failed: 1 max iterations,
    #: 2 singular, 3 kept leaving the domain, with NaN fields and xi; 4 solved on the
    #: extension just outside the patch, counted as ``extended_voxels``)
    flags: np.ndarray | None = None
    stats: dict[str, Any] = dc_field(default_factory=dict)
    timings: dict[str, float] = dc_field(default_factory=dict)
    _finish: Any = dc_field(default=None, repr=False)

    def ready(self) -> "VoxelFrame":
        """Wait for a frame still in flight on the GPU (batch mode); returns ``self``."""
        finish, self._finish = self._finish, None
        if finish is not None:
            finish()
        return self


@dataclass(kw_only=True, eq=False)
class RayOutputs:
    """What the ray stages (infill, inversion, fields) of one frame give, on any backend.

    ``labels`` (Z*Y*X,), ``dense`` (n_fields, Z*Y*X) float32, ``xi`` (Z*Y*X, 3) or
    None, ``flags`` (Z*Y*X,) uint8; ``counters`` (n_rays, 3), ``k0``, ``k1`` (H,),
    ``iters`` (n_rays,) as the kernels of :mod:`igavox.voxelize.fill` define them.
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


def model_bounds(model, mesh, frames: Sequence[int]) -> np.ndarray:
    """``(2, 3)`` box of the boundary face nets over ``frames`` (contains the model).

    The boxes of the nets without the nets (:func:`frames_net_box`), frames in
    batches of about 64 MB, in parallel over frames.
    """
    from ..spline._kernels import frames_net_box
    frames = list(frames)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    w = np.ascontiguousarray(mesh.weights, np.float64)
    ops = [op for op in mesh.face_operators() if op.shape[0]]
    batch = max(1, int(64e6 // max(24 * model.n_control_points, 1)))
    for k in range(0, len(frames), batch):
        pts = np.stack([model.control_points(t) for t in frames[k:k + batch]])
        if not np.isfinite(pts.sum()):   # NaN or inf in a frame: as the nets would
            return np.full((2, 3), np.nan)
        for op in ops:
            box = np.empty((len(pts), 2, 3))
            frames_net_box(op.indptr.astype(np.int64), op.indices.astype(np.int64),
                           op.data, pts, w, box)
            lo = np.minimum(lo, box[:, 0].min(axis=0))
            hi = np.maximum(hi, box[:, 1].max(axis=0))
    return np.stack([lo, hi])
