"""What the library adapters share: frames, fields, units into a Model.

An adapter turns its library's objects into, per frame, a list of
``(Patch, grid)`` pairs with ``grid`` the ``(nu, nv, nw, C)`` control values in
igavox order (see :mod:`igavox.model`).  :func:`assemble` checks that every
frame and every field has the topology of frame 0 and builds the Model.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ...errors import IgavoxError, ModelError, where
from ...model import FIELD_KINDS, Model, Patch

__all__ = ["require", "assemble", "field_specs", "kind_of", "topology_difference",
           "frames_of", "geometry_frames", "field_frames", "first_leaf", "moving_points",
           "is_one_array"]

_KIND_BY_COMPONENTS = {c: k for k, c in FIELD_KINDS.items()}


def require(module: str, extra: str, what: str):
    """Import an optional peer library or raise a one-line IgavoxError naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise IgavoxError(f"{what} needs the {module!r} package ({exc}); install it with "
                         f"pip install 'igavox[{extra}]'") from None


def kind_of(n_components: int, loc: str, kind: str | None = None) -> str:
    """The field kind of ``n_components`` values (1 scalar, 3 vector, 6 tensor)."""
    if kind is not None:
        if kind not in FIELD_KINDS:
            raise ModelError(f"{loc}: kind {kind!r} is not one of {sorted(FIELD_KINDS)}")
        if FIELD_KINDS[kind] != n_components:
            raise ModelError(f"{loc}: a {kind} has {FIELD_KINDS[kind]} components, the "
                             f"values have {n_components}")
        return kind
    if n_components not in _KIND_BY_COMPONENTS:
        raise ModelError(f"{loc}: {n_components} components per control point; igavox "
                         "fields have 1 (scalar), 3 (vector) or 6 (symmetric tensor, "
                         "Voigt xx yy zz yz xz xy)")
    return _KIND_BY_COMPONENTS[n_components]


