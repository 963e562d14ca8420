"""Store metadata: frozen keyword-only dataclasses with to_dict/from_dict, and layout constants."""

from __future__ import annotations

import json
import math
import operator
from dataclasses import dataclass, field as dc_field
from typing import Any, Mapping, Sequence


from ..version import __version__
from .._json import json_default as _json_default
from ..errors import IgavoxError
from ..grid import VoxelGrid


__all__ = ["FieldSpec", "StoreSpec", "LAYOUT_VERSION", "ATTR_KEY", "FIELD_DTYPES",
           "LABEL_DTYPES", "LABELS_PATH", "labels_dtype_for"]

# 2: crc32c checksum on every chunk, chunk keys in each frame record (1 still opens)
LAYOUT_VERSION = 3
ATTR_KEY = "igavox"
FIELD_DTYPES = ("float32", "float16")
LABEL_DTYPES = ("uint16", "uint32")
LABELS_PATH = "labels/patches/0"   # an OME-NGFF label image (``labels`` is reserved)


def labels_dtype_for(n_patches: int) -> str:
    """``"uint16"`` when patch + 1 fits (``n_patches < 65535``), else ``"uint32"``."""
    return "uint16" if int(n_patches) < 65535 else "uint32"


#: the automatic pyramid stops once the longest side is at most this many voxels
COARSEST = 64


