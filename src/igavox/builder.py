"""Build models from NumPy arrays: what a solver author calls.

Two entry points:

* :func:`from_arrays` — B-spline / NURBS patches with per-patch control point
  grids over time, and fields at control points or Gauss points;
* :func:`from_hermite` — tricubic-Hermite elements (node values and all
  derivatives, scale factors) converted exactly to one Bézier patch each.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from .errors import ModelError, where
from .model import FIELD_KINDS, Field, Model, Patch, _validate_patch
from .spline.hermite import hermite_to_bezier

__all__ = ["from_arrays", "from_hermite", "bezier_knots"]


def bezier_knots(degree: int) -> np.ndarray:
    """The single-span open knot vector ``[0]*(p+1) + [1]*(p+1)``."""
    return np.r_[np.zeros(degree + 1), np.ones(degree + 1)]


def _flatten_per_patch(values, patches: Sequence[Patch], what: str, source: str,
                       n_comp: int | None) -> np.ndarray:
    """Per-patch ``(T, nu, nv, nw, C)`` arrays (or one ``(T, N, C)``) to ``(T, N, C)``."""
    n_total = sum(p.n_control_points for p in patches)
    if isinstance(values, np.ndarray) or not isinstance(values, (list, tuple)):
        a = np.asarray(values, dtype=np.float64)
        if a.ndim == 2 and n_comp == 1 and a.shape[1] == n_total:
            a = a[:, :, None]
        if a.ndim != 3 or a.shape[1] != n_total:
            raise ModelError(f"{source}: {what}: shape {a.shape}, expected "
                             f"(T, {n_total}, C)")
        return a
    if len(values) != len(patches):
        raise ModelError(f"{source}: {what}: {len(values)} arrays for "
                         f"{len(patches)} patches")
    flat = []
    for i, (v, p) in enumerate(zip(values, patches)):
        a = np.asarray(v, dtype=np.float64)
        if a.ndim == 4 and n_comp == 1:
            a = a[..., None]
        if a.ndim == 4 and a.shape[:3] == p.shape:
            a = a[None]
        if a.ndim != 5 or a.shape[1:4] != p.shape:
            raise ModelError(f"{source}: patch {i}: {what}: shape {a.shape}, expected "
                             f"(T, {p.shape[0]}, {p.shape[1]}, {p.shape[2]}, C) from "
                             "the knot vectors")
        flat.append(a.reshape(a.shape[0], -1, a.shape[-1]))
    if len({a.shape[0] for a in flat}) != 1:
        raise ModelError(f"{source}: {what}: patches have different frame counts")
    return np.concatenate(flat, axis=1)


def from_arrays(*, patches: Sequence[Mapping[str, Any] | Patch], control_points,
                times=None, fields: Mapping[str, Mapping[str, Any]] | None = None,
                source: str = "arrays", metadata=None) -> Model:
    """Build a multipatch model from arrays.

    Parameters
    ----------
    patches : sequence of dict or Patch
        Each dict has ``degrees`` (3 ints), ``knots`` (three 1-D arrays) and
        optionally ``weights`` ``(nu, nv, nw)`` and ``name``.
    control_points : list of (T, nu, nv, nw, 3) float64, or (T, N, 3) float64
        Per patch grids indexed ``[t, i, j, k]`` (u, v, w), or all patches
        flattened in model order.  A grid without the ``T`` axis is one frame.
    times : (T,) float64, optional
    fields : dict of name -> dict, optional
        Each with ``values``, ``kind`` ("scalar", "vector", "tensor"),
        ``units`` and ``location`` ("control_points", the default, or
        "gauss_points").  Control-point values follow the layout of
        ``control_points``; Gauss-point values are ``(T, N_elements, G, C)``
        with ``gauss_points`` (three 1-D arrays of element-local positions).
    source : str
        Used in error messages.

    Returns
    -------
    Model

    Examples
    --------
    >>> import numpy as np, igavox
    >>> k = np.array([0, 0, 0, 1, 1, 1.0])
    >>> g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 3)], indexing="ij"), -1)
    >>> frames = np.stack([g, 1.1 * g])             # (T=2, 3, 3, 3, 3)
    >>> m = igavox.from_arrays(
    ...     patches=[{"degrees": (2, 2, 2), "knots": (k, k, k)}],
    ...     control_points=[frames],
    ...     fields={"temperature": {"values": [frames[..., 0]], "kind": "scalar",
    ...                             "units": "K"}})
    >>> m.n_frames, list(m.fields)
    (2, ['temperature'])
    """
    pats = []
    for i, p in enumerate(patches):
        if isinstance(p, Patch):
            pats.append(p)
            continue
        try:
            w = p.get("weights")
            pats.append(Patch(degrees=tuple(int(d) for d in p["degrees"]),
                              knots=tuple(np.asarray(k, dtype=np.float64)
                                          for k in p["knots"]),
                              weights=None if w is None else np.asarray(w, np.float64),
                              name=str(p.get("name", ""))))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{source}: patch {i}: bad description ({exc})") from None
    # validate topology first so the shapes checked below are meaningful
    for i, p in enumerate(pats):
        _validate_patch(p, where(source, patch=i))
    cps = _flatten_per_patch(control_points, pats, "control points", source, 3)
    fl = []
    for name, spec in (fields or {}).items():
        kind = spec.get("kind", "scalar")
        if kind not in FIELD_KINDS:
            raise ModelError(f"{source}: field {name!r}: kind {kind!r} is not one of "
                             f"{sorted(FIELD_KINDS)}")
        loc = spec.get("location", "control_points")
        vals = spec["values"]
        gp = None
        if loc == "control_points":
            vals = _flatten_per_patch(vals, pats, f"field {name!r}", source,
                                      FIELD_KINDS[kind])
        else:
            vals = np.asarray(vals, dtype=np.float64)
            gp = tuple(np.asarray(g, dtype=np.float64) for g in spec["gauss_points"])
        fl.append(Field(name=name, kind=kind, location=loc, values=vals,
                        units=str(spec.get("units", "")), gauss_points=gp))
    return Model(patches=pats, control_points=cps, times=times, fields=fl,
                 source=source, metadata=metadata)


def from_hermite(*, element_values, scale_factors=None, times=None,
                 fields: Mapping[str, Mapping[str, Any]] | None = None,
                 source: str = "hermite", metadata=None) -> Model:
    """Build a model from tricubic-Hermite elements, one Bézier patch per element.

    Parameters
    ----------
    element_values : (T, E, 8, 8, 3) float64
        Per frame, element, local node (``i + 2j + 4k``) and derivative (EX
        order: value, d1, d2, d12, d3, d13, d23, d123) the node coordinates.
        Per-element values carry node versions; collapsed elements repeat a node.
    scale_factors : (E, 8, 8) float64, optional
        Element scale factors (fixed over time).
    times : (T,) float64, optional
    fields : dict of name -> dict, optional
        ``values`` either ``(T, E, 8, 8, C)`` at the Hermite nodes
        (``location="hermite_nodes"``, converted exactly like the geometry to a
        control-point field) or ``(T, E, G, C)`` at Gauss points with
        ``gauss_points`` (``location="gauss_points"``); plus ``kind``, ``units``.

    Returns
    -------
    Model
        ``E`` tricubic Bézier patches.
    """
    x = np.asarray(element_values, dtype=np.float64)
    if x.ndim == 4:
        x = x[None]
    if x.ndim != 5 or x.shape[2:] != (8, 8, 3):
        raise ModelError(f"{source}: Hermite element values have shape {x.shape}, "
                         "expected (T, E, 8, 8, 3)")
    T, E = x.shape[:2]
    if scale_factors is not None:
        sf = np.asarray(scale_factors, dtype=np.float64)
        if sf.shape != (E, 8, 8):
            raise ModelError(f"{source}: scale factors have shape {sf.shape}, "
                             f"expected ({E}, 8, 8)")
        bad = ~np.isfinite(sf).all(axis=(1, 2))
        if bad.any():
            raise ModelError(f"{source}: element {int(np.argmax(bad))}: scale factors "
                             "contain NaN or inf")
    else:
        sf = None
    bad = ~np.isfinite(x).all(axis=(0, 2, 3, 4))
    if bad.any():
        raise ModelError(f"{source}: element {int(np.argmax(bad))}: node values contain "
                         "NaN or inf")

    def convert(v):
        v = v.reshape(T * E, 8, 8, -1)
        s = None if sf is None else np.broadcast_to(sf, (T, E, 8, 8)).reshape(T * E, 8, 8)
        return hermite_to_bezier(v, s).reshape(T, E * 64, -1)

    k3 = bezier_knots(3)
    pats = [Patch(degrees=(3, 3, 3), knots=(k3, k3, k3), name=f"element {e}")
            for e in range(E)]
    fl = []
    for name, spec in (fields or {}).items():
        kind = spec.get("kind", "scalar")
        loc = spec.get("location", "hermite_nodes")
        v = np.asarray(spec["values"], dtype=np.float64)
        if loc == "hermite_nodes":
            if v.ndim == 4:
                v = v[..., None]
            if v.shape[:4] != (T, E, 8, 8):
                raise ModelError(f"{source}: field {name!r}: shape {v.shape}, expected "
                                 f"({T}, {E}, 8, 8, C)")
            fl.append(Field(name=name, kind=kind, location="control_points",
                            values=convert(v), units=str(spec.get("units", ""))))
        else:
            fl.append(Field(name=name, kind=kind, location="gauss_points", values=v,
                            units=str(spec.get("units", "")),
                            gauss_points=tuple(np.asarray(g, np.float64)
                                               for g in spec["gauss_points"])))
    return Model(patches=pats, control_points=convert(x), times=times, fields=fl,
                 source=source, metadata=metadata)
