"""The view spec: what a renderer draws, as frozen dataclasses that round-trip to JSON.

Both renderers (the offline ray caster ``igavox render`` and the WebGL2
viewer) read the same :class:`ViewSpec` and draw the same picture; every key,
its default and the sampling conventions are in docs/view.md.  A key that is
missing takes its default; an unknown key or a wrong value raises
:class:`~igavox.errors.IgavoxError` naming the key path (``camera.fov``,
``planes[1].normal``...).  Keys whose default depends on the store (camera,
range, density, field) are ``None`` here and filled in by
:func:`igavox.view.resolve`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Mapping

from ..errors import IgavoxError
from .nodes import (COLORMAP_PRESETS, PLANE_MODES, PROJECTIONS, Camera, FrameRange,
                    IsoSurface, LabelStyle, Plane, Shading, _check_cmap_name, _Node,
                    _parse_field, _parse_range, _parse_threshold, _plain)
from .values import (AXES, COORD_LIMIT, FOV_RANGE, FPS_RANGE, JSON_DEPTH, RANGE_LIMIT,
                     SCALE_RANGE, _bool, _choice, _err, _number, _r, parse_color, parse_json,
                     range_drawable)

__all__ = ["ViewSpec", "Camera", "Plane", "Shading", "LabelStyle", "FrameRange", "IsoSurface",
           "MODES",
           "SPEC_VERSION", "COLORMAP_PRESETS", "OPACITY_PRESETS", "AXES", "PROJECTIONS",
           "PLANE_MODES", "STEP_RANGE", "FOV_RANGE", "FPS_RANGE", "COORD_LIMIT", "SCALE_RANGE",
           "RANGE_LIMIT", "JSON_DEPTH", "parse_color", "parse_json", "range_drawable"]

#: version written to (and the highest read from) the ``version`` key
SPEC_VERSION = 1

#: opacity preset -> control points ``(x, weight)``, x over the value range in [0, 1]
OPACITY_PRESETS = {"soft_ramp": ((0.0, 0.1), (1.0, 1.0)),
                   "ramp": ((0.0, 0.0), (1.0, 1.0)),
                   "ramp_down": ((0.0, 1.0), (1.0, 0.0)),
                   "flat": ((0.0, 1.0), (1.0, 1.0)),
                   "tent": ((0.0, 0.0), (0.5, 1.0), (1.0, 0.0)),
                   "valley": ((0.0, 1.0), (0.5, 0.0), (1.0, 1.0))}


#: what a view draws: the field as a volume, the patch labels, or an isosurface of the field
MODES = ("field", "labels", "iso")

#: the smallest and largest sampling ``step`` (voxels)
STEP_RANGE = (0.01, 64.0)

#: a view spec file, at most (a view is a few kilobytes; more is not a view)
MAX_VIEW_BYTES = 1 << 20


def _parse_colormap(v, path):
    if isinstance(v, str):
        base = v[:-2] if v.endswith("_r") and v[:-2] in COLORMAP_PRESETS else v
        if base not in COLORMAP_PRESETS:
            _check_cmap_name(v, path)
        return v
    if isinstance(v, (list, tuple)):
        if len(v) < 2:
            raise _err(path, f"a list of colours needs at least 2, got {len(v)}")
        return tuple(parse_color(c, f"{path}[{i}]") for i, c in enumerate(v))
    raise _err(path, f"expected a preset name or a list of colours, got {_r(v)}")


def _parse_opacity(v, path):
    if isinstance(v, str):
        return _choice(v, path, tuple(OPACITY_PRESETS))
    if not isinstance(v, (list, tuple)) or len(v) < 2:
        raise _err(path, f"expected a preset ({', '.join(OPACITY_PRESETS)}) or at least 2 "
                   f"control points [[x, weight], ...], got {_r(v)}")
    pts = []
    for i, pt in enumerate(v):
        if not isinstance(pt, (list, tuple)) or len(pt) != 2:
            raise _err(f"{path}[{i}]", f"expected [x, weight], got {_r(pt)}")
        x = _number(pt[0], f"{path}[{i}][0]", lo=0.0, hi=1.0)
        w = _number(pt[1], f"{path}[{i}][1]", lo=0.0, hi=1.0)
        if pts and x < pts[-1][0]:
            raise _err(f"{path}[{i}][0]", f"x must not decrease ({x} after {pts[-1][0]})")
        pts.append((x, w))
    return tuple(pts)


def _parse_planes(v, path):
    if not isinstance(v, (list, tuple)):
        raise _err(path, f"expected a list of planes, got {_r(v)}")
    if len(v) > 3:
        raise _err(path, f"at most 3 section planes, got {len(v)}")
    return tuple(p if isinstance(p, Plane) else Plane.from_dict(p, path=f"{path}[{i}]")
                 for i, p in enumerate(v))


def _parse_size(v, path):
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise _err(path, f"expected [width, height] or null, got {_r(v)}")
    return tuple(_number(x, f"{path}[{i}]", lo=1, hi=16384, integer=True)
                 for i, x in enumerate(v))


def _node(cls):
    return staticmethod(lambda v, p: v if isinstance(v, cls) else cls.from_dict(v, path=p))


@dataclass(frozen=True, kw_only=True)
class ViewSpec(_Node):
    """Everything a renderer needs besides the store; see docs/view.md for every key.

    Attributes
    ----------
    version : int
        Spec version (:data:`SPEC_VERSION`).
    camera : Camera
    mode : {"field", "labels", "iso"}
        Show a field as a volume, the patch labels coloured by patch, or an
        isosurface of the field (``iso``), shaded.
    field : str or None
        The field shown; ``None``: the store's first field.
    colormap : str or tuple of (3,) float
        A preset (:data:`COLORMAP_PRESETS`, ``_r`` reverses), any ``cmap``
        catalog name, or a list of colours interpolated evenly.
    range : (2,) float or None
        Values mapped to the colormap's ends; ``None``: the store's global
        range of the field over all frames.  Its ends are within
        :data:`RANGE_LIMIT` and it is not narrower than single precision
        resolves (:func:`range_drawable`).
    opacity : str or tuple of (x, weight)
        Opacity weight over the range (x in [0, 1]): a preset
        (:data:`OPACITY_PRESETS`; default ``soft_ramp``, 0.1 at the low end to 1,
        so that the model shows where the field is low) or control points,
        linear between them.
    density : float or None
        Extinction per voxel at weight 1: a voxel of weight ``w`` has opacity
        ``1 - exp(-density * w)``.  ``None``: ``2 / mean chord`` of the model
        (in voxels), which lets one see through it.
    threshold : (2,) float or None
        Field view: only values in ``[low, high]`` are drawn (the transfer
        function's opacity is 0 at the table rows outside); ``None``: all.
    iso : IsoSurface
        The isosurface of ``mode: "iso"``: its value and opacity.
    step : float
        Sampling step along rays, in voxels (> 0).
    volume : bool
        Draw the volume (off: only slices).
    planes : tuple of Plane
        Up to three section planes.
    background : (3,) float
    shading : Shading
    labels : LabelStyle
    frame : int
        The stored frame of a still image.
    frames : FrameRange
        The frames an animation plays.
    fps : float
        Playback rate, frames per second, in :data:`FPS_RANGE`.
    loop : bool
    colorbar, time_label : bool
        Draw the colour bar and the time.
    size : (2,) int or None
        Image ``(width, height)`` in pixels; ``None``: the renderer's default.
    """

    version: int = SPEC_VERSION
    camera: Camera = Camera()
    mode: str = "field"
    field: str | None = None
    colormap: Any = "viridis"
    range: tuple[float, float] | None = None
    opacity: Any = "soft_ramp"
    density: float | None = None
    threshold: tuple[float, float] | None = None
    iso: IsoSurface = IsoSurface()
    step: float = 1.0
    volume: bool = True
    planes: tuple[Plane, ...] = ()
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shading: Shading = Shading()
    labels: LabelStyle = LabelStyle()
    frame: int = 0
    frames: FrameRange = FrameRange()
    fps: float = 10.0
    loop: bool = True
    colorbar: bool = True
    time_label: bool = True
    size: tuple[int, int] | None = None

    @staticmethod
    def _parse_version(v, p):
        v = _number(v, p, lo=1, integer=True)
        if v > SPEC_VERSION:
            raise _err(p, f"view spec version {v} is newer than this igavox reads "
                       f"({SPEC_VERSION})")
        return v

    _parse_camera = _node(Camera)
    _parse_mode = staticmethod(lambda v, p: _choice(v, p, MODES))
    _parse_field = staticmethod(_parse_field)
    _parse_colormap = staticmethod(_parse_colormap)
    _parse_range = staticmethod(_parse_range)
    _parse_opacity = staticmethod(_parse_opacity)
    _parse_density = staticmethod(lambda v, p: None if v is None else _number(v, p, lo=0.0))
    _parse_threshold = staticmethod(_parse_threshold)
    _parse_iso = _node(IsoSurface)
    _parse_step = staticmethod(lambda v, p: _number(v, p, lo=STEP_RANGE[0], hi=STEP_RANGE[1]))
    _parse_volume = staticmethod(_bool)
    _parse_planes = staticmethod(_parse_planes)
    _parse_background = staticmethod(parse_color)
    _parse_shading = _node(Shading)
    _parse_labels = _node(LabelStyle)
    _parse_frame = staticmethod(lambda v, p: _number(v, p, lo=0, integer=True))
    _parse_frames = _node(FrameRange)
    _parse_fps = staticmethod(lambda v, p: _number(v, p, lo=FPS_RANGE[0], hi=FPS_RANGE[1]))
    _parse_loop = staticmethod(_bool)
    _parse_colorbar = staticmethod(_bool)
    _parse_time_label = staticmethod(_bool)
    _parse_size = staticmethod(_parse_size)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: plain dicts, lists, numbers and strings (``version`` included)."""
        return super().to_dict()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, path: str = "") -> "ViewSpec":
        """Parse a dict; missing keys take their defaults.

        Raises
        ------
        IgavoxError
            An unknown key or a wrong value, naming its path (``planes[0].mode``).
        """
        return super().from_dict(d, path=path)

    def to_json(self, path=None, *, indent: int = 2) -> str:
        """The spec as JSON text; written to ``path`` (atomically) when given."""
        text = json.dumps(self.to_dict(), indent=indent) + "\n"
        if path is not None:
            path = os.fspath(path)
            tmp = os.path.join(os.path.dirname(path) or ".",
                               f".{os.path.basename(path)}.tmp-{os.getpid()}")
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        return text

    @classmethod
    def from_json(cls, text_or_path) -> "ViewSpec":
        """Parse JSON text, or read a ``.json`` file (errors name the file and the key).

        Raises
        ------
        IgavoxError
            The file cannot be read, is not UTF-8 or not strict JSON
            (:func:`parse_json`), or the spec is wrong (naming the key).
        """
        src = None
        text = text_or_path
        if isinstance(text_or_path, os.PathLike) or (
                isinstance(text_or_path, str) and not text_or_path.lstrip().startswith("{")):
            src = os.fspath(text_or_path)
            if os.path.exists(src) and not os.path.isfile(src):
                # a FIFO blocks, a device never ends
                raise IgavoxError(f"{_r(src)}: is not a regular file; give a view spec "
                                  "(.json) file")
            try:
                if os.path.getsize(src) > MAX_VIEW_BYTES:
                    raise IgavoxError(f"{_r(src)}: {os.path.getsize(src)} bytes; a view spec "
                                      f"is at most {MAX_VIEW_BYTES} bytes")
                with open(src, "rb") as fh:
                    text = fh.read()
            except OSError as exc:
                raise IgavoxError(f"{src}: cannot read the view spec ({exc.strerror})") \
                    from None
            except ValueError as exc:      # a NUL in the name
                raise IgavoxError(f"{_r(src)}: cannot read the view spec ({exc})") from None
        d = parse_json(text, src or "view spec")
        try:
            return cls.from_dict(d)
        except IgavoxError as exc:
            raise IgavoxError(f"{src}: {exc}" if src else str(exc)) from None

    def replace(self, **changes) -> "ViewSpec":
        """A copy with some keys changed (values validated as in :meth:`from_dict`)."""
        d = self.to_dict()
        for k, v in changes.items():
            d[k] = _plain(v)
        return ViewSpec.from_dict(d)

