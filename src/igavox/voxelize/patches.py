"""Patch tables for the voxel kernels.

A :class:`PatchTable` flattens a model's topology (degrees, knot vectors,
domains, element grids, weights) into plain arrays once.  Point evaluation
itself happens on the extracted Bézier nets (:mod:`igavox.voxelize.bezeval`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PatchTable"]


@dataclass(frozen=True, kw_only=True, eq=False)
class PatchTable:
    """Flattened topology of a model.

    Attributes
    ----------
    degrees : (P, 3) int64
    shape : (P, 3) int64
        Control point grid per patch.
    knot_ptr : (P, 3) int64
        Offset of each knot vector in ``knots``.
    knot_len : (P, 3) int64
    knots : (K,) float64
        All knot vectors concatenated.
    cp_offset : (P,) int64
    domain : (P, 3, 2) float64
        Parameter domain per patch and direction.
    element_shape : (P, 3) int64
    element_offset : (P,) int64
    weights : (N,) float64
    """

    degrees: np.ndarray
    shape: np.ndarray
    knot_ptr: np.ndarray
    knot_len: np.ndarray
    knots: np.ndarray
    cp_offset: np.ndarray
    domain: np.ndarray
    element_shape: np.ndarray
    element_offset: np.ndarray
    weights: np.ndarray

    @classmethod
    def from_model(cls, model) -> "PatchTable":
        P = model.n_patches
        deg = np.array([p.degrees for p in model.patches], np.int64).reshape(P, 3)
        shape = np.array([p.shape for p in model.patches], np.int64).reshape(P, 3)
        kl = np.array([[len(k) for k in p.knots] for p in model.patches], np.int64)
        kp = np.cumsum(np.r_[0, kl.reshape(-1)])[:-1].reshape(P, 3)
        knots = np.concatenate([np.asarray(k, np.float64) for p in model.patches
                                for k in p.knots])
        dom = np.empty((P, 3, 2))
        for i, p in enumerate(model.patches):
            for d in range(3):
                dom[i, d] = p.knots[d][p.degrees[d]], p.knots[d][-p.degrees[d] - 1]
        es = np.array([p.element_shape for p in model.patches], np.int64).reshape(P, 3)
        return cls(degrees=deg, shape=shape, knot_ptr=kp, knot_len=kl, knots=knots,
                   cp_offset=np.asarray(model.cp_offsets[:-1], np.int64), domain=dom,
                   element_shape=es,
                   element_offset=np.asarray(model.element_offsets[:-1], np.int64),
                   weights=model.weights_flat())

    def homogeneous(self, points: np.ndarray) -> np.ndarray:
        """``(N, 4)`` ``(w x, w y, w z, w)`` of one frame's control points."""
        w = self.weights
        return np.ascontiguousarray(np.concatenate([points * w[:, None], w[:, None]], 1))