def field_specs(fields: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    """Normalise ``fields``: ``name -> values`` or ``name -> {"values", "units", "kind"}``."""
    out = {}
    for name, spec in (fields or {}).items():
        if isinstance(spec, Mapping):
            if "values" not in spec:
                raise ModelError(f"field {name!r}: a field given as a dict needs 'values'")
            unknown = set(spec) - {"values", "units", "kind"}
            if unknown:
                raise ModelError(f"field {name!r}: unknown key {sorted(unknown)[0]!r} "
                                 "(known: values, units, kind)")
            out[str(name)] = {"values": spec["values"], "units": str(spec.get("units", "")),
                              "kind": spec.get("kind")}
        else:
            out[str(name)] = {"values": spec, "units": "", "kind": None}
    return out


def topology_difference(p: Patch, q: Patch, *, weights: bool = True) -> str | None:
    """How ``p`` differs from ``q`` (degrees, knots, weights), ``None`` when it does not."""
    if p.degrees != q.degrees:
        return f"degrees {p.degrees} vs {q.degrees}"
    for d in range(3):
        if not np.array_equal(p.knots[d], q.knots[d]):
            return f"knot vector in {'uvw'[d]}"
    if not weights:
        return None
    if (p.weights is None) != (q.weights is None):
        return "B-spline vs NURBS"
    if p.weights is not None and not np.array_equal(p.weights, q.weights):
        return "weights"
    return None


def frames_of(obj, is_item: Callable[[Any], bool], what: str) -> list[list[Any]]:
    """One item, a list of items (one frame, one per patch) or a list of frames.

    Returns ``frames[t][patch]``.
    """
    if is_item(obj):
        return [[obj]]
    try:
        seq = list(obj)
    except TypeError:
        raise ModelError(f"{what}: expected one object, a list of patches or a list of "
                         f"frames, got {type(obj).__name__}") from None
    if not seq:
        raise ModelError(f"{what}: empty list")
    if all(is_item(s) for s in seq):
        return [seq]
    frames = []
    for t, f in enumerate(seq):
        if is_item(f):
            frames.append([f])
            continue
        try:
            f = list(f)
        except TypeError:
            raise ModelError(f"{what}: frame {t}: expected a list of patches, got "
                             f"{type(f).__name__}") from None
        if not f or not all(is_item(s) for s in f):
            bad = next((s for s in f if not is_item(s)), None)
            raise ModelError(f"{what}: frame {t}: "
                             + ("empty list" if not f else
                                f"{type(bad).__name__} is not a supported object"))
        frames.append(f)
    return frames


def first_leaf(v):
    """The first non-list element of nested lists."""
    while isinstance(v, (list, tuple)) and v:
        v = v[0]
    return v


def is_one_array(v) -> bool:
    """True for one patch's values ``(n,)`` or ``(n, C)``; False for a list of patches."""
    if isinstance(v, np.ndarray):
        return True
    first = v[0] if isinstance(v, (list, tuple)) and v else None
    return np.isscalar(first) or (isinstance(first, (list, tuple)) and bool(first)
                                  and np.isscalar(first[0]))


def geometry_frames(objs, read, is_item, source: str):
    """Read ``frames[t][patch]`` library objects: frame 0's patches and every frame's grids.

    ``read(obj, loc, geometry=True) -> (Patch, grid)``.  Frames after the first must
    repeat frame 0's degrees, knots and weights.
    """
    frames = frames_of(objs, is_item, source)
    patches, grids = [], []
    for t, f in enumerate(frames):
        if t and len(f) != len(patches):
            raise ModelError(f"{where(source, frame=t)}: {len(f)} patches, frame 0 has "
                             f"{len(patches)}")
        row = []
        for i, obj in enumerate(f):
            loc = where(source, frame=t, patch=i) if len(frames) > 1 else where(source, patch=i)
            p, g = read(obj, loc, geometry=True)
            if t == 0:
                patches.append(p)
            else:
                diff = topology_difference(p, patches[i])
                if diff:
                    raise ModelError(f"{loc}: topology differs from frame 0 ({diff}); "
                                     "only control points may change between frames")
            row.append(g)
        grids.append(row)
    return patches, grids


def field_frames(name: str, values, patches, source: str, *, read, is_item, to_grid,
                 order: str) -> list:
    """A field's ``[t][patch]`` grids from library objects or arrays in library order.

    Objects nest like the geometry and must share its degrees and knots (and, on
    NURBS patches, its weights: an igavox field there is rational with the
    geometry's weights, other weights would be another function).  Arrays are
    ``values[t]`` ``(n, C)`` for a one-patch model or ``values[t][patch]``, in the
    library's control point ``order``; ``to_grid(flat, shape)`` reorders them.
    """
    loc = where(source, field=name)
    if is_item(values) or (isinstance(values, (list, tuple)) and values
                           and is_item(first_leaf(values))):
        out = []
        for t, f in enumerate(frames_of(values, is_item, loc)):
            if len(f) != len(patches):
                raise ModelError(f"{where(source, frame=t, field=name)}: {len(f)} "
                                 f"patches, the geometry has {len(patches)}")
            row = []
            for i, obj in enumerate(f):
                ploc = where(source, frame=t, field=name, patch=i)
                q, g = read(obj, ploc, geometry=False)
                diff = topology_difference(q, patches[i], weights=False)
                if diff is None and (q.weights is not None or patches[i].weights is not None):
                    diff = topology_difference(q, patches[i])
                if diff:
                    raise ModelError(f"{ploc}: differs from the geometry ({diff}); a "
                                     "field must share the geometry's degrees, knots "
                                     "and weights")
                row.append(g)
            out.append(row)
        return out
    if isinstance(values, np.ndarray) and values.ndim >= 1 and len(patches) > 1:
        raise ModelError(f"{loc}: one array for {len(patches)} patches; give "
                         "values[t][patch]")
    out = []
    try:
        seq = list(values)
    except TypeError:
        raise ModelError(f"{loc}: expected a list of frames, got "
                         f"{type(values).__name__}") from None
    for t, v in enumerate(seq):
        per = [v] if len(patches) == 1 and is_one_array(v) else list(v)
        if len(per) != len(patches):
            raise ModelError(f"{where(source, frame=t, field=name)}: {len(per)} arrays "
                             f"for {len(patches)} patches")
        row = []
        for i, (a, p) in enumerate(zip(per, patches)):
            a = np.asarray(a, dtype=np.float64)
            if a.ndim == 1:
                a = a[:, None]
            if a.ndim != 2 or a.shape[0] != p.n_control_points:
                raise ModelError(f"{where(source, frame=t, field=name, patch=i)}: values "
                                 f"have shape {a.shape}, expected ({p.n_control_points}, C) "
                                 f"in {order}")
            row.append(to_grid(a, p.shape))
        out.append(row)
    return out


def moving_points(control_points, grids, patches, source: str, **how) -> list:
    """Per-frame control points given as arrays, for a topology given by one frame.

    ``how`` is passed to :func:`field_frames` (``read``, ``is_item``, ``to_grid``,
    ``order``).  Returns ``grids`` unchanged when ``control_points`` is None.
    """
    if control_points is None:
        return grids
    if len(grids) != 1:
        raise ModelError(f"{source}: control_points= replaces the frames; give one "
                         f"frame of objects (the topology), not {len(grids)}")
    frames = field_frames("control points", control_points, patches, source, **how)
    for t, row in enumerate(frames):
        for i, g in enumerate(row):
            if g.shape[-1] != 3:
                raise ModelError(f"{where(source, frame=t, patch=i)}: control points "
                                 f"have {g.shape[-1]} coordinates, expected 3")
    return frames


def assemble(*, patches: Sequence[Patch], frames: Sequence[Sequence[np.ndarray]],
             fields: Mapping[str, Mapping[str, Any]] | None = None, times=None,
             time_unit: str = "", length_unit: str = "", source: str,
             metadata: Mapping[str, Any] | None = None) -> Model:
    """Build the Model from per-frame, per-patch control grids.

    Parameters
    ----------
    patches : sequence of Patch
        Topology (frame 0).
    frames : sequence over T of sequence over patches of (nu, nv, nw, 3) float64
    fields : dict of name -> {"frames": T x patches of (nu, nv, nw, C), "units", "kind"}
    times : (T,) float64, optional
    time_unit, length_unit : str
        Stored in ``metadata`` (the store and the exports carry them).
    source : str
        Prefix of every error message.
    """
    n_patches = len(patches)
    for t, f in enumerate(frames):
        if len(f) != n_patches:
            raise ModelError(f"{where(source, frame=t)}: {len(f)} patches, frame 0 has "
                             f"{n_patches}")
    cps = [np.stack([np.asarray(frames[t][i], np.float64) for t in range(len(frames))])
           for i in range(n_patches)]
    for i, (a, p) in enumerate(zip(cps, patches)):
        if a.shape[1:] != (*p.shape, 3):
            raise ModelError(f"{where(source, patch=i)}: control points have shape "
                             f"{a.shape[1:]}, expected {(*p.shape, 3)} (x, y, z of a "
                             "volume in 3-D space)")
    specs = {}
    for name, spec in (fields or {}).items():
        ff = spec["frames"]
        if len(ff) != len(frames):
            raise ModelError(f"{where(source, field=name)}: {len(ff)} frames of values "
                             f"for {len(frames)} geometry frames")
        vals = []
        for i, p in enumerate(patches):
            a = np.stack([np.asarray(ff[t][i], np.float64) for t in range(len(ff))])
            if a.ndim == 4:
                a = a[..., None]
            if a.shape[1:4] != p.shape:
                raise ModelError(f"{where(source, field=name, patch=i)}: values on a "
                                 f"{a.shape[1:4]} grid, the geometry has {p.shape}")
            vals.append(a)
        kind = kind_of(vals[0].shape[-1], where(source, field=name), spec.get("kind"))
        specs[name] = {"values": vals, "kind": kind, "units": spec.get("units", "")}
    meta = dict(metadata or {})
    if time_unit:
        meta["time_unit"] = str(time_unit)
    if length_unit:
        meta["length_unit"] = str(length_unit)
    from ...builder import from_arrays
    return from_arrays(patches=list(patches), control_points=cps, times=times,
                       fields=specs, source=source, metadata=meta)
