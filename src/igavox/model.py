"""The in-memory multipatch volume model that every igavox stage consumes.

A :class:`Model` is a fixed topology (:class:`Patch` objects: degrees, knot
vectors, weights) plus ``T`` frames of control point positions and named
:class:`Field` objects.  Frames are held by a *frame source*: anything with
``len()`` and ``source[t] -> (N, ...) array``; a NumPy array ``(T, N, 3)``
is one, an HDF5 dataset is another (it reads one frame at a time), and the
file-sequence readers provide their own lazy sources.

Control points of all patches are concatenated in patch order; inside a patch
point ``(i, j, k)`` (u, v, w indices) sits at flat offset
``i * nv * nw + j * nw + k`` (C order of the ``(nu, nv, nw)`` grid).  Bézier
elements are numbered the same way: patch order, then element ``(a, b, c)`` in
C order of the patch's ``(eu, ev, ew)`` element grid.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from .errors import ModelError, where
from .spline.basis import unique_spans

__all__ = ["Patch", "Field", "Model", "FrameSource", "model_checksum", "FIELD_KINDS",
           "FIELD_LOCATIONS", "TENSOR_COMPONENTS", "VECTOR_COMPONENTS"]

FIELD_KINDS = {"scalar": 1, "vector": 3, "tensor": 6}
FIELD_LOCATIONS = ("control_points", "gauss_points")
VECTOR_COMPONENTS = ("x", "y", "z")
#: Symmetric tensors are stored with six Voigt components in this order.
TENSOR_COMPONENTS = ("xx", "yy", "zz", "yz", "xz", "xy")
MAX_DEGREE = 10


class FrameSource(Protocol):
    """Per-frame array provider: ``len(src)`` frames, ``src[t]`` one frame."""

    def __len__(self) -> int: ...

    def __getitem__(self, t: int) -> np.ndarray: ...


@dataclass(frozen=True, kw_only=True, eq=False)
class Patch:
    """Topology of one tensor-product B-spline or NURBS volume.

    Parameters
    ----------
    degrees : (3,) int
        Polynomial degrees in u, v, w.
    knots : tuple of three (n_d + p_d + 1,) float64
        Open knot vectors; interior knots may repeat.
    weights : (nu, nv, nw) float64 or None
        Positive NURBS weights; ``None`` for a polynomial B-spline.
    name : str
        Free label (for messages and ``info``).
    """

    degrees: tuple[int, int, int]
    knots: tuple[np.ndarray, np.ndarray, np.ndarray]
    weights: np.ndarray | None = None
    name: str = ""

    @property
    def shape(self) -> tuple[int, int, int]:
        """Control point grid ``(nu, nv, nw)``."""
        return tuple(len(k) - p - 1 for k, p in zip(self.knots, self.degrees))

    @property
    def n_control_points(self) -> int:
        nu, nv, nw = self.shape
        return nu * nv * nw

    @property
    def rational(self) -> bool:
        return self.weights is not None

    @property
    def element_spans(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Non-empty knot span indices per direction (one per element)."""
        return tuple(unique_spans(k, p) for k, p in zip(self.knots, self.degrees))

    @property
    def element_shape(self) -> tuple[int, int, int]:
        return tuple(len(s) for s in self.element_spans)

    @property
    def n_elements(self) -> int:
        eu, ev, ew = self.element_shape
        return eu * ev * ew

    @property
    def n_faces(self) -> int:
        """Bézier faces on the six boundary sides of the patch."""
        eu, ev, ew = self.element_shape
        return 2 * (ev * ew + eu * ew + eu * ev)

    def same_topology(self, other: "Patch") -> bool:
        if self.degrees != other.degrees or self.shape != other.shape:
            return False
        if not all(np.array_equal(a, b) for a, b in zip(self.knots, other.knots)):
            return False
        if (self.weights is None) != (other.weights is None):
            return False
        return self.weights is None or np.array_equal(self.weights, other.weights)

    def to_dict(self) -> dict[str, Any]:
        d = {"degrees": list(self.degrees),
             "knots": [np.asarray(k).tolist() for k in self.knots],
             "name": self.name}
        if self.weights is not None:
            d["weights"] = np.asarray(self.weights).tolist()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Patch":
        w = d.get("weights")
        return cls(degrees=tuple(int(p) for p in d["degrees"]),
                   knots=tuple(np.asarray(k, dtype=np.float64) for k in d["knots"]),
                   weights=None if w is None else np.asarray(w, dtype=np.float64),
                   name=str(d.get("name", "")))


