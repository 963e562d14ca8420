"""geomdl (NURBS-Python) volumes to an igavox Model.

geomdl stores a volume's control points as one flat list with **v running
fastest, then u, then w**: point ``(i, j, k)`` is ``ctrlpts[j + nv * (i + nu * k)]``
(``geomdl.evaluators.VolumeEvaluator``).  igavox numbers the same point
``i * nv * nw + j * nw + k``, so the flat list is reshaped to ``(nw, nu, nv)`` and
transposed, never reshaped straight to ``(nu, nv, nw)``.  NURBS volumes are read
from ``ctrlptsw`` (weighted, homogeneous) and projected once.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ...errors import ModelError
from ...model import Patch, _validate_patch
from ._common import (assemble, field_frames, field_specs, first_leaf, geometry_frames,
                      moving_points, require)

__all__ = ["from_geomdl", "geomdl_to_grid"]


def geomdl_to_grid(flat, shape) -> np.ndarray:
    """geomdl's flat control values ``(nu*nv*nw, C)`` to the igavox grid ``(nu, nv, nw, C)``."""
    nu, nv, nw = shape
    a = np.asarray(flat, dtype=np.float64)
    a = a.reshape(nw, nu, nv, -1)
    return np.ascontiguousarray(a.transpose(1, 2, 0, 3))


def _is_volume(obj) -> bool:
    from geomdl import abstract
    return isinstance(obj, abstract.Volume)


def _read(vol, loc: str, *, geometry: bool) -> tuple[Patch, np.ndarray]:
    """One geomdl volume: its Patch and control grid (nu, nv, nw, C)."""
    degrees = (int(vol.degree_u), int(vol.degree_v), int(vol.degree_w))
    knots = tuple(np.asarray(k, dtype=np.float64)
                  for k in (vol.knotvector_u, vol.knotvector_v, vol.knotvector_w))
    shape = (int(vol.ctrlpts_size_u), int(vol.ctrlpts_size_v), int(vol.ctrlpts_size_w))
    patch = Patch(degrees=degrees, knots=knots)
    _validate_patch(patch, loc)
    if patch.shape != shape:
        raise ModelError(f"{loc}: {shape} control points, the knot vectors and degrees "
                         f"need {patch.shape}")
    rational = bool(getattr(vol, "rational", False))
    if rational:
        hw = np.asarray(vol.ctrlptsw, dtype=np.float64)
        if hw.ndim != 2 or hw.shape[0] != np.prod(shape):
            raise ModelError(f"{loc}: ctrlptsw has shape {hw.shape}, expected "
                             f"({int(np.prod(shape))}, C + 1)")
        w = hw[:, -1]
        if not np.all(w > 0):
            raise ModelError(f"{loc}: weight {w.min():g} is not positive")
        grid = geomdl_to_grid(hw[:, :-1] / w[:, None], shape)
        weights = geomdl_to_grid(w[:, None], shape)[..., 0]
        patch = Patch(degrees=degrees, knots=knots, weights=weights)
        _validate_patch(patch, loc)
    else:
        pts = np.asarray(vol.ctrlpts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[0] != np.prod(shape):
            raise ModelError(f"{loc}: ctrlpts has shape {pts.shape}, expected "
                             f"({int(np.prod(shape))}, C)")
        grid = geomdl_to_grid(pts, shape)
    if geometry and grid.shape[-1] != 3:
        raise ModelError(f"{loc}: control points have {grid.shape[-1]} coordinates; "
                         "igavox needs volumes in 3-D space")
    return patch, grid


def from_geomdl(volumes, *, control_points=None, fields: Mapping[str, Any] | None = None,
                times=None,
                time_unit: str = "", length_unit: str = "", source: str = "geomdl"):
    """Build a Model from geomdl ``BSpline.Volume`` / ``NURBS.Volume`` objects.

    Parameters
    ----------
    volumes : Volume, list of Volume, or list of frames
        One volume (one patch, one frame); a list of volumes (the patches of one
        frame); or a list of frames, each a volume or a list of volumes with the
        same degrees, knot vectors and weights as frame 0 (only the control
        points move).  A single-patch series is ``[vol_t0, vol_t1, ...]`` written
        as ``[[vol_t0], [vol_t1], ...]``.
    control_points : list over frames, optional
        Instead of a volume per frame: one frame of ``volumes`` gives the topology
        and ``control_points[t]`` each frame's Euclidean points (``ctrlpts``, not
        ``ctrlptsw``) in geomdl's order, ``(n, 3)`` for a one-patch model or
        ``[patch]`` lists of them.
    fields : dict of name -> values or {"values", "units", "kind"}, optional
        ``values`` nests like ``volumes``: geomdl volumes whose control points
        (dimension 3 or 6; geomdl volumes have at least 3) are the field's
        coefficients on the geometry's degrees and knots (and, for NURBS, its
        weights); or arrays in geomdl's ``ctrlpts`` order (scalars too):
        ``values[t]`` ``(n,)`` or ``(n, C)`` for a one-patch model, or
        ``values[t][patch]``.
    times : (T,) float64, optional
    time_unit, length_unit : str
    source : str
        Prefix of error messages.

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        Surfaces or curves, volumes in 2-D space, unclamped knot vectors, frames
        or fields whose topology differs from frame 0.
    """
    require("geomdl", "geomdl", "igavox.from_geomdl")
    _reject_non_volumes(volumes, source)
    patches, grids = geometry_frames(volumes, _read, _is_volume, source)
    grids = moving_points(control_points, grids, patches, source, read=_read,
                          is_item=_is_volume, to_grid=geomdl_to_grid,
                          order="geomdl's ctrlpts order")
    specs = field_specs(fields)
    for name, spec in specs.items():
        spec["frames"] = field_frames(name, spec["values"], patches, source, read=_read,
                                      is_item=_is_volume, to_grid=geomdl_to_grid,
                                      order="geomdl's ctrlpts order")
    return assemble(patches=patches, frames=grids, fields=specs, times=times,
                    time_unit=time_unit, length_unit=length_unit, source=source,
                    metadata={"format": "geomdl"})


def _reject_non_volumes(obj, source: str) -> None:
    from geomdl import abstract
    leaf = first_leaf(obj)
    for cls, what in ((abstract.Surface, "surface"), (abstract.Curve, "curve")):
        if isinstance(leaf, cls):
            raise ModelError(f"{source}: a geomdl {what} is not a volume; igavox needs "
                             "trivariate volumes (BSpline.Volume, NURBS.Volume)")
