"""Defaults that depend on the store: the field, range, density and a camera framing the model."""

from __future__ import annotations

import math
import os

import numpy as np

from .. import linalg
from ..errors import IgavoxError
from .spec import Camera, ViewSpec
from .values import RANGE_LIMIT, RANGE_MIN_RELATIVE, range_drawable

__all__ = ["resolve", "default_view", "first_view", "spread_frame", "robust_range",
           "default_range", "mean_chord", "camera_basis", "ROBUST_PERCENTILES",
           "DEFAULT_SIZE", "DEFAULT_DIRECTION", "REACH", "ORTHO_RELATIVE"]

#: image size when neither the spec nor the caller gives one
DEFAULT_SIZE = (1920, 1080)
#: direction from the focal point to the default camera: 30 degrees left of -y, 20 up
DEFAULT_DIRECTION = (-math.sin(math.radians(30)) * math.cos(math.radians(20)),
                     -math.cos(math.radians(30)) * math.cos(math.radians(20)),
                     math.sin(math.radians(20)))
#: optical depth of one mean chord at opacity weight 1 (the default density)
CHORD_DEPTH = 2.0
_MARGIN = 1.05
#: how far a given camera position may be from the centre of the grid's box, in box
#: diagonals: beyond it the viewer's single-precision ray positions step over voxels
REACH = 1e4
#: the smallest and largest given orthographic half height, in box diagonals
ORTHO_RELATIVE = (1e-4, 1e4)
#: the first view's colour range: these percentiles of the field's inside values
ROBUST_PERCENTILES = (1.0, 99.0)
#: frames sampled for them: the frame of the largest spread and others evenly spaced
ROBUST_FRAMES = 4
_ROBUST_SAMPLES = 1 << 21          # values per frame at most (a strided sample beyond)
_robust_memo: dict = {}


def default_range(lo, hi) -> tuple[float, float]:
    """A field's default colour range from the minimum and maximum of its written frames.

    ``(0, 1)`` when nothing is written, ``(c - 0.5, c + 0.5)`` for a constant
    ``c``; a range too narrow (or too far out) for a view spec
    (:func:`igavox.view.spec.range_drawable`) is widened about its centre.
    The viewer quantizes fields over this range too.
    """
    if lo is None or hi is None:
        return 0.0, 1.0
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0.0, 1.0
    if not hi > lo:         # a constant field sits in the middle of the colormap
        lo, hi = lo - 0.5, hi + 0.5
    if not range_drawable(lo, hi):
        c = min(max((lo + hi) / 2, -RANGE_LIMIT / 2), RANGE_LIMIT / 2)
        half = max(0.5, abs(c) * RANGE_MIN_RELATIVE * 1e3, (hi - lo) / 2)
        lo, hi = max(c - half, -RANGE_LIMIT), min(c + half, RANGE_LIMIT)
    return (lo, hi) if range_drawable(lo, hi) else (0.0, 1.0)


def mean_chord(labels) -> float:
    """Mean chord length of the labelled region, in voxels (Cauchy: 4 V / S).

    ``V`` counts the voxels with a label, ``S`` is the area of the boundary:
    the voxel faces between a labelled voxel and an unlabelled one (or the
    array's edge) over-count a smooth surface's area by 3/2 on average
    (the mean of ``|n_x| + |n_y| + |n_z|`` over directions), so ``S`` is
    that count times 2/3.  For a convex
    body this is the mean length of a random line's chord; for a shell (the
    heart) it is about the wall thickness along a ray.

    Parameters
    ----------
    labels : (Z, Y, X) int
    """
    m = np.asarray(labels) > 0
    v = int(m.sum())
    if not v:
        return 1.0
    s = 0
    for ax in range(3):
        a = np.moveaxis(m, ax, 0)
        s += int(np.count_nonzero(a[1:] != a[:-1])) + int(a[0].sum()) + int(a[-1].sum())
    return 4.0 * v / (s * 2.0 / 3.0)


def camera_basis(cam: Camera):
    """``(forward, right, up)`` unit vectors of a camera with position and focal point set.

    ``right = forward x up`` normalized, then ``up = right x forward``.
    """
    p = np.asarray(cam.position, float)
    f = np.asarray(cam.focal_point, float) - p
    if linalg.norm(f) < 1e-12:
        raise IgavoxError("camera: position and focal_point coincide")
    f /= linalg.norm(f)
    r = np.cross(f, np.asarray(cam.up, float))
    if linalg.norm(r) < 1e-9:
        raise IgavoxError("camera.up: parallel to the view direction")
    r /= linalg.norm(r)
    return f, r, np.cross(r, f)