@dataclass(frozen=True, kw_only=True, eq=False)
class Field:
    """A named result field, one value array per frame.

    Parameters
    ----------
    name : str
    kind : {"scalar", "vector", "tensor"}
        ``tensor`` means a symmetric 3x3 tensor stored with the six Voigt
        components :data:`TENSOR_COMPONENTS`.
    location : {"control_points", "gauss_points"}
        ``control_points``: a spline field on the geometry basis, values
        ``(T, N_cp, C)``.  ``gauss_points``: values at a tensor grid of points of
        every Bézier element, ``(T, N_elements, G, C)`` with
        ``G = len(gu) * len(gv) * len(gw)`` in C order of ``(gu, gv, gw)``.
    values : frame source
        ``values[t]`` is ``(N_cp, C)`` or ``(N_elements, G, C)``.
    units : str
    gauss_points : tuple of three (g_d,) float64, optional
        Element-local parametric positions in [0, 1] per direction, for
        ``gauss_points`` fields.
    """

    name: str
    kind: str
    location: str
    values: Any
    units: str = ""
    gauss_points: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def n_components(self) -> int:
        return FIELD_KINDS[self.kind]

    @property
    def component_names(self) -> tuple[str, ...]:
        return {"scalar": ("",), "vector": VECTOR_COMPONENTS,
                "tensor": TENSOR_COMPONENTS}[self.kind]

    def frame(self, t: int) -> np.ndarray:
        """Values of frame ``t`` as float64 with the component axis last."""
        a = np.asarray(self.values[t], dtype=np.float64)
        if self.location == "control_points" and a.ndim == 1:
            a = a[:, None]
        if self.location == "gauss_points" and a.ndim == 2:
            a = a[:, :, None]
        return a


def _as_frames(arr_or_source, what: str, source: str):
    if isinstance(arr_or_source, (list, tuple)):
        try:
            arr_or_source = np.asarray(arr_or_source, dtype=np.float64)
        except (ValueError, TypeError) as exc:
            raise ModelError(f"{source}: {what}: not a numeric array ({exc})") from None
    if not hasattr(arr_or_source, "__getitem__") or not hasattr(arr_or_source, "__len__"):
        raise ModelError(f"{source}: {what}: expected an array or frame source")
    return arr_or_source


