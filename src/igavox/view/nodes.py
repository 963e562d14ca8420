"""The nodes of the view spec: the frozen dataclasses a :class:`~igavox.view.spec.ViewSpec`
is made of (camera, planes, shading, label style, frame range, isosurface), with the
base that parses each key by a ``_parse_<name>`` and names the key path in errors.

:mod:`igavox.view.spec` assembles them into the view spec and re-exports them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields as dc_fields
from typing import Any, Mapping

from ..errors import IgavoxError
from .values import (FOV_RANGE, RANGE_LIMIT, RANGE_MIN_RELATIVE, RANGE_MIN_WIDTH,
                     SCALE_RANGE, _bool, _choice, _err, _mapping, _number, _r, _vec3,
                     range_drawable)

__all__ = ["Camera", "Plane", "Shading", "LabelStyle", "FrameRange", "IsoSurface",
           "COLORMAP_PRESETS", "PROJECTIONS", "PLANE_MODES"]

#: colormap preset -> cmap catalog name (the colour tables come from ``cmap``)
COLORMAP_PRESETS = {"viridis": "bids:viridis", "magma": "bids:magma",
                    "inferno": "bids:inferno", "plasma": "bids:plasma",
                    "cividis": "cividis:cividis", "coolwarm": "matplotlib:coolwarm",
                    "turbo": "google:turbo", "gray": "matlab:gray"}

#: camera projections; section plane modes
PROJECTIONS = ("perspective", "orthographic")
PLANE_MODES = ("clip", "slice")

def _known(cls, d: Mapping[str, Any], path: str) -> None:
    names = [f.name for f in dc_fields(cls)]
    for k in d:
        if k not in names:
            k = k if isinstance(k, str) and len(k) <= 60 and k.isprintable() else _r(k)
            raise _err(f"{path}.{k}" if path else str(k),
                       f"unknown key (known: {', '.join(names)})")


def _sub(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


class _Node:
    """to_dict / from_dict over the dataclass fields, each checked by ``_parse_<name>``.

    The parsers normalize (tuples of floats, unit normals) and are idempotent,
    so that direct construction validates too (``__post_init__``) and
    ``from_dict(to_dict(x)) == x``.
    """

    def __post_init__(self):
        for f in dc_fields(self):
            parse = getattr(type(self), f"_parse_{f.name}", None)
            if parse is not None:
                object.__setattr__(self, f.name, parse(getattr(self, f.name), f.name))
        problem = self._consistent()
        if problem is not None:
            raise _Inconsistent(*problem)

    def _consistent(self) -> tuple[str, str] | None:
        """``(key, message)`` where the keys together cannot be drawn, else None."""
        return None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in dc_fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, path: str = ""):
        d = _mapping(d, path or "view")
        _known(cls, d, path)
        kw = {}
        for f in dc_fields(cls):
            if f.name in d:
                parse = getattr(cls, f"_parse_{f.name}", None)
                v = d[f.name]
                kw[f.name] = v if parse is None else parse(v, _sub(path, f.name))
        try:
            return cls(**kw)
        except _Inconsistent as exc:     # name the key with its path
            raise _err(_sub(path, exc.key), exc.message) from None


class _Inconsistent(IgavoxError):
    """Keys of a node that are each valid but cannot be drawn together."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key, self.message = key, message


def _plain(v):
    if isinstance(v, _Node):
        return v.to_dict()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