def _box(grid):
    lo = np.asarray(grid.origin, float)
    return lo, lo + np.asarray(grid.shape, float) * grid.spacing


def _frame_camera(cam: Camera, grid, aspect: float) -> Camera:
    """Fill in focal point, position and ortho scale so the grid's box fills the image."""
    lo, hi = _box(grid)
    focal = (lo + hi) / 2 if cam.focal_point is None else np.asarray(cam.focal_point)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - focal
    if cam.position is None:
        d = np.asarray(DEFAULT_DIRECTION)
        if abs(linalg.dot(d, np.asarray(cam.up, float))) > 0.99:        # an up along the default direction
            d = np.cross(cam.up, (1.0, 0.0, 0.0)) if abs(cam.up[0]) < 0.9 \
                else np.cross(cam.up, (0.0, 1.0, 0.0))
            d /= linalg.norm(d)
        tmp = Camera(position=tuple(focal + d), focal_point=tuple(focal), up=cam.up)
    else:
        tmp = Camera(position=cam.position, focal_point=tuple(focal), up=cam.up)
    f, r, u = camera_basis(tmp)
    x, y, z = (linalg.matvec(corners, v) for v in (r, u, f))
    out = {"focal_point": tuple(float(c) for c in focal)}
    if cam.position is None:
        if cam.projection == "perspective":
            ty = math.tan(math.radians(cam.fov) / 2)
            dist = max(np.max(np.abs(y) / ty - z), np.max(np.abs(x) / (ty * aspect) - z))
        else:
            dist = 2.0 * np.max(linalg.norm(corners, axis=1))
        out["position"] = tuple(float(c) for c in focal - f * dist * _MARGIN)
    if cam.ortho_scale is None:
        out["ortho_scale"] = float(max(np.max(np.abs(y)), np.max(np.abs(x)) / aspect)
                                   * _MARGIN)
    d = cam.to_dict()
    d.update(out)
    return Camera.from_dict(d)


def _check_reach(cam: Camera, grid) -> None:
    """Refuse a given camera position or orthographic scale absurd for the grid's box."""
    lo, hi = _box(grid)
    centre, diag = (lo + hi) / 2, float(linalg.norm(hi - lo))
    if cam.position is not None:
        far = float(linalg.norm(np.asarray(cam.position) - centre)) / diag
        if far > REACH:
            raise IgavoxError(f"camera.position: {list(cam.position)} is {far:.3g} box "
                              f"diagonals from the centre of the model's box; at most "
                              f"{REACH:g}")
    if cam.ortho_scale is not None:
        rel = cam.ortho_scale / diag
        if not ORTHO_RELATIVE[0] <= rel <= ORTHO_RELATIVE[1]:
            raise IgavoxError(f"camera.ortho_scale: {cam.ortho_scale:g} is {rel:.3g} box "
                              f"diagonals; it must be {ORTHO_RELATIVE[0]:g} to "
                              f"{ORTHO_RELATIVE[1]:g}")


def resolve(spec: ViewSpec, store, *, size=None) -> ViewSpec:
    """Fill in every store-dependent default of a view.

    Parameters
    ----------
    spec : ViewSpec
    store : VoxelStore
    size : (2,) int, optional
        Image ``(width, height)`` the camera is framed for (default
        ``spec.size``, else :data:`DEFAULT_SIZE`).

    Returns
    -------
    ViewSpec
        With ``field`` (the first field; ``mode`` becomes ``"labels"`` when the
        store has none), ``range`` (the field's global range over the written
        frames), ``density`` (``2 / mean chord`` of frame ``spec.frame``'s
        labels), the camera's focal point, position and ortho scale (framing
        the grid's box), and the planes' points (the box centre).

    Raises
    ------
    IgavoxError
        The field is not in the store, the frame is out of range, or a given
        camera position or orthographic scale is absurd for the grid's box
        (:data:`REACH`, :data:`ORTHO_RELATIVE`).
    """
    names = [f.name for f in store.fields]
    d = spec.to_dict()
    if not 0 <= spec.frame < store.n_frames:
        raise IgavoxError(f"{store.path}: frame: {spec.frame} out of range (the store has "
                          f"{store.n_frames} frames)")
    if not spec.frames.indices(store.n_frames):
        raise IgavoxError(f"{store.path}: frames: start {spec.frames.start} selects no frame "
                          f"of the store's {store.n_frames}")
    if spec.field is None:
        if names:
            d["field"] = names[0]
        else:
            d["mode"] = "labels"
    elif spec.field not in names:
        raise IgavoxError(f"{store.path}: field: no field {spec.field!r} (the store has "
                          f"{', '.join(names) or 'no fields'})")
    field = d["field"]
    if spec.range is None and field is not None:
        st = store.field_stats.get(field, {})
        d["range"] = list(default_range(st.get("min"), st.get("max")))
    if spec.density is None:
        frame = spec.frame
        done = np.flatnonzero(store.done_frames())
        if not store.done_frames()[frame] and done.size:
            frame = int(done[0])
        chord = mean_chord(store.read_frame(frame, fields=())["labels"]) if done.size else 1.0
        d["density"] = CHORD_DEPTH / max(chord, 1.0)
    w, h = size or spec.size or DEFAULT_SIZE
    d["camera"] = _frame_camera(spec.camera, store.spec.grid, w / h).to_dict()
    _check_reach(spec.camera, store.spec.grid)
    lo, hi = _box(store.spec.grid)
    centre = [float(c) for c in (lo + hi) / 2]
    d["planes"] = [dict(p.to_dict(), point=centre if p.point is None else list(p.point))
                   for p in spec.planes]
    return ViewSpec.from_dict(d)


