"""View specs and transfer functions for the browser, from :mod:`igavox.view`.

The viewer never builds a colour table or a default itself: it asks for the
resolved spec (:func:`igavox.view.defaults.resolve`) and the tables
(:mod:`igavox.view.tables`) that the offline renderer uses, so both draw from
the same numbers.  Everything here returns plain JSON.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Mapping

import numpy as np

from ..errors import IgavoxError
from .data import BadRequest
from .follow import Stale, StoreGone
from ..view.defaults import first_view, resolve
from ..view.quantize import BITS
from ..view.spec import (AXES, COLORMAP_PRESETS, MODES, OPACITY_PRESETS, PLANE_MODES, PROJECTIONS,
                         STEP_RANGE, Plane, ViewSpec, range_drawable)
from ..view.tables import label_table, transfer_function as _tf, visible_patches

__all__ = ["parse", "resolved", "initial", "given", "default_view", "normalize", "transfer_function", "ticks",
           "controls", "metadata"]


def parse(view) -> ViewSpec:
    """A ViewSpec from a spec, a dict or JSON text.

    Raises
    ------
    BadRequest
        An unknown key or a wrong value (the message names the key).
    """
    if isinstance(view, ViewSpec):
        return view
    try:
        if isinstance(view, str):
            return ViewSpec.from_json(view)
        if not isinstance(view, Mapping):
            raise IgavoxError(f"view spec: expected a JSON object, got {type(view).__name__}")
        return ViewSpec.from_dict(view)
    except BadRequest:
        raise
    except IgavoxError as exc:
        raise BadRequest(f"view spec: {exc}") from None


@functools.cache
def controls() -> dict[str, Any]:
    """What the viewer's controls offer, from :mod:`igavox.view` (JSON).

    The page keeps no copy of these lists: its menus and fallbacks are built
    from this answer, so they follow the Python side.

    Returns
    -------
    dict
        ``presets``: ``colormaps`` and ``opacity``, the preset names in order,
        and ``opacity_points``, each opacity preset's control points;
        ``choices``: ``projection``, ``plane_mode``, ``normal`` (axis name ->
        unit normal), ``bits`` and ``step`` (its lowest and highest value);
        ``defaults``: ``view``, the spec's defaults, and ``plane``, a plane's.
        Computed once (a cmap look-up); the same object each call, not to be
        modified.
    """
    return {"presets": {"colormaps": list(COLORMAP_PRESETS), "opacity": list(OPACITY_PRESETS),
                        "opacity_points": {k: [list(p) for p in v]
                                           for k, v in OPACITY_PRESETS.items()}},
            "choices": {"projection": list(PROJECTIONS), "plane_mode": list(PLANE_MODES),
                        "mode": list(MODES),
                        "normal": {k: list(v) for k, v in AXES.items()}, "bits": list(BITS),
                        "step": list(STEP_RANGE)},
            "defaults": {"view": ViewSpec().to_dict(), "plane": Plane().to_dict()}}


def metadata(source, version=None) -> dict[str, Any]:
    """The viewer's ``/api/meta``: the store's metadata (at ``version``, default the
    current one) and :func:`controls`."""
    return {**source.metadata(version), **controls()}


def _size(size) -> tuple[int, int] | None:
    if size is None:
        return None
    w, h = size
    return (int(w), int(h))


def resolved(view, source, *, size=None, version=None) -> ViewSpec:
    """``view`` with every store-dependent default filled in for ``source``'s store
    (at ``version``; default the current one, read again while it changes).

    The default density (from the mean chord of the frame's labels: a frame
    read, 0.06-0.2 s at 256R) comes from the source, which keeps it per frame
    identity: every view request of a page otherwise paid it again.

    Raises
    ------
    BadRequest
        The view is malformed or does not fit the store (unknown field, frame,
        a camera absurd for its box).
    StoreGone, Stale
        The store cannot be read now, or kept changing while it was read.
    """
    spec = parse(view)
    return source.at(version, lambda v: _resolved(spec, source, size, v))


def _resolved(spec: ViewSpec, source, size, v) -> ViewSpec:
    try:
        store = v.store
        if spec.density is None and 0 <= spec.frame < store.n_frames \
                and store.done_frames()[spec.frame]:
            spec = spec.replace(density=source.chord_density(spec.frame, v))
        from ..render.raycast import resolve_color
        return resolve_color(resolve(spec, store, size=_size(size)), store)
    except (StoreGone, Stale):
        raise
    except IgavoxError as exc:
        raise BadRequest(f"view spec: {exc}") from None


def initial(source, version=None) -> ViewSpec:
    """The store's first view (:func:`igavox.view.defaults.first_view`: the frame where the
    first field spreads most, its robust range), once per version of the store."""
    def at(v):
        if "first_view" not in v.memo:
            v.memo["first_view"] = first_view(v.store)
        return v.memo["first_view"]
    return source.at(version, at)


def given(view, source, version=None) -> ViewSpec:
    """``view``, or the store's first view (:func:`initial`) when it is None."""
    return initial(source, version) if view is None else parse(view)