# ------------------------------------------------------------------ the tree
@dataclass(frozen=True, kw_only=True)
class Camera(_Node):
    """The camera.

    Attributes
    ----------
    projection : {"perspective", "orthographic"}
    position, focal_point : (3,) float or None
        World coordinates (the store's length unit); ``None``: framing the model.
    up : (3,) float
        View-up direction (made orthogonal to the view direction when rendering).
    fov : float
        Vertical field of view in degrees (perspective), in :data:`FOV_RANGE`.
    ortho_scale : float or None
        Half the image height in world units (orthographic; VTK's parallel
        scale), in :data:`SCALE_RANGE`; ``None``: framing the model.

    Coordinates are finite and within :data:`COORD_LIMIT`; a camera whose
    position and focal point (both given) coincide, or whose ``up`` is
    parallel to its view direction, is refused.
    """

    projection: str = "perspective"
    position: tuple[float, float, float] | None = None
    focal_point: tuple[float, float, float] | None = None
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov: float = 30.0
    ortho_scale: float | None = None

    _parse_projection = staticmethod(lambda v, p: _choice(v, p, PROJECTIONS))
    _parse_position = staticmethod(lambda v, p: None if v is None else _vec3(v, p))
    _parse_focal_point = staticmethod(lambda v, p: None if v is None else _vec3(v, p))
    _parse_up = staticmethod(lambda v, p: _vec3(v, p, unit=True))
    _parse_fov = staticmethod(lambda v, p: _number(v, p, lo=FOV_RANGE[0], hi=FOV_RANGE[1]))
    _parse_ortho_scale = staticmethod(lambda v, p: None if v is None
                                      else _number(v, p, lo=SCALE_RANGE[0],
                                                   hi=SCALE_RANGE[1]))

    def _consistent(self):
        if self.position is None or self.focal_point is None:
            return None
        d = [f - p for f, p in zip(self.focal_point, self.position)]
        n = math.hypot(*d)
        if not n > 1e-12 * max(math.hypot(*self.position), math.hypot(*self.focal_point)):
            return "focal_point", (f"{list(self.focal_point)} (all but) coincides with "
                                   f"the position {list(self.position)}: no view direction")
        d = [c / n for c in d]
        u = self.up
        cross = (d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2],
                 d[0] * u[1] - d[1] * u[0])
        if math.hypot(*cross) < 1e-6:
            return "up", (f"{list(u)} is parallel to the view direction (from the position "
                          "to the focal point)")
        return None


@dataclass(frozen=True, kw_only=True)
class Plane(_Node):
    """A section plane through ``point`` with unit ``normal``.

    Attributes
    ----------
    enabled : bool
    normal : (3,) float
        Unit normal (JSON also takes ``"x"``, ``"-y"``...; normalized on read).
    point : (3,) float or None
        A world point on the plane; ``None``: the centre of the grid's box.
    mode : {"clip", "slice"}
        ``"clip"`` keeps the half-space the normal points into, ``(p - point) .
        normal >= 0``, and removes the rest; ``"slice"`` draws the plane itself,
        coloured by the field (or the patch colours in the label view).
    opacity : float
        Opacity of a slice, in [0, 1].
    """

    enabled: bool = True
    normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    point: tuple[float, float, float] | None = None
    mode: str = "clip"
    opacity: float = 1.0

    _parse_enabled = staticmethod(_bool)
    _parse_normal = staticmethod(lambda v, p: _vec3(v, p, unit=True))
    _parse_point = staticmethod(lambda v, p: None if v is None else _vec3(v, p))
    _parse_mode = staticmethod(lambda v, p: _choice(v, p, PLANE_MODES))
    _parse_opacity = staticmethod(lambda v, p: _number(v, p, lo=0.0, hi=1.0))


@dataclass(frozen=True, kw_only=True)
class Shading(_Node):
    """Gradient (Phong) shading with a headlight.

    Attributes
    ----------
    enabled : bool
    ambient, diffuse, specular : float
        Coefficients in [0, 1] (colour = tf * (ambient + diffuse |n.l|) + specular |n.h|^shininess).
    shininess : float
        Specular exponent, >= 1.
    """

    enabled: bool = False
    ambient: float = 0.35
    diffuse: float = 0.65
    specular: float = 0.2
    shininess: float = 16.0

    _parse_enabled = staticmethod(_bool)
    _parse_ambient = staticmethod(lambda v, p: _number(v, p, lo=0.0, hi=1.0))
    _parse_diffuse = staticmethod(lambda v, p: _number(v, p, lo=0.0, hi=1.0))
    _parse_specular = staticmethod(lambda v, p: _number(v, p, lo=0.0, hi=1.0))
    _parse_shininess = staticmethod(lambda v, p: _number(v, p, lo=1.0, hi=1024.0))


def _patch_ids(v, path) -> tuple[int, ...]:
    if not isinstance(v, (list, tuple)):
        raise _err(path, f"expected a list of patch indices, got {_r(v)}")
    return tuple(sorted({_number(x, f"{path}[{i}]", lo=0, integer=True)
                         for i, x in enumerate(v)}))


