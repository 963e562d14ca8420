"""Ray/face crossings: the interface between intersection methods and infill.

Both intersection methods (``newton``, the paper's; ``watertight``) return a
:class:`Crossings`: every crossing of every ray with a boundary Bézier face,
grouped by ray (CSR layout), with the patch it bounds and whether the ray
enters or leaves that patch there.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from typing import Any

import numpy as np

__all__ = ["Crossings", "empty_crossings", "FLAG_UNCONVERGED", "FLAG_DUPLICATE"]

#: Newton refinement did not reach the tolerance (the crossing is kept).
FLAG_UNCONVERGED = 1
#: The crossing lies on a face shared by two patches (reported for both).
FLAG_DUPLICATE = 2


@dataclass(frozen=True, kw_only=True, eq=False)
class Crossings:
    """Crossings of one frame, grouped by ray.

    Attributes
    ----------
    ray_ptr : (n_rays + 1,) int64
        Crossings of ray ``r`` are ``ray_ptr[r]:ray_ptr[r+1]``, sorted by ``t``
        (ties: exits before entries, so that a shared face hands over cleanly).
    t : (H,) float64
        World coordinate of the crossing along the ray axis.
    patch : (H,) int32
        Patch bounded by the face.
    entering : (H,) bool
        True where the ray enters ``patch`` (outward normal against the ray).
    face : (H,) int64
        Global face id (``BezierMesh.face_offsets[k] + index in face block k``).
    uv : (H, 2) float64
        Face parameters (s, t) in [0, 1]^2 of the crossing.
    flags : (H,) uint8
        Bit set of ``FLAG_*``.
    stats : dict
        Method counters (pairs tested, Newton iterations, failures, ...).
    """

    ray_ptr: np.ndarray
    t: np.ndarray
    patch: np.ndarray
    entering: np.ndarray
    face: np.ndarray
    uv: np.ndarray
    flags: np.ndarray
    stats: dict[str, Any] = dc_field(default_factory=dict)

    @property
    def n_rays(self) -> int:
        return len(self.ray_ptr) - 1

    @property
    def n_crossings(self) -> int:
        return len(self.t)


def empty_crossings(n_rays: int) -> Crossings:
    return Crossings(ray_ptr=np.zeros(n_rays + 1, np.int64), t=np.zeros(0),
                     patch=np.zeros(0, np.int32), entering=np.zeros(0, bool),
                     face=np.zeros(0, np.int64), uv=np.zeros((0, 2)),
                     flags=np.zeros(0, np.uint8))