def spread_frame(store, field: str) -> int:
    """The written frame where ``field`` spreads most (largest max - min; the first of
    equals), from the frame records (nothing read); 0 when none is written."""
    best, out = -1.0, 0
    for i, rec in enumerate(store._meta["frames"]):
        st = ((rec or {}).get("stats") or {}).get(field) or {}
        lo, hi = st.get("min"), st.get("max")
        if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
            continue
        if hi - lo > best:
            best, out = hi - lo, i
    return out


def _sample_frames(store, first: int) -> list[int]:
    done = [int(i) for i in np.flatnonzero(store.done_frames())]
    if len(done) <= ROBUST_FRAMES:
        return done
    pick = {first}
    for k in np.linspace(0, len(done) - 1, ROBUST_FRAMES - 1):
        pick.add(done[int(round(k))])
    return sorted(pick)


def robust_range(store, field: str, frames=None) -> tuple[float, float]:
    """The first view's colour range of ``field``: the :data:`ROBUST_PERCENTILES` of its
    inside values over ``frames`` (default: up to :data:`ROBUST_FRAMES` written frames,
    the one of the largest spread among them), widened like :func:`default_range`.

    A few extreme voxels (a spike at a seam, a degenerate element) otherwise take the
    colour range and leave the model in the darkest colours.  Kept per frame content.
    """
    if frames is None:
        frames = _sample_frames(store, spread_frame(store, field))
    key = (os.path.realpath(store.path), field, tuple(store.frame_identity(i) for i in frames))
    if key in _robust_memo:
        return _robust_memo[key]
    vals = []
    for i in frames:
        try:
            v = np.asarray(store.read_frame(i, fields=(field,), xi=False)["fields"][field])
        except IgavoxError:       # a damaged frame: the others decide (its requests say)
            continue
        step = max(1, int(math.ceil((v.size / _ROBUST_SAMPLES) ** (1 / 3))))
        v = v[::step, ::step, ::step].astype(np.float64).ravel()
        vals.append(v[np.isfinite(v)])
    allv = np.concatenate(vals) if vals else np.zeros(0)
    if not allv.size:
        out = default_range(None, None)
    else:
        lo, hi = (float(x) for x in np.percentile(allv, ROBUST_PERCENTILES))
        out = default_range(lo, hi)
    if len(_robust_memo) > 64:
        _robust_memo.clear()
    _robust_memo[key] = out
    return out


def first_view(store, spec: ViewSpec | None = None) -> ViewSpec:
    """The view a store opens with when none is given (the viewer, ``igavox render``).

    The field's frame of the largest spread (:func:`spread_frame`; frame 0 is often
    the rest state, a zero field) and its :func:`robust_range`, so that the first
    picture shows the field rather than a near-black model.  A store still being
    written keeps ``spec`` as it is: its frames and ranges are still coming.
    """
    spec = spec if spec is not None else ViewSpec()
    names = [f.name for f in store.fields]
    if not store.complete or spec.mode != "field" or not names:
        return spec
    field = spec.field if spec.field is not None else names[0]
    if field not in names:
        return spec                 # resolve() names the unknown field
    frame = spread_frame(store, field)
    out = spec.replace(frame=frame)
    if spec.range is None:
        out = out.replace(range=list(robust_range(store, field)))
    return out


def default_view(store, *, size=None) -> ViewSpec:
    """The first picture of a store: its first field at the frame where it spreads most,
    its robust range (:func:`first_view`), a ramp shown through the model, a perspective
    camera framing it (see :func:`resolve`)."""
    return resolve(first_view(store), store, size=size)