class Model:
    """A multipatch volume over time.

    Parameters
    ----------
    patches : sequence of Patch
    control_points : (T, N, 3) float64 array or frame source
        ``N`` is the sum of the patches' control point counts.  A single frame
        ``(N, 3)`` is accepted and becomes ``T = 1``.
    times : (T,) float64, optional
        Frame times; ``0, 1, ..., T-1`` by default.
    fields : sequence of Field, optional
    source : str
        Where the model came from; prefixes every error message.
    validate : bool
        Run :meth:`validate` (topology, first and last frame, field shapes).
    metadata : dict, optional
        Free-form provenance (reader name, units of length, ...).

    Examples
    --------
    >>> import numpy as np, igavox
    >>> k = np.array([0, 0, 1, 1.0])
    >>> g = np.stack(np.meshgrid([0, 1.], [0, 1.], [0, 1.], indexing="ij"), -1)
    >>> m = igavox.Model(patches=[igavox.Patch(degrees=(1, 1, 1), knots=(k, k, k))],
    ...                  control_points=g.reshape(1, -1, 3))
    >>> m.n_frames, m.n_control_points
    (1, 8)
    """

    def __init__(self, *, patches: Sequence[Patch], control_points, times=None,
                 fields: Sequence[Field] = (), source: str = "model",
                 validate: bool = True, metadata: Mapping[str, Any] | None = None):
        self.source = str(source)
        self.patches = tuple(patches)
        cps = _as_frames(control_points, "control points", self.source)
        if isinstance(cps, np.ndarray) and cps.ndim == 2:
            cps = cps[None]
        self.frames = cps
        n_frames = len(cps)
        if times is None:
            times = np.arange(n_frames, dtype=np.float64)
        self.times = np.asarray(times, dtype=np.float64).reshape(-1)
        self.fields = {f.name: f for f in fields}
        if len(self.fields) != len(tuple(fields)):
            raise ModelError(f"{self.source}: two fields share one name")
        self.metadata = dict(metadata or {})
        offsets = np.cumsum([0] + [p.n_control_points for p in self.patches])
        self.cp_offsets = offsets.astype(np.int64)
        eoff = np.cumsum([0] + [p.n_elements for p in self.patches])
        self.element_offsets = eoff.astype(np.int64)
        if validate:
            self.validate()

    # ------------------------------------------------------------------ sizes
    @property
    def n_frames(self) -> int:
        return len(self.frames)

    @property
    def n_patches(self) -> int:
        return len(self.patches)

    @property
    def n_control_points(self) -> int:
        return int(self.cp_offsets[-1])

    @property
    def n_elements(self) -> int:
        return int(self.element_offsets[-1])

    @property
    def n_faces(self) -> int:
        return sum(p.n_faces for p in self.patches)

    @property
    def rational(self) -> bool:
        return any(p.rational for p in self.patches)

    # ----------------------------------------------------------------- access
    def control_points(self, frame: int = 0) -> np.ndarray:
        """All control points of one frame.

        Returns
        -------
        points : (N, 3) float64
        """
        if not -self.n_frames <= frame < self.n_frames:
            raise IndexError(f"{self.source}: frame {frame} out of range "
                             f"(model has {self.n_frames} frames)")
        pts = np.asarray(self.frames[frame], dtype=np.float64)
        if pts.shape != (self.n_control_points, 3):
            raise ModelError(f"{where(self.source, frame=frame)}: control points have "
                             f"shape {pts.shape}, expected ({self.n_control_points}, 3)")
        return pts

    def patch_points(self, points: np.ndarray, patch: int) -> np.ndarray:
        """Slice one patch's ``(nu, nv, nw, 3)`` grid out of a frame's points."""
        a, b = self.cp_offsets[patch], self.cp_offsets[patch + 1]
        return points[a:b].reshape(*self.patches[patch].shape, -1)

    def weights_flat(self) -> np.ndarray:
        """Weights of every control point, 1 for polynomial patches: (N,) float64."""
        if not hasattr(self, "_weights_flat"):
            w = [np.ones(p.n_control_points) if p.weights is None
                 else np.asarray(p.weights, dtype=np.float64).reshape(-1)
                 for p in self.patches]
            self._weights_flat = np.concatenate(w) if w else np.zeros(0)
        return self._weights_flat

    # ------------------------------------------------------------- validation
    def validate(self, *, all_frames: bool = False) -> None:
        """Reject inconsistent input with a :class:`ModelError` naming the place.

        Checks knot vectors, degrees, weights, control point counts, the
        control points of the first and last frame (all frames with
        ``all_frames=True``), frame times and field shapes.
        """
        src = self.source
        if not self.patches:
            raise ModelError(f"{src}: model has no patches")
        for i, p in enumerate(self.patches):
            _validate_patch(p, where(src, patch=i))
        if self.n_frames < 1:
            raise ModelError(f"{src}: model has no frames")
        if self.times.shape != (self.n_frames,):
            raise ModelError(f"{src}: {self.times.size} frame times for "
                             f"{self.n_frames} frames")
        if not np.all(np.isfinite(self.times)):
            raise ModelError(f"{src}: frame times contain NaN or inf")
        if np.any(np.diff(self.times) <= 0):
            raise ModelError(f"{src}: frame times are not increasing")
        frames = range(self.n_frames) if all_frames else sorted({0, self.n_frames - 1})
        for t in frames:
            self.check_frame(t)
        for f in self.fields.values():
            self._validate_field(f, frames)

    def check_frame(self, t: int) -> np.ndarray:
        """Validate and return the control points of frame ``t``."""
        pts = self.control_points(t)
        if np.isfinite(pts.sum()):  # one cheap pass; locate the culprit only on failure
            return pts
        bad = ~np.isfinite(pts).all(axis=1)
        if bad.any():
            cp = int(np.argmax(bad))
            patch = int(np.searchsorted(self.cp_offsets, cp, side="right") - 1)
            raise ModelError(f"{where(self.source, frame=t, patch=patch)}: control point "
                             f"{cp - self.cp_offsets[patch]} is NaN or inf")
        return pts

    def _validate_field(self, f: Field, frames) -> None:
        loc = where(self.source, field=f.name)
        if f.kind not in FIELD_KINDS:
            raise ModelError(f"{loc}: kind {f.kind!r} is not one of {sorted(FIELD_KINDS)}")
        if f.location not in FIELD_LOCATIONS:
            raise ModelError(f"{loc}: location {f.location!r} is not one of {FIELD_LOCATIONS}")
        if len(f.values) != self.n_frames:
            raise ModelError(f"{loc}: {len(f.values)} frames of values for a model "
                             f"with {self.n_frames} frames")
        c = f.n_components
        if f.location == "control_points":
            expect = (self.n_control_points, c)
        else:
            if f.gauss_points is None or len(f.gauss_points) != 3:
                raise ModelError(f"{loc}: Gauss-point field needs three 1-D arrays "
                                 "of element-local positions")
            for d, g in enumerate(f.gauss_points):
                g = np.asarray(g)
                if g.ndim != 1 or g.size < 1 or not np.all((g >= 0) & (g <= 1)):
                    raise ModelError(f"{loc}: Gauss positions in direction {d} must be "
                                     "a non-empty 1-D array in [0, 1]")
                if np.any(np.diff(g) <= 0):
                    raise ModelError(f"{loc}: Gauss positions in direction {d} are "
                                     "not increasing")
            n_g = int(np.prod([len(g) for g in f.gauss_points]))
            expect = (self.n_elements, n_g, c)
        for t in frames:
            a = f.frame(t)
            if a.shape != expect:
                raise ModelError(f"{where(self.source, frame=t, field=f.name)}: values "
                                 f"have shape {a.shape}, expected {expect}")
            if not np.all(np.isfinite(a)):
                raise ModelError(f"{where(self.source, frame=t, field=f.name)}: values "
                                 "contain NaN or inf")

    # ------------------------------------------------------------------ misc
    def with_fields(self, fields: Sequence[Field]) -> "Model":
        """A model sharing topology and frames, with ``fields`` added."""
        return Model(patches=self.patches, control_points=self.frames, times=self.times,
                     fields=list(self.fields.values()) + list(fields), source=self.source,
                     metadata=self.metadata)

    def __repr__(self) -> str:
        return (f"Model({self.source!r}: {self.n_patches} patches, "
                f"{self.n_control_points} control points, {self.n_elements} elements, "
                f"{self.n_frames} frames, fields={list(self.fields)})")


