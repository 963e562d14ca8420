"""The values a view spec's keys take: limits, checks, colours and strict JSON.

Each check raises :class:`~igavox.errors.IgavoxError` naming the key path
(``camera.fov``); :mod:`.spec` builds the spec's tree from them.  The limits
keep every accepted view drawable: the WebGL viewer computes in single
precision, so coordinates, scales and colour ranges are bounded where its
numbers would overflow or lose all resolution.
"""

from __future__ import annotations

import json
import math
import reprlib
from typing import Any, Mapping

from ..errors import IgavoxError

__all__ = ["FOV_RANGE", "FPS_RANGE", "COORD_LIMIT", "SCALE_RANGE", "RANGE_LIMIT",
           "RANGE_MIN_WIDTH", "RANGE_MIN_RELATIVE", "INT_LIMIT", "JSON_DEPTH", "AXES",
           "parse_json", "parse_color", "range_drawable"]

#: axis name -> unit normal (a plane's ``normal`` may be given by name)
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0),
        "-x": (-1.0, 0.0, 0.0), "-y": (0.0, -1.0, 0.0), "-z": (0.0, 0.0, -1.0)}

#: the narrowest and widest perspective field of view (degrees); below 0.1 degrees the
#: camera framing the model stands thousands of model sizes away, where the viewer's
#: single-precision ray positions lose the voxels
FOV_RANGE = (0.1, 179.0)
#: the slowest and fastest playback (frames per second)
FPS_RANGE = (0.01, 1000.0)
#: the largest magnitude of a coordinate (camera, plane points, world units): the
#: viewer computes in single precision, whose squares must stay finite
COORD_LIMIT = 1e15
#: the smallest and largest orthographic half height (world units)
SCALE_RANGE = (1e-12, 1e15)
#: the largest magnitude of a colour range's ends, and the narrowest range relative
#: to its largest end: the viewer maps values to colours in single precision
RANGE_LIMIT = 1e30
RANGE_MIN_WIDTH = 1e-30
RANGE_MIN_RELATIVE = 1e-9
#: the largest integer a key takes (frames, patch indices)
INT_LIMIT = 2 ** 31 - 1
#: the deepest nesting of JSON arrays and objects read (a view spec needs 4)
JSON_DEPTH = 32
#: the most digits of a JSON integer read
_JSON_DIGITS = 400

_short = reprlib.Repr()
_short.maxstring = _short.maxother = 60
_short.maxlist = _short.maxtuple = _short.maxdict = 6
_short.maxlevel = 3


def _err(path: str, msg: str) -> IgavoxError:
    return IgavoxError(f"{path}: {msg}")


def _r(v) -> str:
    """A value for an error message: short, whatever a client sent."""
    return _short.repr(v)


class _Refused(ValueError):
    """A JSON token that is refused (a non-finite number, an absurdly long integer)."""


def _refuse_constant(name):
    raise _Refused(f"{name} is not a JSON number (non-finite numbers are refused)")


def _finite_float(text):
    v = float(text)
    if not math.isfinite(v):
        raise _Refused(f"{text[:40]} is out of the range of a double")
    return v


def _bounded_int(text):
    if len(text) > _JSON_DIGITS:
        raise _Refused(f"an integer of {len(text)} digits is refused")
    return int(text)


def _depth_ok(obj, limit: int) -> bool:
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            o = o.values()
        elif not isinstance(o, list):
            continue
        if d > limit:
            return False
        stack.extend((v, d + 1) for v in o if isinstance(v, (dict, list)))
    return True


def parse_json(text, what: str = "view spec") -> Any:
    """Strict JSON: UTF-8, finite numbers only, nested at most :data:`JSON_DEPTH` deep.

    Parameters
    ----------
    text : str or bytes
    what : str
        What the text is, for the messages (a file name, ``"body"``).

    Raises
    ------
    IgavoxError
        ``"<what>: not UTF-8 text ..."``, ``"<what>: not valid JSON (...)"``, or
        ``"<what>: not valid JSON: NaN is not a JSON number ..."`` (also
        ``Infinity``, numbers overflowing a double, integers of hundreds of
        digits, nesting deeper than :data:`JSON_DEPTH`).
    """
    if isinstance(text, (bytes, bytearray, memoryview)):
        raw = bytes(text)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise IgavoxError(f"{what}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                              f"offset {exc.start})") from None
    try:
        obj = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float,
                         parse_int=_bounded_int)
    except _Refused as exc:
        raise IgavoxError(f"{what}: not valid JSON: {exc}") from None
    except json.JSONDecodeError as exc:
        raise IgavoxError(f"{what}: not valid JSON ({exc})") from None
    except RecursionError:
        obj = None
        depth_ok = False
    else:
        depth_ok = _depth_ok(obj, JSON_DEPTH)
    if not depth_ok:
        raise IgavoxError(f"{what}: not valid JSON: arrays and objects nested deeper than "
                          f"{JSON_DEPTH} levels are refused")
    return obj


