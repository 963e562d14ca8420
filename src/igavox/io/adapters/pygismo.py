"""G+Smo objects in memory (pygismo) to a Model, through igavox's G+Smo reader.

pygismo exposes knots and coefficients of B-spline patches but not the weights
of NURBS ones, so each ``gsMultiPatch`` is written by G+Smo itself
(``gsFileData``, 17 significant digits: every double round-trips exactly) to a
private temporary file and parsed by :func:`igavox.io.gismo.read_file`, the
reader of ``igavox load file.xml``.  Conventions are therefore those of the
G+Smo format (coefs with u fastest, weights in the NURBS basis), checked
against ``gsGeometry.eval`` in the tests.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any, Mapping

import numpy as np

from ...errors import FormatError, ModelError, where
from ..gismo import _FIELD_DIMS, _GEOMETRY_DIMS, coefs_to_grid, read_file
from ._common import assemble, field_specs, is_one_array, require, topology_difference

__all__ = ["from_pygismo"]


def _is_geometry(obj) -> bool:
    import pygismo as gs
    return isinstance(obj, gs.core.gsGeometry)


def _is_multipatch(obj) -> bool:
    import pygismo as gs
    return isinstance(obj, gs.core.gsMultiPatch)


def _is_frame(obj) -> bool:
    return _is_multipatch(obj) or _is_geometry(obj)


def _as_multipatch(obj, loc: str):
    """A gsMultiPatch for a multipatch, a geometry or a list of geometries."""
    import pygismo as gs
    if _is_multipatch(obj):
        return obj
    geoms = [obj] if _is_geometry(obj) else list(obj)
    mp = gs.core.gsMultiPatch()
    for i, g in enumerate(geoms):
        if not _is_geometry(g):
            raise ModelError(f"{where(loc, patch=i)}: {type(g).__name__} is not a G+Smo "
                             "geometry (gsGeometry, gsTensorBSpline3, ...)")
        mp.addPatch(g)
    return mp


def _read_frame(obj, loc: str, dims, tmp: str) -> tuple[list, np.ndarray]:
    """One frame: patches and coefs (N, C) in igavox order, via G+Smo XML."""
    import pygismo as gs
    if not (_is_frame(obj) or isinstance(obj, (list, tuple))):
        raise ModelError(f"{loc}: {type(obj).__name__} is not a G+Smo multipatch or "
                         "geometry; only spline patches (gsMultiPatch of tensor B-spline "
                         "or NURBS volumes) are represented exactly")
    mp = _as_multipatch(obj, loc)
    n = mp.nPatches()
    if n == 0:
        raise ModelError(f"{loc}: the multipatch has no patches")
    for i in range(n):
        g = mp.patch(i)
        if g.parDim() != 3:
            raise ModelError(f"{where(loc, patch=i)}: a {g.parDim()}-D G+Smo geometry; "
                             "igavox needs trivariate volumes (parDim 3)")
    path = os.path.join(tmp, "frame.xml")
    fd = gs.io.gsFileData()
    fd.setFloatPrecision(17)  # 17 significant digits: doubles round-trip exactly
    fd.add(mp)
    fd.save(path, False)
    try:
        patches, values, _ = read_file(path, dims)
    except FormatError as exc:
        msg = str(exc).replace(path, loc)
        if "unknown Geometry type" in msg or "basis type" in msg:
            msg += ("; only tensor B-spline and NURBS patches are represented exactly "
                    "(hierarchical THB and other bases are not)")
        raise ModelError(msg) from None
    return patches, values


def _per_patch(values: np.ndarray, patches) -> list[np.ndarray]:
    off = np.cumsum([0] + [p.n_control_points for p in patches])
    return [values[a:b].reshape(*p.shape, -1) for a, b, p in zip(off[:-1], off[1:], patches)]


def from_pygismo(multipatch, *, fields: Mapping[str, Any] | None = None, times=None,
                 time_unit: str = "", length_unit: str = "", source: str = "pygismo"):
    """Build a Model from pygismo geometries in memory.

    Parameters
    ----------
    multipatch : gsMultiPatch, gsGeometry, list of gsGeometry, or list of frames
        The volume patches (``parDim`` 3, ``geoDim`` 3) of one frame, or a list
        of frames (each a gsMultiPatch or a list of geometries) sharing degrees,
        knots and weights.
    fields : dict of name -> values or {"values", "units", "kind"}, optional
        Per frame, the solution on the geometry's bases: a gsMultiPatch (or
        list of geometries) with ``geoDim`` 1, 3 or 6, e.g. what
        ``gsMultiPatch`` a solver's ``constructSolution`` fills; one per frame
        (a list), or one object for a one-frame model.  A list of geometries is
        one frame of a multipatch model, or the frames of a one-patch model.  Or coefficient arrays
        in G+Smo's order (u fastest): ``values[t]`` ``(n, C)`` for a one-patch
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
        Surfaces, THB or other non-tensor bases, non-spline function sets,
        frames or fields whose bases differ from frame 0.
    """
    require("pygismo", "pygismo", "igavox.from_pygismo")
    if _is_frame(multipatch):
        frames = [multipatch]
    elif isinstance(multipatch, (list, tuple)) and multipatch \
            and all(_is_geometry(g) for g in multipatch):
        frames = [list(multipatch)]
    else:
        try:
            frames = list(multipatch)
        except TypeError:
            raise ModelError(f"{source}: {type(multipatch).__name__} is not a G+Smo "
                             "multipatch or geometry") from None
        if not frames:
            raise ModelError(f"{source}: empty list of frames")
    specs = field_specs(fields)
    with tempfile.TemporaryDirectory(prefix="igavox-pygismo-") as tmp:
        patches, grids = None, []
        for t, f in enumerate(frames):
            loc = where(source, frame=t) if len(frames) > 1 else source
            ps, vals = _read_frame(f, loc, _GEOMETRY_DIMS, tmp)
            if patches is None:
                patches = ps
            else:
                _same(ps, patches, loc, "frame 0")
            grids.append(_per_patch(vals, patches))
        for name, spec in specs.items():
            spec["frames"] = _field(name, spec["values"], patches, len(frames), source, tmp)
    return assemble(patches=patches, frames=grids, fields=specs, times=times,
                    time_unit=time_unit, length_unit=length_unit, source=source,
                    metadata={"format": "pygismo"})


def _same(ps, ref, loc: str, against: str) -> None:
    if len(ps) != len(ref):
        raise ModelError(f"{loc}: {len(ps)} patches, {against} has {len(ref)}")
    for i, (p, q) in enumerate(zip(ps, ref)):
        diff = topology_difference(p, q)
        if diff:
            raise ModelError(f"{where(loc, patch=i)}: basis differs from {against} "
                             f"({diff})")


def _field(name, values, patches, n_frames, source, tmp) -> list:
    loc0 = where(source, field=name)
    if _is_frame(values) or (isinstance(values, (list, tuple)) and values
                             and all(_is_geometry(g) for g in values) and len(patches) > 1):
        values = [values]          # one frame (like the geometry argument)
    frames = list(values) if isinstance(values, (list, tuple)) else None
    if frames is None:
        raise ModelError(f"{loc0}: {type(values).__name__} is not a G+Smo multipatch, "
                         "a geometry or a list of frames; only spline fields on the "
                         "geometry's bases are represented exactly")
    out = []
    for t, f in enumerate(frames):
        loc = where(source, frame=t, field=name)
        if _is_frame(f) or (isinstance(f, (list, tuple)) and f and _is_geometry(f[0])):
            ps, vals = _read_frame(f, loc, _FIELD_DIMS, tmp)
            _same(ps, patches, loc, "the geometry")
            out.append(_per_patch(vals, patches))
            continue
        if isinstance(f, np.ndarray) or (isinstance(f, (list, tuple)) and f
                                         and not _is_frame(f[0])):
            per = [f] if len(patches) == 1 and is_one_array(f) else list(f)
            if len(per) != len(patches):
                raise ModelError(f"{loc}: {len(per)} arrays for {len(patches)} patches")
            row = []
            for i, (a, p) in enumerate(zip(per, patches)):
                a = np.asarray(a, dtype=np.float64)
                a = a[:, None] if a.ndim == 1 else a
                if a.ndim != 2 or a.shape[0] != p.n_control_points:
                    raise ModelError(f"{where(loc, patch=i)}: coefficients have shape "
                                     f"{a.shape}, expected ({p.n_control_points}, C) in "
                                     "G+Smo order (u fastest)")
                row.append(coefs_to_grid(a, p.shape))
            out.append(row)
            continue
        raise ModelError(f"{loc}: {type(f).__name__} is not a G+Smo multipatch or "
                         "coefficient array; only spline fields on the geometry's bases "
                         "are represented exactly")
    return out