def auto_levels(shape) -> int:
    """Levels so that the coarsest has at most :data:`COARSEST` voxels on its longest side.

    The coarsest then has 33 to 64 voxels there (1 level when the grid is that small;
    the levels themselves: :mod:`igavox.store.pyramid`).
    """
    n, levels = max(int(s) for s in shape), 1
    while n > COARSEST:
        n, levels = -(-n // 2), levels + 1
    return levels


def _integer(value, what: str) -> int:
    """An integer (NumPy's too), not a bool or a float."""
    if isinstance(value, bool):
        raise IgavoxError(f"{what} must be an integer, not {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise IgavoxError(f"{what} must be an integer, not {value!r}") from None


def _jsonable(value, what: str):
    try:
        return json.loads(json.dumps(value, default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise IgavoxError(f"{what} cannot be stored as JSON ({exc})") from None


def _join(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def _ranges(idx: Sequence[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    out, idx = [], list(idx)
    while idx:
        j = 0
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        out.append(str(idx[0]) if j == 0 else f"{idx[0]}-{idx[j]}")
        idx = idx[j + 1:]
    return ", ".join(out)


@dataclass(frozen=True, kw_only=True)
class FieldSpec:
    """One stored scalar field.

    Attributes
    ----------
    name : str
        Array name (``fields/<name>``); no ``/``, not ``.``/``..``, no leading ``__``.
    units : str
    dtype : {"float32", "float16"}
    source_field : str
        The model field it comes from.
    quantity : str
        The derived quantity (``"value"``, ``"magnitude"``, ``"von_mises"``...).
    """

    name: str
    units: str = ""
    dtype: str = "float32"
    source_field: str = ""
    quantity: str = "value"

    def __post_init__(self):
        n = self.name
        if not isinstance(n, str) or not n or "/" in n or n in (".", "..") \
                or n.startswith("__"):
            raise IgavoxError(f"field name {n!r} cannot name a Zarr array (it must be "
                              "non-empty, without '/', not '.' or '..', not start with '__')")
        if self.dtype not in FIELD_DTYPES:
            raise IgavoxError(f"field {n!r}: dtype must be one of {', '.join(FIELD_DTYPES)}, "
                              f"not {self.dtype!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "units": self.units, "dtype": self.dtype,
                "source_field": self.source_field, "quantity": self.quantity}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FieldSpec":
        return cls(name=str(d["name"]), units=str(d.get("units", "")),
                   dtype=str(d.get("dtype", "float32")),
                   source_field=str(d.get("source_field", "")),
                   quantity=str(d.get("quantity", "value")))


@dataclass(frozen=True, kw_only=True)
class StoreSpec:
    """Everything that fixes a store's content; a resumed run must match it.

    Attributes
    ----------
    grid : VoxelGrid
    frame_indices : tuple of int
        Model frame of each stored frame (stored frame ``i`` is model frame
        ``frame_indices[i]``).
    times : tuple of float
        Time of each stored frame.
    fields : tuple of FieldSpec
    labels_dtype : {"uint16", "uint32"}
        See :func:`labels_dtype_for`.
    store_xi : bool
        Keep the ``(Z, Y, X, 3)`` parametric coordinates of every frame.
    store_flags : bool
        Keep the ``(Z, Y, X)`` uint8 inversion status of every frame (``voxelize``
        always does; stores written before it did keep them only with ``store_xi``).
    parameters : dict
        Every voxelization parameter (JSON; compared on resume).
    input_checksum : str
    igavox_version : str
        The version that created the store (default: this one; not compared).
    length_unit, time_unit : str
        Units of the grid and of ``times`` (for the OME axes; may be empty).
    levels : int or None
        Resolution levels of the labels and fields (1: no pyramid; ``None``:
        automatic, down to 33-64 voxels on the longest side; see
        :mod:`igavox.store.pyramid`).
    shards : {"auto", "frame", "none", "legacy"}
        Chunking of each frame: ``"frame"`` one shard per frame of inner
        ``chunks``-cubed chunks, ``"none"`` one chunk per frame, ``"auto"``
        shards frames of over 64 MiB; ``"legacy"`` (stores written before
        igavox recorded it): frames over 256 MiB as shards of z-slabs.
    chunks : int
        Edge of a shard's inner chunks in voxels (clipped to the grid).
    """

    grid: VoxelGrid
    frame_indices: tuple[int, ...]
    times: tuple[float, ...]
    fields: tuple[FieldSpec, ...] = ()
    labels_dtype: str = "uint16"
    store_xi: bool = False
    store_flags: bool = False
    parameters: Mapping[str, Any] = dc_field(default_factory=dict, hash=False)
    input_checksum: str = ""
    igavox_version: str = ""
    length_unit: str = ""
    time_unit: str = ""
    levels: int | None = 1
    shards: str = "auto"
    chunks: int = 128

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        if not isinstance(self.grid, VoxelGrid):
            raise IgavoxError(f"grid must be a VoxelGrid, not {type(self.grid).__name__}")
        g = VoxelGrid.from_dict(self.grid.to_dict())             # plain tuples of floats
        if len(g.shape) != 3 or len(g.origin) != 3 or g.ray_axis not in ("x", "y", "z"):
            raise IgavoxError(f"grid shape {g.shape} / origin {g.origin} / ray axis "
                              f"{g.ray_axis!r} is not a 3-d grid")
        if min(g.shape) < 1 or not 0 < g.spacing < math.inf \
                or not all(math.isfinite(o) for o in g.origin):
            raise IgavoxError(f"grid shape {g.shape} / spacing {g.spacing} / origin "
                              f"{g.origin} is empty or not finite")
        put("grid", g)
        put("frame_indices", tuple(int(i) for i in self.frame_indices))
        put("times", tuple(float(t) for t in self.times))
        put("fields", tuple(self.fields))
        put("parameters", _jsonable(dict(self.parameters), "the parameters"))
        put("igavox_version", self.igavox_version or __version__)
        T = len(self.frame_indices)
        if T < 1:
            raise IgavoxError("a store needs at least one frame")
        if len(self.times) != T:
            raise IgavoxError(f"{len(self.times)} times for {T} frames")
        if not all(math.isfinite(t) for t in self.times):
            raise IgavoxError("frame times must be finite")
        if min(self.frame_indices) < 0 or len(set(self.frame_indices)) != T:
            raise IgavoxError("frame indices must be distinct and non-negative")
        if not all(isinstance(f, FieldSpec) for f in self.fields):
            raise IgavoxError("fields must be FieldSpec instances")
        if len({f.name for f in self.fields}) != len(self.fields):
            raise IgavoxError("two fields have the same name")
        if self.labels_dtype not in LABEL_DTYPES:
            raise IgavoxError(f"labels dtype must be one of {', '.join(LABEL_DTYPES)}, "
                              f"not {self.labels_dtype!r}")
        put("store_xi", bool(self.store_xi))
        put("store_flags", bool(self.store_flags or self.store_xi))
        if self.levels is None:
            put("levels", auto_levels(g.shape))
        put("levels", _integer(self.levels, "levels"))
        put("chunks", _integer(self.chunks, "chunks"))
        if self.levels < 1:
            raise IgavoxError(f"levels must be a positive integer, not {self.levels!r}")
        if self.levels > 1 and -(-max(g.shape) // (1 << (self.levels - 2))) < 2:
            raise IgavoxError(f"{self.levels} levels: the grid {g.shape} has a single "
                              f"voxel already at level {self.levels - 2}")
        if self.shards not in SHARD_MODES:
            raise IgavoxError(f"shards must be one of {', '.join(SHARD_MODES)}, not "
                              f"{self.shards!r}")
        if not 8 <= self.chunks <= 1024:
            raise IgavoxError(f"chunks must be an integer from 8 to 1024, not {self.chunks!r}")

    @property
    def n_frames(self) -> int:
        return len(self.frame_indices)

    def to_dict(self) -> dict[str, Any]:
        return {"grid": self.grid.to_dict(), "frame_indices": list(self.frame_indices),
                "times": list(self.times), "fields": [f.to_dict() for f in self.fields],
                "labels_dtype": self.labels_dtype, "store_xi": self.store_xi,
                "store_flags": self.store_flags,
                "parameters": dict(self.parameters), "input_checksum": self.input_checksum,
                "igavox_version": self.igavox_version, "length_unit": self.length_unit,
                "time_unit": self.time_unit,
                # stores written before these keys read them as levels 1, shards "legacy"
                **({} if self.shards == "legacy" else {
                    "levels": self.levels, "shards": self.shards, "chunks": self.chunks})}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "StoreSpec":
        try:
            return cls(grid=VoxelGrid.from_dict(d["grid"]),
                       frame_indices=tuple(d["frame_indices"]), times=tuple(d["times"]),
                       fields=tuple(FieldSpec.from_dict(f) for f in d.get("fields", ())),
                       labels_dtype=str(d.get("labels_dtype", "uint16")),
                       store_xi=bool(d.get("store_xi", False)),
                       store_flags=bool(d.get("store_flags", d.get("store_xi", False))),
                       parameters=dict(d.get("parameters", {})),
                       input_checksum=str(d.get("input_checksum", "")),
                       igavox_version=str(d.get("igavox_version", "")),
                       length_unit=str(d.get("length_unit", "")),
                       time_unit=str(d.get("time_unit", "")),
                       levels=d.get("levels", 1), shards=d.get("shards", "legacy"),
                       chunks=d.get("chunks", 128))
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise IgavoxError(f"malformed store spec ({type(exc).__name__}: {exc})") from None

    def differences(self, other: "StoreSpec") -> list[str]:
        """What differs from ``other``, as phrases ``"a different grid (...)"``."""
        def pair(what, a, b):
            return f"{what}: stored {a}, requested {b}"

        out = []
        g, h = self.grid, other.grid
        gd = [pair(k, _plain(getattr(g, k)), _plain(getattr(h, k)))
              for k in ("shape", "spacing", "origin", "ray_axis")
              if getattr(g, k) != getattr(h, k)]
        if gd:
            out.append(f"a different grid ({'; '.join(gd)})")
        if self.frame_indices != other.frame_indices:
            out.append(f"different frames (stored {_ranges(self.frame_indices)}, "
                       f"requested {_ranges(other.frame_indices)})")
        elif self.times != other.times:
            k = next((j for j, (a, b) in enumerate(zip(self.times, other.times)) if a != b), 0)
            out.append(f"different frame times (frame {k}: stored {self.times[k]!r}, "
                       f"requested {other.times[k]!r})")
        if self.fields != other.fields:
            fa = {f.name: f.to_dict() for f in self.fields}
            fb = {f.name: f.to_dict() for f in other.fields}
            if list(fa) != list(fb):
                out.append(f"different fields (stored {list(fa)}, requested {list(fb)})")
            else:
                out.append("different fields (" + "; ".join(
                    f"{n} {k}: stored {fa[n][k]!r}, requested {fb[n][k]!r}"
                    for n in fa for k in fa[n] if fa[n][k] != fb[n][k]) + ")")
        for key, what in (("labels_dtype", "labels dtype"), ("store_xi", "xi setting"),
                          ("length_unit", "length unit"), ("time_unit", "time unit"),
                          ("levels", "number of levels"), ("shards", "sharding"),
                          ("chunks", "shard chunk size")):
            a, b = getattr(self, key), getattr(other, key)
            if a != b:
                out.append(f"a different {what} (stored {a!r}, requested {b!r})")
        pa, pb = self.parameters, other.parameters
        keys = [k for k in sorted(set(pa) | set(pb)) if k not in RESUME_NEUTRAL_PARAMETERS
                and pa.get(k, "<absent>") != pb.get(k, "<absent>")]
        if keys:
            out.append("different parameters (" + "; ".join(
                pair(k, json.dumps(pa.get(k, "<absent>")), json.dumps(pb.get(k, "<absent>")))
                for k in keys[:6]) + ("; ..." if len(keys) > 6 else "") + ")")
        if self.input_checksum != other.input_checksum:
            out.append(f"a different input (checksum: stored {self.input_checksum!r}, "
                       f"requested {other.input_checksum!r})")
        return out


#: parameters that may differ when a store is resumed: the backend changes no value
#: beyond float rounding (a run started on a GPU may finish on the CPU); the input's
#: recorded source is where it was found (the input checksum says whether it is the same)
RESUME_NEUTRAL_PARAMETERS = ("backend", "source")
#: how frames are chunked (see StoreSpec.shards)
SHARD_MODES = ("auto", "frame", "none", "legacy")


# ---------------------------------------------------------------- layout
