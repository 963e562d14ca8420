"""The voxel grid and its axis-aligned ray grid (paper Section 3.1).

One grid serves the whole animation so that frames line up: it is sized
from the bounding box over all frames.  Arrays are stored ``(Z, Y, X)``;
voxel ``(k, j, i)`` has its centre at ``origin + (i + 0.5, j + 0.5, k + 0.5) *
spacing`` (x, y, z order).  Rays run along one axis (default ``z``) from the
voxel centres of the lowest plane: ray ``(a, b)`` indexes the two other axes
in array order, and a crossing is reported by its world coordinate along the
ray axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import IgavoxError

__all__ = ["VoxelGrid", "make_grid", "model_bounds", "AXES"]

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True, kw_only=True)
class VoxelGrid:
    """A regular voxel grid with cubic voxels.

    Attributes
    ----------
    origin : (3,) float64
        World (x, y, z) of the grid's lower corner (not a voxel centre).
    spacing : float
        Edge length of a voxel.
    shape : (3,) int
        Voxel counts in (x, y, z) order.
    ray_axis : str
        ``"x"``, ``"y"`` or ``"z"``.
    """

    origin: tuple[float, float, float]
    spacing: float
    shape: tuple[int, int, int]
    ray_axis: str = "z"

    @property
    def array_shape(self) -> tuple[int, int, int]:
        """``(Z, Y, X)``: the shape of one frame's arrays."""
        return (self.shape[2], self.shape[1], self.shape[0])

    @property
    def axis(self) -> int:
        """Ray axis as an index into (x, y, z)."""
        return AXES[self.ray_axis]

    @property
    def cross_axes(self) -> tuple[int, int]:
        """The two other world axes (x, y, z indices), in decreasing order.

        The second one varies fastest over the ray index and has the smaller
        stride in the (z, y, x) voxel arrays, so that consecutive rays touch
        neighbouring voxels (one cache line serves 32 rays of a chunk).
        """
        return tuple(a for a in (2, 1, 0) if a != self.axis)

    @property
    def n_rays(self) -> int:
        a, b = self.cross_axes
        return self.shape[a] * self.shape[b]

    def centres(self, axis: int) -> np.ndarray:
        """Voxel-centre coordinates along world axis ``axis``: ``(n,)`` float64."""
        return self.origin[axis] + (np.arange(self.shape[axis]) + 0.5) * self.spacing

    def ray_origins(self) -> np.ndarray:
        """``(n_rays, 2)`` world coordinates of the rays on the two cross axes.

        Ray ``r = ia * shape[b] + ib`` with ``a, b = cross_axes``.
        """
        a, b = self.cross_axes
        ca, cb = np.meshgrid(self.centres(a), self.centres(b), indexing="ij")
        return np.stack([ca.reshape(-1), cb.reshape(-1)], axis=1)

    def voxel_centres(self, voxels) -> np.ndarray:
        """World coordinates of voxel centres given by flat indices into ``(Z, Y, X)``.

        Parameters
        ----------
        voxels : (n,) int

        Returns
        -------
        (n, 3) float64
            x, y, z.
        """
        Z, Y, X = self.array_shape
        iz, rem = np.divmod(np.asarray(voxels), X * Y)
        iy, ix = np.divmod(rem, X)
        idx = np.stack([ix, iy, iz], axis=1)
        return np.asarray(self.origin) + (idx + 0.5) * self.spacing

    def to_dict(self) -> dict[str, Any]:
        return {"origin": list(map(float, self.origin)), "spacing": float(self.spacing),
                "shape": list(map(int, self.shape)), "ray_axis": self.ray_axis,
                "axis_order": ["z", "y", "x"]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "VoxelGrid":
        return cls(origin=tuple(float(v) for v in d["origin"]), spacing=float(d["spacing"]),
                   shape=tuple(int(v) for v in d["shape"]), ray_axis=str(d["ray_axis"]))


#: voxels along one axis of a grid, at most (a 2^16-voxel axis is 2^48 voxels: far
#: beyond any memory; the limit keeps the grid's sizes in integers)
MAX_VOXELS_PER_AXIS = 65536
#: |coordinate| at most: the intersection's products of coordinates stay finite
MAX_COORDINATE = 1e100


def make_grid(bounds: np.ndarray, *, resolution: int | None = None,
              voxel_size: float | None = None, padding: int = 1,
              ray_axis: str = "z") -> VoxelGrid:
    """Grid around a bounding box (paper Table 1: ``NR`` along the longest side).

    Parameters
    ----------
    bounds : (2, 3) float64
        Lower and upper corner over all frames.
    resolution : int, optional
        Voxels along the longest side of ``bounds`` (the others in proportion).
    voxel_size : float, optional
        Explicit voxel edge length instead of ``resolution``.
    padding : int
        Empty voxels added on every side.
    ray_axis : {"x", "y", "z"}

    Returns
    -------
    VoxelGrid
    """
    bounds = np.asarray(bounds, dtype=np.float64)
    if ray_axis not in AXES:
        raise IgavoxError(f"ray axis must be x, y or z, not {ray_axis!r}")
    if (resolution is None) == (voxel_size is None):
        raise IgavoxError("give exactly one of resolution and voxel_size")
    with np.errstate(over="ignore", invalid="ignore"):
        extent = bounds[1] - bounds[0]
    if np.all(np.isfinite(bounds)) and np.abs(bounds).max() > MAX_COORDINATE:
        raise IgavoxError(f"the model's coordinates reach {np.abs(bounds).max():.3g}: beyond "
                          f"{MAX_COORDINATE:g}, products of coordinates overflow; rescale "
                          "the model (other length units)")
    if not np.all(np.isfinite(extent)) or extent.max() <= 0:
        raise IgavoxError(f"cannot size a grid for the bounding box {bounds.tolist()}")
    if resolution is not None:
        if int(resolution) < 1:
            raise IgavoxError(f"resolution must be at least 1, not {resolution}")
        h = extent.max() / int(resolution)
    else:
        if not voxel_size > 0:
            raise IgavoxError(f"voxel size must be positive, not {voxel_size}")
        h = float(voxel_size)
        # the memory estimate refuses grids too large for this machine; these two
        # bounds keep the arithmetic of the grid itself meaningful
        if h > extent.max():
            raise IgavoxError(f"--voxel-size {voxel_size:g} is larger than the model "
                              f"({extent.max():.6g} across): the grid would be one voxel; "
                              f"choose at most {extent.max():.6g}")
        if extent.max() / h > MAX_VOXELS_PER_AXIS:
            raise IgavoxError(f"--voxel-size {voxel_size:g} makes "
                              f"{extent.max() / h:.3g} voxels across the model (at most "
                              f"{MAX_VOXELS_PER_AXIS}); choose at least "
                              f"{extent.max() / MAX_VOXELS_PER_AXIS:.6g}")
    n = np.maximum(np.ceil(extent / h - 1e-9).astype(int), 1)
    centre = 0.5 * (bounds[0] + bounds[1])
    n_total = n + 2 * int(padding)
    origin = centre - 0.5 * n_total * h
    return VoxelGrid(origin=tuple(origin.tolist()), spacing=float(h),
                     shape=tuple(int(v) for v in n_total), ray_axis=ray_axis)


def model_bounds(model, mesh, frames: Sequence[int]) -> np.ndarray:
    """``(2, 3)`` box of the boundary face nets over ``frames`` (contains the model).

    The boxes of the nets without the nets (:func:`frames_net_box`), frames in
    batches of about 64 MB, in parallel over frames.
    """
    from .spline._kernels import frames_net_box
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
