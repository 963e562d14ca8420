"""What ``igavox info`` reports: sizes, fields, bounding box, volumes, folds.

:func:`summarize` walks the frames once: each frame is extracted to Bézier
elements and faces (one sparse product), then the volume (boundary flux),
the bounding box (boundary face nets) and the det J samples (element corners
and Gauss points) are taken from the extracted nets.  Only one frame is held
at a time, so it runs on models of any length.

Folds: on the *certified* frames the fold check is the one ``voxelize`` runs
(:func:`igavox.spline.folds.jacobian_sign_ranges`: Bernstein bounds of det J,
so a fold between sample points is found), and the two commands agree
there.  Which frames are certified is :func:`certified_frames`: every frame
when the model has at most :data:`CERTIFY_BUDGET` element-frames, else an
evenly spaced subset starting at frame 0; the other frames are only sampled
(corners and Gauss points, a fold between samples is missed) and the report
says so.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field as dc_field
from typing import Any, Callable

import numpy as np
from numba import njit, prange

from .derived import QUANTITIES, derive
from .errors import IgavoxError
from .spline import quadrature as quad
from .spline.extraction import BezierMesh, faces_bounds
from .spline.folds import jacobian_sign_ranges

__all__ = ["ModelSummary", "FieldSummary", "summarize", "format_summary", "certified_frames",
           "CERTIFY_BUDGET", "CERTIFY_CHOICES"]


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
    #: frames whose fold check is certified (the check ``voxelize`` runs); on the
    #: others det J is only sampled at element corners (and Gauss points)
    certified_frames: list[int]
    #: Gauss points per direction of the det J samples (0: element corners only)
    jacobian_order: int
    #: frame -> patches whose certification ran out of subdivision depth (not folded)
    fold_uncertain: dict[int, list[int]]
    left_handed_patches: list[int]
    degenerate_elements: list[int]
    #: the ``degenerate_elements`` as element ids of the source file (CMISS), same set
    degenerate_source_ids: list[int]
    jacobian_range: list[float]
    timings: dict[str, float]
    metadata: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["folded_frames"] = {str(k): v for k, v in self.folded_frames.items()}
        d["fold_uncertain"] = {str(k): v for k, v in self.fold_uncertain.items()}
        return d

    @property
    def fully_certified(self) -> bool:
        """True when every frame's fold check is certified."""
        return len(self.certified_frames) == self.n_frames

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


#: Field frames up to this many rows are reduced with NumPy instead of _column_ranges
_SMALL_FIELD = 1 << 16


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
        if len(v) <= _SMALL_FIELD:
            # small frames: NumPy, no thread launch (on a loaded 2-core machine a
            # parallel launch costs tens of ms, the heart's fields took 15 s)
            np.minimum(self.lo, v.min(axis=0), out=self.lo)
            np.maximum(self.hi, v.max(axis=0), out=self.hi)
            sq = v * v
            if v.shape[1] == 6:
                sq[:, 3:] *= 2.0
            m = np.sqrt(sq.sum(axis=1))
            mag[:] = m.min(), m.max()
        else:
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


from .info_options import CENTRE_SAMPLE_LIMIT, CERTIFY_BUDGET, CERTIFY_CHOICES  # noqa: E402,F401


