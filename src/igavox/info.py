"""What ``igavox info`` reports: sizes, fields, bounding box, volumes, folds.

:func:`summarize` walks the frames once: each frame is extracted to Bézier
elements and faces (one sparse product), then the volume (boundary flux),
the bounding box (boundary face nets) and the det J samples (element corners
and Gauss points) are taken from the extracted nets.  Only one frame is held
at a time, so it runs on models of any length.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field as dc_field
from typing import Any, Callable

import numpy as np
from numba import njit, prange

from .derived import QUANTITIES, derive
from .spline import quadrature as quad
from .spline.extraction import BezierMesh, faces_bounds

__all__ = ["ModelSummary", "FieldSummary", "summarize", "format_summary"]


@dataclass(frozen=True, kw_only=True)
class FieldSummary:
    """Range of one field over all frames (of its stored values)."""

    name: str
    kind: str
    location: str
    units: str
    components: list[str]
    minimum: list[float]
    maximum: list[float]
    #: derived quantity -> [min, max] at the stored points (control or Gauss points)
    derived: dict[str, list[float]] = dc_field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class ModelSummary:
    """Everything ``igavox info`` prints; ``to_dict`` gives the ``--json`` form."""

    source: str
    n_patches: int
    degrees: dict[str, int]
    rational_patches: int
    n_control_points: int
    n_elements: int
    n_faces: int
    n_frames: int
    times: list[float]
    fields: list[FieldSummary]
    bounding_box: list[list[float]]
    volumes: list[float]
    folded_patches: list[int]
    folded_frames: dict[int, list[int]]
    left_handed_patches: list[int]
    degenerate_elements: list[int]
    jacobian_range: list[float]
    timings: dict[str, float]
    metadata: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["folded_frames"] = {str(k): v for k, v in self.folded_frames.items()}
        return d

    @property
    def folded(self) -> bool:
        return bool(self.folded_patches)


@njit(parallel=True, cache=True)
def _column_ranges(v, lo, hi, mag):
    """Per column min/max and the range of the row norm (magnitude), one pass.

    ``mag`` gets ``[min, max]`` of ``sqrt(sum v^2)`` with off-diagonal columns
    (3..5 of a Voigt tensor) counted twice when ``v`` has 6 columns.
    """
    n, C = v.shape
    n_chunks = (n + 4095) // 4096
    part = np.empty((n_chunks, 2 * C + 2))
    for k in prange(n_chunks):
        for c in range(C):
            part[k, c] = np.inf
            part[k, C + c] = -np.inf
        part[k, 2 * C] = np.inf
        part[k, 2 * C + 1] = -np.inf
        for i in range(k * 4096, min(n, k * 4096 + 4096)):
            s = 0.0
            for c in range(C):
                x = v[i, c]
                part[k, c] = min(part[k, c], x)
                part[k, C + c] = max(part[k, C + c], x)
                s += x * x * (2.0 if (C == 6 and c >= 3) else 1.0)
            m = np.sqrt(s)
            part[k, 2 * C] = min(part[k, 2 * C], m)
            part[k, 2 * C + 1] = max(part[k, 2 * C + 1], m)
    for c in range(C):
        lo[c] = min(lo[c], part[:, c].min())
        hi[c] = max(hi[c], part[:, C + c].max())
    mag[0] = min(mag[0], part[:, 2 * C].min())
    mag[1] = max(mag[1], part[:, 2 * C + 1].max())


class _FieldRange:
    """Running range of one field (and its derived quantities) over frames."""

    def __init__(self, f):
        self.f = f
        self.lo = np.full(f.n_components, np.inf)
        self.hi = np.full(f.n_components, -np.inf)
        names = set(f.component_names) | {"trace", "value"}
        self.derived = {q: [np.inf, -np.inf] for q in QUANTITIES[f.kind] if q not in names}

    def add(self, t: int) -> None:
        v = np.ascontiguousarray(self.f.frame(t).reshape(-1, self.f.n_components))
        mag = np.array([np.inf, -np.inf])
        _column_ranges(v, self.lo, self.hi, mag)
        for q, r in self.derived.items():
            if q == "magnitude":
                r[0], r[1] = min(r[0], float(mag[0])), max(r[1], float(mag[1]))
                continue
            s = derive(v, self.f.kind, q)
            r[0], r[1] = min(r[0], float(s.min())), max(r[1], float(s.max()))

    def summary(self) -> FieldSummary:
        f = self.f
        return FieldSummary(name=f.name, kind=f.kind, location=f.location, units=f.units,
                            components=[c or "value" for c in f.component_names],
                            minimum=self.lo.tolist(), maximum=self.hi.tolist(),
                            derived=self.derived)


#: Above this many elements ``info`` samples det J at the element corners only by
#: default (the centre sample doubles the per-frame cost on 100k-element models).
CENTRE_SAMPLE_LIMIT = 20_000


def summarize(model, *, jacobian_order: int | None = None, progress: Callable[[int, int], None] | None
              = None) -> ModelSummary:
    """Summarize a model over all its frames.

    Parameters
    ----------
    model : Model
    jacobian_order : int or None
        Gauss points per direction sampled for the fold check besides the
        element corners (0: none, 1: the centre; see
        :func:`igavox.spline.quadrature.jacobian_samples`).  Default: 1 up to
        :data:`CENTRE_SAMPLE_LIMIT` elements, 0 above.
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.

    Returns
    -------
    ModelSummary
    """
    if jacobian_order is None:
        jacobian_order = 1 if model.n_elements <= CENTRE_SAMPLE_LIMIT else 0
    timings = {"topology": 0.0, "read": 0.0, "extract": 0.0, "volume": 0.0,
               "jacobian": 0.0, "fields": 0.0}
    t0 = time.perf_counter()
    mesh = BezierMesh(model)
    timings["topology"] = time.perf_counter() - t0
    T, P = model.n_frames, model.n_patches
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    volumes = np.empty(T)
    signed_first = None
    folded_frames: dict[int, list[int]] = {}
    degenerate = np.zeros(model.n_elements, bool)
    jrange = [np.inf, -np.inf]
    frame = None
    plan = None
    franges = [_FieldRange(f) for f in model.fields.values()]
    for t in range(T):
        t1 = time.perf_counter()
        pts = model.check_frame(t)
        t2 = time.perf_counter()
        frame = mesh.extract(pts, out=frame)
        t3 = time.perf_counter()
        if plan is None:
            plan = quad.face_quadrature_orders(mesh, frame.faces, rtol=1e-12)
        signed = quad.face_signed_volumes(mesh, frame.faces, P, plan=plan)
        volumes[t] = np.abs(signed).sum()
        if signed_first is None:
            signed_first = signed
        box = faces_bounds(frame.faces)
        lo, hi = np.minimum(lo, box[0]), np.maximum(hi, box[1])
        t4 = time.perf_counter()
        dets, degen = quad.element_jacobian_summary(mesh, frame,
                                                      gauss_order=jacobian_order)
        ranges = quad.patch_jacobian_ranges(mesh, dets, P)
        folds = quad.folded_patches(ranges)
        if folds.size:
            folded_frames[t] = folds.tolist()
            # a folded patch's signed flux cancels where det J < 0: integrate |det J|
            absolute, _ = quad.volume_by_jacobian(model, mesh, frame)
            volumes[t] += (absolute[folds] - np.abs(signed[folds])).sum()
        for blk, d in zip(mesh.blocks, degen):
            degenerate[blk.elements] |= d
        jrange = [min(jrange[0], float(ranges[:, 0].min())),
                  max(jrange[1], float(ranges[:, 1].max()))]
        t5 = time.perf_counter()
        timings["read"] += t2 - t1
        timings["extract"] += t3 - t2
        timings["volume"] += t4 - t3
        timings["jacobian"] += t5 - t4
        for fr_ in franges:  # while this frame's data is at hand (lazy sources cache it)
            fr_.add(t)
        timings["fields"] += time.perf_counter() - t5
        if progress is not None:
            progress(t + 1, T)
    fields = [r.summary() for r in franges]
    folded = sorted({p for v in folded_frames.values() for p in v})
    left = [int(p) for p in np.flatnonzero(signed_first < 0) if p not in folded]
    deg: dict[str, int] = {}
    for p in model.patches:
        key = "x".join(str(d) for d in p.degrees)
        deg[key] = deg.get(key, 0) + 1
    meta = {k: v for k, v in model.metadata.items() if not k.startswith("_")}
    return ModelSummary(
        source=model.source, n_patches=P, degrees=deg,
        rational_patches=sum(p.rational for p in model.patches),
        n_control_points=model.n_control_points, n_elements=model.n_elements,
        n_faces=mesh.n_faces, n_frames=T,
        times=[float(model.times[0]), float(model.times[-1])], fields=fields,
        bounding_box=[lo.tolist(), hi.tolist()], volumes=volumes.tolist(),
        folded_patches=folded, folded_frames=folded_frames, left_handed_patches=left,
        degenerate_elements=np.flatnonzero(degenerate).tolist(),
        jacobian_range=jrange, timings=timings, metadata=_jsonable(meta))


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer, np.floating)):
        return obj.item()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def _ids(ids, limit=12) -> str:
    ids = list(ids)
    s = ", ".join(str(i) for i in ids[:limit])
    return s + (f", ... ({len(ids)} in all)" if len(ids) > limit else "")


def format_summary(s: ModelSummary) -> str:
    """Human-readable report of a :class:`ModelSummary`."""
    lo, hi = s.bounding_box
    v = np.asarray(s.volumes)
    lines = [
        f"model          {s.source}",
        f"patches        {s.n_patches} (degrees " + ", ".join(f"{k}: {n}" for k, n in
                                                        s.degrees.items())
        + f"; rational {s.rational_patches})",
        f"control points {s.n_control_points}",
        f"Bézier         {s.n_elements} elements, {s.n_faces} boundary faces",
        f"frames         {s.n_frames} (t = {s.times[0]:g} .. {s.times[1]:g})",
        "bounding box   [" + ", ".join(f"{x:.6g}" for x in lo) + "] .. ["
        + ", ".join(f"{x:.6g}" for x in hi) + "]",
    ]
    if s.n_frames == 1:
        lines.append(f"volume         {v[0]:.12g}")
    else:
        lines.append(f"volume         frame 0: {v[0]:.12g}; min {v.min():.12g} (frame "
                     f"{int(v.argmin())}), max {v.max():.12g} (frame {int(v.argmax())})")
    if s.folded_patches:
        frames = sorted(s.folded_frames)
        lines.append(f"FOLDED         patches {_ids(s.folded_patches)}: det J changes sign "
                     f"inside (frames {_ids(frames)})")
    else:
        lines.append("folded         none")
    if s.left_handed_patches:
        lines.append(f"left-handed    patches {_ids(s.left_handed_patches)} (det J < 0: legal)")
    if s.degenerate_elements:
        lines.append(f"degenerate     {len(s.degenerate_elements)} elements with a singular "
                     f"corner (collapsed edge or face): {_ids(s.degenerate_elements)}")
    if s.metadata.get("degenerate_elements"):
        ids = s.metadata["degenerate_elements"]
        lines.append(f"               ids in the source file: {_ids(ids)}")
    for f in s.fields:
        rng = "; ".join(f"{c} [{a:.6g}, {b:.6g}]" for c, a, b in
                        zip(f.components, f.minimum, f.maximum))
        lines.append(f"field          {f.name} ({f.kind} at {f.location.replace('_', ' ')}"
                     f"{', ' + f.units if f.units else ''}): {rng}")
        for q, (a, b) in f.derived.items():
            lines.append(f"               {f.name}:{q} [{a:.6g}, {b:.6g}]")
    for k, val in s.metadata.items():
        if k in ("approximation_max_deviation", "coordinate_system", "format"):
            lines.append(f"{k.replace('_', ' ')}: {val}")
    return "\n".join(lines)
