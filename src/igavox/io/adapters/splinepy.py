"""splinepy splines (BSpline, NURBS, Bezier, RationalBezier, Multipatch) to a Model.

splinepy numbers control points with the **first parametric direction
fastest**: point ``(i, j, k)`` is row ``i + nu * (j + nv * k)`` of
``control_points`` (and of ``weights``), so rows are reshaped to ``(nw, nv, nu)``
and transposed to igavox's ``(nu, nv, nw)``.  Bézier types have the single-span
knot vectors ``[0]*(p+1) + [1]*(p+1)`` (splinepy's parametric bounds are
``[0, 1]``).  Control points and weights are copied, never evaluated.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ...builder import bezier_knots
from ...errors import ModelError
from ...model import Patch, _validate_patch
from ._common import (assemble, field_frames, field_specs, first_leaf, geometry_frames,
                      moving_points, require)

__all__ = ["from_splinepy", "splinepy_to_grid"]


def splinepy_to_grid(flat, shape) -> np.ndarray:
    """splinepy's control rows ``(nu*nv*nw, C)`` to the igavox grid ``(nu, nv, nw, C)``."""
    nu, nv, nw = shape
    a = np.asarray(flat, dtype=np.float64).reshape(nw, nv, nu, -1)
    return np.ascontiguousarray(a.transpose(2, 1, 0, 3))


def _is_spline(obj) -> bool:
    import splinepy
    return isinstance(obj, splinepy.Spline)


def _read(spl, loc: str, *, geometry: bool) -> tuple[Patch, np.ndarray]:
    name = type(spl).__name__
    if int(spl.para_dim) != 3:
        raise ModelError(f"{loc}: a splinepy {name} with {spl.para_dim} parametric "
                         "dimensions; igavox needs trivariate volumes (para_dim 3)")
    degrees = tuple(int(p) for p in np.asarray(spl.degrees).reshape(-1))
    kvs = getattr(spl, "knot_vectors", None) if spl.has_knot_vectors else None
    if kvs is None:
        knots = tuple(bezier_knots(p) for p in degrees)
    else:
        knots = tuple(np.asarray(k, dtype=np.float64).reshape(-1) for k in kvs)
    patch = Patch(degrees=degrees, knots=knots)
    _validate_patch(patch, loc)
    cps = np.asarray(spl.control_points, dtype=np.float64)
    if cps.ndim != 2 or cps.shape[0] != patch.n_control_points:
        raise ModelError(f"{loc}: control_points have shape {cps.shape}, the degrees and "
                         f"knot vectors need {patch.n_control_points} rows")
    if geometry and cps.shape[1] != 3:
        raise ModelError(f"{loc}: a splinepy {name} in {cps.shape[1]}-D space; igavox "
                         "needs volumes in 3-D space (dim 3)")
    grid = splinepy_to_grid(cps, patch.shape)
    if spl.is_rational:
        w = np.asarray(spl.weights, dtype=np.float64).reshape(-1)
        if w.size != patch.n_control_points:
            raise ModelError(f"{loc}: {w.size} weights for {patch.n_control_points} "
                             "control points")
        patch = Patch(degrees=degrees, knots=knots,
                      weights=splinepy_to_grid(w[:, None], patch.shape)[..., 0])
        _validate_patch(patch, loc)
    return patch, grid


def _expand(obj):
    """A Multipatch stands for its list of patches, wherever it sits."""
    import splinepy
    if isinstance(obj, splinepy.Multipatch):
        return list(obj.patches)
    if isinstance(obj, (list, tuple)):
        return [_expand(o) for o in obj]
    return obj


def from_splinepy(splines, *, control_points=None, fields: Mapping[str, Any] | None = None,
                  times=None,
                  time_unit: str = "", length_unit: str = "", source: str = "splinepy"):
    """Build a Model from splinepy volumes.

    Parameters
    ----------
    splines : spline, Multipatch, list of splines, or list of frames
        ``BSpline``, ``NURBS``, ``Bezier`` or ``RationalBezier`` with
        ``para_dim == 3`` and ``dim == 3``; a ``Multipatch`` or a list is one
        frame of patches; a list of frames (each a spline, a list or a
        Multipatch) is a time series whose frames share degrees, knots and
        weights.
    control_points : list over frames, optional
        Instead of a spline per frame: one frame of ``splines`` gives the
        structure and ``control_points[t]`` each frame's points in splinepy's
        order, ``(n, 3)`` for a one-patch model or ``[patch]`` lists of them.
    fields : dict of name -> values or {"values", "units", "kind"}, optional
        ``values`` nests like ``splines``: splines of the same type, degrees and
        knot vectors (for rational ones the same weights) whose control points
        (``dim`` 1, 3 or 6) are the field's coefficients; or arrays in
        splinepy's control point order, ``values[t]`` ``(n, C)`` for a one-patch
        model or ``values[t][patch]``.
    times : (T,) float64, optional
    time_unit, length_unit : str
    source : str

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        Surfaces (``para_dim`` 2), volumes in 2-D space, frames or fields whose
        structure differs.
    """
    require("splinepy", "splinepy", "igavox.from_splinepy")
    leaf = first_leaf(_expand(splines))
    if _is_spline(leaf) and int(leaf.para_dim) != 3:
        raise ModelError(f"{source}: patch 0: a splinepy {type(leaf).__name__} with "
                         f"{leaf.para_dim} parametric dimensions; igavox needs trivariate "
                         "volumes (para_dim 3)")
    patches, grids = geometry_frames(_expand(splines), _read, _is_spline, source)
    grids = moving_points(control_points, grids, patches, source, read=_read,
                          is_item=_is_spline, to_grid=splinepy_to_grid,
                          order="splinepy's control point order")
    specs = field_specs(fields)
    for name, spec in specs.items():
        spec["frames"] = field_frames(name, _expand(spec["values"]), patches, source,
                                      read=_read, is_item=_is_spline,
                                      to_grid=splinepy_to_grid,
                                      order="splinepy's control point order")
    return assemble(patches=patches, frames=grids, fields=specs, times=times,
                    time_unit=time_unit, length_unit=length_unit, source=source,
                    metadata={"format": "splinepy"})