def certified_frames(n_elements: int, n_frames: int, certify: str = "auto") -> list[int]:
    """Frames whose fold check :func:`summarize` certifies.

    Parameters
    ----------
    n_elements, n_frames : int
    certify : {"auto", "all", "first"}
        ``"all"``: every frame; ``"first"``: frame 0; ``"auto"``: every frame
        when ``n_elements * n_frames <= CERTIFY_BUDGET``, else
        ``max(1, CERTIFY_BUDGET // n_elements)`` evenly spaced frames from 0
        to the last.

    Returns
    -------
    list of int
        Sorted frame indices.
    """
    if certify not in CERTIFY_CHOICES:
        raise IgavoxError(f"certify must be one of {', '.join(CERTIFY_CHOICES)}, got "
                          f"{certify!r}")
    if certify == "all" or (certify == "auto"
                            and n_elements * n_frames <= CERTIFY_BUDGET):
        return list(range(n_frames))
    k = 1 if certify == "first" else max(1, CERTIFY_BUDGET // max(n_elements, 1))
    if k == 1:
        return [0]
    return sorted({int(round(x)) for x in np.linspace(0, n_frames - 1, min(k, n_frames))})


def summarize(model, *, jacobian_order: int | None = None, certify: str = "auto",
              progress: Callable[[int, int], None] | None = None) -> ModelSummary:
    """Summarize a model over all its frames.

    Parameters
    ----------
    model : Model
    jacobian_order : int or None
        Gauss points per direction where det J is sampled besides the element
        corners (0: none, 1: the centre; see
        :func:`igavox.spline.quadrature.jacobian_samples`), for the Jacobian
        range, and for the fold check of the frames that are not certified.
        Default: 1 up to :data:`CENTRE_SAMPLE_LIMIT` elements, 0 above.
    certify : {"auto", "all", "first"}
        Frames whose fold check is certified, see :func:`certified_frames`.
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.

    Returns
    -------
    ModelSummary
    """
    if jacobian_order is not None and not (isinstance(jacobian_order, (int, np.integer))
                                           and 0 <= jacobian_order <= 20):
        raise IgavoxError(f"jacobian order must be an integer from 0 to 20, got "
                          f"{jacobian_order!r}")
    certified = certified_frames(model.n_elements, model.n_frames, certify)
    to_certify = set(certified)
    if jacobian_order is None:
        jacobian_order = 1 if model.n_elements <= CENTRE_SAMPLE_LIMIT else 0
    timings = {"topology": 0.0, "read": 0.0, "extract": 0.0, "volume": 0.0,
               "jacobian": 0.0, "certify": 0.0, "fields": 0.0}
    t0 = time.perf_counter()
    mesh = BezierMesh(model)
    timings["topology"] = time.perf_counter() - t0
    T, P = model.n_frames, model.n_patches
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    volumes = np.empty(T)
    signed_first = None
    folded_frames: dict[int, list[int]] = {}
    uncertain: dict[int, list[int]] = {}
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
        dt_cert = 0.0
        if t in to_certify:   # exactly voxelize's check: the two never disagree here
            tc = time.perf_counter()
            check = jacobian_sign_ranges(mesh, frame, n_patches=P)
            dt_cert = time.perf_counter() - tc
            folds = np.asarray(check.folded, np.int64)
            if check.uncertain:
                uncertain[t] = list(check.uncertain)
        else:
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
        timings["jacobian"] += t5 - t4 - dt_cert
        timings["certify"] += dt_cert
        for fr_ in franges:  # while this frame's data is at hand (lazy sources cache it)
            fr_.add(t)
        timings["fields"] += time.perf_counter() - t5
        if progress is not None:
            progress(t + 1, T)
    fields = [r.summary() for r in franges]
    folded = sorted({p for v in folded_frames.values() for p in v})
    left = [int(p) for p in np.flatnonzero(signed_first < 0) if p not in folded]
    elem_patch = np.empty(model.n_elements, np.int64)
    for blk in mesh.blocks:
        elem_patch[blk.elements] = blk.patch
    deg_ids = np.flatnonzero(degenerate)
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
        times=[float(x) for x in model.times], fields=fields,
        bounding_box=[lo.tolist(), hi.tolist()], volumes=volumes.tolist(),
        folded_patches=folded, folded_frames=folded_frames, certified_frames=certified,
        jacobian_order=int(jacobian_order), fold_uncertain=uncertain, left_handed_patches=left,
        degenerate_elements=deg_ids.tolist(),
        degenerate_source_ids=_source_ids(model, elem_patch[deg_ids]),
        jacobian_range=jrange, timings=timings, metadata=_jsonable(meta))


def _source_ids(model, patches) -> list[int]:
    """Source-file element ids of ``patches`` (CMISS: one patch per file element)."""
    ids = model.metadata.get("element_ids")
    if not isinstance(ids, (list, tuple)) or len(ids) != model.n_patches:
        return []
    return sorted({int(ids[p]) for p in patches})


def _frames_text(frames, n_frames) -> str:
    """``0, 5, 10`` or ``all 200 frames`` or ``frames 0..9``-style short list."""
    frames = list(frames)
    if len(frames) == n_frames:
        return f"all {n_frames} frames" if n_frames > 1 else "the frame"
    if frames == list(range(frames[0], frames[-1] + 1)) and len(frames) > 2:
        return f"frames {frames[0]}..{frames[-1]}"
    return ("frame " if len(frames) == 1 else "frames ") + _ids(frames)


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
        f"frames         {s.n_frames} (t = {s.times[0]:g} .. {s.times[-1]:g})",
        "bounding box   [" + ", ".join(f"{x:.6g}" for x in lo) + "] .. ["
        + ", ".join(f"{x:.6g}" for x in hi) + "]",
    ]
    if s.n_frames == 1:
        lines.append(f"volume         {v[0]:.12g}")
    else:
        lines.append(f"volume         frame 0: {v[0]:.12g}; min {v.min():.12g} (frame "
                     f"{int(v.argmin())}), max {v.max():.12g} (frame {int(v.argmax())})")
    cert = s.certified_frames
    how = (f"certified on {_frames_text(cert, s.n_frames)}" + (
        "" if s.fully_certified else
        f"; the other {s.n_frames - len(cert)} frames only sampled at element corners"
        + (f" and {s.jacobian_order}^3 Gauss points" if s.jacobian_order else "")
        + ", not certified: --certify all"))
    if s.folded_patches:
        frames = sorted(s.folded_frames)
        lines.append(f"FOLDED         patches {_ids(s.folded_patches)}: det J changes sign "
                     f"inside (frames {_ids(frames)}; {how})")
    else:
        lines.append(f"folded         none ({how})")
    if s.fold_uncertain:
        pu = sorted({p for v in s.fold_uncertain.values() for p in v})
        lines.append(f"               patches {_ids(pu)}: no fold found, but det J's sign "
                     "is not certified to the subdivision depth (near-zero det J)")
    if s.left_handed_patches:
        lines.append(f"left-handed    patches {_ids(s.left_handed_patches)} (det J < 0: legal)")
    if s.degenerate_elements:
        lines.append(f"degenerate     {len(s.degenerate_elements)} elements with a singular "
                     f"corner (collapsed edge or face): {_ids(s.degenerate_elements)}")
    if s.degenerate_elements and s.degenerate_source_ids:
        ids = s.degenerate_source_ids
        extra = ("" if len(ids) == len(s.degenerate_elements) else
                 f"; {len(ids)} file elements, split into Bézier elements")
        lines.append(f"               the same elements by id in the source file: "
                     f"{_ids(ids)}{extra}")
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