def _validate_patch(p: Patch, loc: str) -> None:
    if len(p.degrees) != 3 or len(p.knots) != 3:
        raise ModelError(f"{loc}: a volume patch needs 3 degrees and 3 knot vectors")
    for d, (deg, kv) in enumerate(zip(p.degrees, p.knots)):
        axis = "uvw"[d]
        if int(deg) != deg or not 1 <= deg <= MAX_DEGREE:
            raise ModelError(f"{loc}: degree in {axis} is {deg}, expected an integer "
                             f"from 1 to {MAX_DEGREE}")
        kv = np.asarray(kv, dtype=np.float64)
        if kv.ndim != 1:
            raise ModelError(f"{loc}: knot vector in {axis} is not 1-D")
        if not np.all(np.isfinite(kv)):
            raise ModelError(f"{loc}: knot vector in {axis} contains NaN or inf")
        if kv.size < 2 * (deg + 1):
            raise ModelError(f"{loc}: knot vector in {axis} has {kv.size} knots, "
                             f"degree {deg} needs at least {2 * (deg + 1)}")
        if np.any(np.diff(kv) < 0):
            i = int(np.argmax(np.diff(kv) < 0))
            raise ModelError(f"{loc}: knot vector in {axis} is not non-decreasing "
                             f"(knot {i + 1} = {kv[i + 1]} < knot {i} = {kv[i]})")
        if kv[deg] == kv[-deg - 1]:
            raise ModelError(f"{loc}: knot vector in {axis} has an empty domain")
        if np.any(kv[: deg + 1] != kv[0]) or np.any(kv[-deg - 1:] != kv[-1]):
            raise ModelError(f"{loc}: knot vector in {axis} is not open (clamped): "
                             f"the first and last {deg + 1} knots must repeat")
        _, counts = np.unique(kv[deg + 1: -deg - 1], return_counts=True)
        if counts.size and counts.max() > deg:
            raise ModelError(f"{loc}: knot vector in {axis} has an interior knot "
                             f"repeated {counts.max()} times (degree {deg} allows {deg})")
    if p.weights is not None:
        w = np.asarray(p.weights, dtype=np.float64)
        if w.shape != p.shape:
            raise ModelError(f"{loc}: {w.size} weights with shape {w.shape}, expected "
                             f"{p.shape} from the knot vectors")
        if not np.all(np.isfinite(w)):
            raise ModelError(f"{loc}: weights contain NaN or inf")
        if np.any(w <= 0):
            raise ModelError(f"{loc}: weight {w.min():g} is not positive "
                             f"(control point {int(np.argmin(w.reshape(-1)))})")