def default_view(source, *, size=None, version=None) -> dict[str, Any]:
    """The store's default view (JSON, :func:`initial`), framed for ``size`` (width, height)."""
    return source.at(version, lambda v: resolved(initial(source, v), source, size=size,
                                                 version=v).to_dict())


def normalize(view, source, *, size=None, version=None) -> dict[str, Any]:
    """Validate a view against the store; the resolved spec as JSON."""
    return resolved(view, source, size=size, version=version).to_dict()


def ticks(lo: float, hi: float, n: int = 5) -> list[dict[str, Any]]:
    """Round colour-bar ticks inside ``[lo, hi]``: ``[{"value", "x", "label"}]``.

    ``x`` is the tick's position in [0, 1] along the bar; labels use the
    fewest significant digits that tell the ticks apart.
    """
    if not range_drawable(lo, hi):
        return []
    raw = (hi - lo) / max(n - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    vals = [first + k * step for k in range(int((hi - first) / step + 1e-9) + 1)]
    digits = max(0, -int(math.floor(math.log10(step))) + (1 if step / mag == 2.5 else 0))
    out = []
    for v in vals:
        v = 0.0 if abs(v) < step * 1e-9 else v
        label = f"{v:.{digits}f}" if abs(v) < 1e6 and (abs(v) >= 1e-3 or v == 0) \
            else f"{v:.3g}"
        out.append({"value": v, "x": (v - lo) / (hi - lo), "label": label})
    return out


def transfer_function(view, source, version=None) -> dict[str, Any]:
    """The tables of a view (JSON) for the viewer, at one version of the store.

    Returns
    -------
    dict
        ``table``: 1024 floats, the ``(256, 4)`` RGBA transfer function row by
        row; ``vmin``, ``vmax``; ``labels``: ``(n + 1) * 4`` floats, the label
        table (row ``p + 1`` patch ``p``); ``visible``: ``n + 1`` ints;
        ``n_patches``; ``ticks``; ``title`` (field name and units).
    """
    return source.at(version, lambda v: _tables(view, source, v))


def _tables(view, source, v) -> dict[str, Any]:
    spec = resolved(view, source, version=v)
    meta = {f.name: f for f in v.store.fields}
    n = max(source.label_max(v), 1)
    out: dict[str, Any] = {"view": spec.to_dict(), "n_patches": n, "generation": v.generation,
                           "labels": label_table(spec, n).ravel().tolist(),
                           "visible": visible_patches(spec, n).tolist()}
    if spec.field is not None and spec.range is not None:
        tf = _tf(spec)
        f = meta[spec.field]
        out.update(table=np.asarray(tf.table, np.float32).ravel().tolist(),
                   vmin=tf.vmin, vmax=tf.vmax, ticks=ticks(tf.vmin, tf.vmax),
                   title=f"{f.name} [{f.units}]" if f.units else f.name,
                   units=f.units)
    else:
        out.update(table=None, vmin=None, vmax=None, ticks=[], title="patches", units="")
    return out