@dataclass(frozen=True, kw_only=True)
class LabelStyle(_Node):
    """How patches look in the label view (and which are hidden in every view).

    Attributes
    ----------
    opacity : float
        Opacity of one voxel of a patch (at the reference step of one voxel), in [0, 1].
    hidden : tuple of int
        Patch indices (label - 1) not drawn, in the label view and the field view.
    highlight : tuple of int
        When not empty, the other patches are drawn at a quarter of ``opacity``.
    colormap : str
        cmap name of the patch colours; patch ``p`` gets entry ``p % 256`` of
        its 256-entry table.
    """

    opacity: float = 0.1
    hidden: tuple[int, ...] = ()
    highlight: tuple[int, ...] = ()
    colormap: str = "glasbey"

    _parse_opacity = staticmethod(lambda v, p: _number(v, p, lo=0.0, hi=1.0))
    _parse_hidden = staticmethod(_patch_ids)
    _parse_highlight = staticmethod(_patch_ids)

    @staticmethod
    def _parse_colormap(v, p):
        _check_cmap_name(v, p)
        return v


@dataclass(frozen=True, kw_only=True)
class FrameRange(_Node):
    """The frames an animation plays: ``range(start, stop, stride)`` over stored frames.

    Attributes
    ----------
    start : int
    stop : int or None
        Exclusive; ``None``: to the last frame.
    stride : int
    """

    start: int = 0
    stop: int | None = None
    stride: int = 1

    _parse_start = staticmethod(lambda v, p: _number(v, p, lo=0, integer=True))
    _parse_stop = staticmethod(lambda v, p: None if v is None
                               else _number(v, p, lo=0, integer=True))
    _parse_stride = staticmethod(lambda v, p: _number(v, p, lo=1, integer=True))

    def indices(self, n_frames: int) -> list[int]:
        """The stored frame indices this range selects in a store of ``n_frames``."""
        stop = n_frames if self.stop is None else min(self.stop, n_frames)
        return list(range(self.start, stop, self.stride))


@dataclass(frozen=True, kw_only=True)
class IsoSurface(_Node):
    """The isosurface of the field drawn in ``mode: "iso"``.

    Attributes
    ----------
    value : float or None
        The field value of the surface; ``None``: the middle of the view's range.
    opacity : float
        Opacity of the surface, in [0, 1] (1: opaque; below, the surfaces behind
        show through).
    color_field : str or None
        Colour the surface by this field's value at it (the view's colormap
        over ``color_range``); ``None``: the colormap at the iso value.
    color_range : (2,) float or None
        The values at the colormap's ends when colouring by ``color_field``;
        ``None``: that field's global range (filled in by the renderers).
    """

    value: float | None = None
    opacity: float = 1.0
    color_field: str | None = None
    color_range: tuple[float, float] | None = None

    _parse_value = staticmethod(lambda v, p: None if v is None
                                else _number(v, p, mag=RANGE_LIMIT))
    _parse_opacity = staticmethod(lambda v, p: _number(v, p, lo=0.0, hi=1.0))
    _parse_color_field = staticmethod(lambda v, p: _parse_field(v, p))
    _parse_color_range = staticmethod(lambda v, p: _parse_range(v, p))


def _parse_range(v, path):
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise _err(path, f"expected [low, high] or null, got {_r(v)}")
    lo, hi = (_number(x, f"{path}[{i}]", mag=RANGE_LIMIT) for i, x in enumerate(v))
    if not hi > lo:
        raise _err(path, f"high must be greater than low, got [{lo}, {hi}]")
    if not range_drawable(lo, hi):
        raise _err(path, f"[{lo!r}, {hi!r}] is too narrow to map to colours (its width must "
                   f"be at least {RANGE_MIN_WIDTH:g} and {RANGE_MIN_RELATIVE:g} times its "
                   "largest end)")
    return (lo, hi)


def _parse_field(v, path):
    if v is not None and (not isinstance(v, str) or not v):
        raise _err(path, f"expected a field name or null, got {_r(v)}")
    return v


def _parse_threshold(v, path):
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise _err(path, f"expected [low, high] or null, got {_r(v)}")
    lo, hi = (_number(x, f"{path}[{i}]", mag=RANGE_LIMIT) for i, x in enumerate(v))
    if not hi >= lo:
        raise _err(path, f"high must not be below low, got [{lo}, {hi}]")
    return (lo, hi)


def _check_cmap_name(v, path) -> None:
    if not isinstance(v, str) or not v:
        raise _err(path, f"expected a colormap name, got {_r(v)}")
    from cmap import Colormap
    try:
        Colormap(COLORMAP_PRESETS.get(v, v))
    except Exception:   # cmap raises ValueError / KeyError for unknown names
        raise _err(path, f"unknown colormap {_r(v)} (presets: "
                   f"{', '.join(COLORMAP_PRESETS)}; or any cmap catalog name, "
                   "or a list of colours)") from None