def model_checksum(model) -> str:
    """SHA-256 of the input: its files when the reader names them, a demo's recipe, else
    its arrays (every frame)."""
    h = hashlib.sha256()
    meta = model.metadata
    if str(model.source).startswith("demo:") and "demo" in meta:
        # a built-in demo is a deterministic function of its recipe and the code: hash
        # those (computing every frame of the aorta just to hash it takes 2 s)
        from .version import __version__
        recipe = {"demo": meta["demo"], "options": meta.get("options", {}),
                  "igavox": __version__}
        h.update(json.dumps(recipe, sort_keys=True, default=repr).encode())
        return "sha256:" + h.hexdigest()
    files = meta.get("files")
    if files:
        for f in files:
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
        return "sha256:" + h.hexdigest()
    for p in model.patches:
        h.update(np.asarray(p.degrees, np.int64).tobytes())
        for k in p.knots:
            h.update(np.asarray(k, np.float64).tobytes())
        if p.weights is not None:
            h.update(np.asarray(p.weights, np.float64).tobytes())
    h.update(np.asarray(model.times, np.float64).tobytes())
    # every frame: a resumed run must not mix frames of two different inputs
    for t in range(model.n_frames):
        h.update(np.ascontiguousarray(model.control_points(t)).data)
    for name, f in sorted(model.fields.items()):
        h.update(name.encode())
        for t in range(model.n_frames):
            h.update(np.ascontiguousarray(f.frame(t)).data)
    return "sha256:" + h.hexdigest()