# ------------------------------------------------------------------ value checks
def _number(v, path, *, lo=None, hi=None, lo_open=False, integer=False, mag=None) -> float:
    kind = "an integer" if integer else "a number"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(path, f"expected {kind}, got {_r(v)}")
    try:
        f = float(v)
    except OverflowError:          # an int beyond a double
        raise _err(path, "expected a finite number, got an integer too large for a "
                   "double") from None
    if not math.isfinite(f):
        raise _err(path, f"expected a finite number, got {f!r}")
    if integer:
        if not f.is_integer():
            raise _err(path, f"expected an integer, got {_r(v)}")
        if abs(f) > INT_LIMIT:
            raise _err(path, f"must be at most {INT_LIMIT} in magnitude, got {f:g}")
        v = int(v)
    else:
        v = f
    if mag is not None and abs(v) > mag:
        raise _err(path, f"must be within -{mag:g} .. {mag:g}, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise _err(path, f"must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise _err(path, f"must be <= {hi}, got {v!r}")
    return v


def _bool(v, path) -> bool:
    if not isinstance(v, bool):
        raise _err(path, f"expected true or false, got {_r(v)}")
    return v


def _choice(v, path, options) -> str:
    if not isinstance(v, str) or v not in options:
        raise _err(path, f"must be one of {', '.join(map(repr, options))}, got {_r(v)}")
    return v


def _vec3(v, path, *, unit=False) -> tuple[float, float, float]:
    if isinstance(v, str) and unit and v in AXES:
        return AXES[v]
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        extra = " or one of 'x', 'y', 'z', '-x', '-y', '-z'" if unit else ""
        raise _err(path, f"expected 3 numbers [x, y, z]{extra}, got {_r(v)}")
    out = tuple(_number(c, f"{path}[{i}]", mag=None if unit else COORD_LIMIT)
                for i, c in enumerate(v))
    if unit:
        n = math.hypot(*out)           # no overflow for huge components
        if n < 1e-12:
            raise _err(path, "must not be the zero vector")
        # a vector already of unit length is kept: normalizing again could move it
        # by a rounding step, and a spec must read back equal to itself
        if abs(n - 1.0) > 1e-12:
            out = tuple(c / n for c in out)
    return out


def parse_color(v, path: str = "color") -> tuple[float, float, float]:
    """A colour as ``(r, g, b)`` floats in [0, 1].

    Accepts ``[r, g, b]`` floats in [0, 1], ``"#rrggbb"`` / ``"#rgb"`` or a CSS
    colour name (parsed by ``cmap``).
    """
    if isinstance(v, (list, tuple)):
        if len(v) != 3:
            raise _err(path, f"expected [r, g, b] with each in [0, 1], got {_r(v)}")
        return tuple(_number(c, f"{path}[{i}]", lo=0.0, hi=1.0) for i, c in enumerate(v))
    if isinstance(v, str):
        from cmap import Color
        bad = _err(path, f"{_r(v)} is not a colour (use '#rrggbb', a CSS name or "
                   "[r, g, b] in [0, 1])")
        try:
            rgba = Color(v).rgba
            rgb = tuple(float(c) for c in rgba[:3])
        except Exception:   # cmap raises several kinds for text that is no colour
            raise bad from None
        if not all(0.0 <= c <= 1.0 for c in rgb):     # NaN fails too
            raise bad
        return rgb
    raise _err(path, f"expected a colour ('#rrggbb', a CSS name or [r, g, b]), got {_r(v)}")


def _mapping(d, path) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise _err(path, f"expected an object, got {type(d).__name__} {_r(d)}")
    return d


def range_drawable(lo: float, hi: float) -> bool:
    """Whether ``[lo, hi]`` can be a view's colour range (see :data:`RANGE_LIMIT`)."""
    return (math.isfinite(lo) and math.isfinite(hi) and max(abs(lo), abs(hi)) <= RANGE_LIMIT
            and hi - lo >= max(RANGE_MIN_WIDTH, RANGE_MIN_RELATIVE * max(abs(lo), abs(hi))))
