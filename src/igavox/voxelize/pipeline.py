"""One frame of a model to voxel arrays: the path both the API and the CLI take.

:class:`Voxelizer` holds everything that is fixed over time (Bézier
extraction operators, patch tables, face tables, the grid, field plans and
scratch buffers); :meth:`Voxelizer.frame` turns one frame into a
:class:`VoxelFrame`.  :func:`voxelize` is the one-call convenience.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from ..derived import QUANTITIES, derive
from ..errors import IgavoxError
from ..jit import compile_seconds, work_clock
from ..spline.extraction import SIDES, BezierFrame, BezierMesh
from ..spline.folds import jacobian_sign_ranges
from ..spline.quadrature import face_signed_volumes
from .fieldeval import (derive_codes, gauss_fields, lagrange_denominators, point_fields,
                        scatter_fields, support_points)
from .fill import infill, invert, overlap_pairs
from .pointinv import FAILED_STATUSES, STATUS_EXTENDED
from .grid import VoxelGrid, make_grid
from .bezeval import ElementTable
from .outputs import RayOutputs, VoxelFrame, model_bounds

__all__ = ["VoxelizeOptions", "FieldPlan", "VoxelFrame", "Voxelizer", "voxelize",
           "model_bounds", "INTERP_MODES", "INTERSECT_METHODS"]

INTERP_MODES = ("exact", "shepard", "nearest")
INTERSECT_METHODS = ("watertight", "newton")
PHASES = ("extraction", "allocation", "intersection", "infill", "inversion", "fields")


@dataclass(frozen=True, kw_only=True)
class VoxelizeOptions:
    """Every voxelization parameter (stored verbatim in the Zarr attributes)."""

    resolution: int | None = 256
    voxel_size: float | None = None
    padding: int = 1
    ray_axis: str = "z"
    intersect: str = "watertight"
    interp: str = "exact"
    fields: tuple[str, ...] | None = None
    shepard_power: float = 2.0
    tolerance: float = 1e-6
    #: Newton stops when |x(u) - x_c| <= this times the grid's longest side
    inversion_tolerance: float = 1e-7
    max_iter: int = 12
    seed: int = 0
    store_xi: bool = False

    def __post_init__(self):
        if self.intersect not in INTERSECT_METHODS:
            raise IgavoxError(f"--intersect must be one of {', '.join(INTERSECT_METHODS)}, "
                              f"not {self.intersect!r}")
        if self.interp not in INTERP_MODES:
            raise IgavoxError(f"--interp must be one of {', '.join(INTERP_MODES)}, "
                              f"not {self.interp!r}")
        if self.resolution is None and self.voxel_size is None:
            raise IgavoxError("give a resolution (-r N) or a voxel size (--voxel-size H)")
        if self.resolution is not None and (int(self.resolution) != self.resolution
                                            or self.resolution < 1):
            raise IgavoxError(f"-r/--resolution must be a positive integer, not "
                              f"{self.resolution!r}")
        if self.voxel_size is not None and not (0 < self.voxel_size < math.inf):
            raise IgavoxError(f"--voxel-size must be positive and finite, not "
                              f"{self.voxel_size!r}")
        if int(self.padding) != self.padding or self.padding < 0:
            raise IgavoxError(f"--padding must be a whole number of voxels >= 0, not "
                              f"{self.padding!r}")
        if self.ray_axis not in ("x", "y", "z"):
            raise IgavoxError(f"--ray-axis must be x, y or z, not {self.ray_axis!r}")
        if not 0 < self.tolerance < 0.1:
            raise IgavoxError(f"--tolerance must be in (0, 0.1) (relative to the model "
                              f"size), not {self.tolerance!r}")
        if not 0 < self.inversion_tolerance < 0.1:
            raise IgavoxError(f"inversion_tolerance must be in (0, 0.1), not "
                              f"{self.inversion_tolerance!r}")
        if not 0 < self.shepard_power < math.inf:
            raise IgavoxError(f"--shepard-power must be positive, not {self.shepard_power!r}")
        if int(self.max_iter) != self.max_iter or not 1 <= self.max_iter <= 100:
            raise IgavoxError(f"max_iter must be 1..100, not {self.max_iter!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fields"] = None if self.fields is None else list(self.fields)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "VoxelizeOptions":
        d = dict(d)
        if d.get("fields") is not None:
            d["fields"] = tuple(d["fields"])
        return cls(**d)


@dataclass(frozen=True, kw_only=True)
class FieldPlan:
    """One stored scalar array: a model field and a derived quantity."""

    name: str
    source: str
    quantity: str
    kind: str
    location: str
    units: str


def default_quantity(kind: str) -> str:
    return {"scalar": "value", "vector": "magnitude", "tensor": "von_mises"}[kind]


def plan_fields(model, specs: Sequence[str] | None) -> list[FieldPlan]:
    """Resolve ``name[:quantity]`` specs (all fields with defaults when ``None``)."""
    if specs is None:
        specs = list(model.fields)
    plans = []
    for spec in specs:
        name, _, q = spec.partition(":")
        if name not in model.fields:
            raise IgavoxError(f"no field {name!r}; the model has "
                              f"{', '.join(model.fields) if model.fields else 'no fields'}")
        f = model.fields[name]
        q = q or default_quantity(f.kind)
        if q not in QUANTITIES[f.kind]:
            raise IgavoxError(f"field {name!r} ({f.kind}): no quantity {q!r}; choose one of "
                              f"{', '.join(QUANTITIES[f.kind])}")
        out = name if q == "value" else f"{name}_{q}"
        plans.append(FieldPlan(name=out, source=name, quantity=q, kind=f.kind,
                               location=f.location, units=f.units))
    if len({p.name for p in plans}) != len(plans):
        raise IgavoxError("a field is requested twice")
    return plans


class RayLayout(NamedTuple):
    """The ray grid as the ray kernels (infill, inversion) take it, on either backend."""

    n_b: int          # rays along the second cross axis (ray r = ia * n_b + ib)
    stride_a: int     # flat strides of the two cross axes and of the ray axis
    stride_b: int
    stride_k: int
    n_k: int          # voxels along a ray
    t0: float         # the grid's lower face along the ray axis
    h: float          # voxel size
    axis: int         # the ray axis
    cross: np.ndarray  # (2,) int64: the cross axes
    tol: float        # inversion tolerance, world units

    @classmethod
    def of(cls, g: VoxelGrid, options: VoxelizeOptions) -> "RayLayout":
        Z, Y, X = g.array_shape
        strides = {0: 1, 1: X, 2: X * Y}  # flat strides of world axes x, y, z
        a, b = g.cross_axes
        return cls(n_b=g.shape[b], stride_a=strides[a], stride_b=strides[b],
                   stride_k=strides[g.axis], n_k=g.shape[g.axis], t0=float(g.origin[g.axis]),
                   h=g.spacing, axis=g.axis, cross=np.array([a, b], np.int64),
                   tol=options.inversion_tolerance * g.spacing * max(g.shape))


class Voxelizer:
    """Per-topology state for voxelizing the frames of one model.

    Parameters
    ----------
    model : Model
    options : VoxelizeOptions
    grid : VoxelGrid, optional
        Default: sized from the bounding box over ``frames``.
    frames : sequence of int, optional
        Frames the grid must cover (default: all).
    reuse_outputs : bool
        Return the same output arrays from every call (overwritten by the next
        frame): saves the page faults of fresh 100 MB arrays per frame when the
        caller is done with a frame before asking for the next (sequential mode).
    backend : {"cpu", "cuda", "auto"}
        Where the ray stages run (:mod:`igavox.voxelize.cuda`); ``auto`` takes a
        usable GPU, else the CPU.  The values agree to float rounding.
    defer : bool
        GPU batch mode: :meth:`frame` returns while the frame's copies to the
        host are still running; :meth:`VoxelFrame.ready` completes it.
    """

    def __init__(self, model, options: VoxelizeOptions | None = None, *,
                 grid: VoxelGrid | None = None, frames: Sequence[int] | None = None,
                 reuse_outputs: bool = False, backend: str = "cpu", defer: bool = False,
                 in_flight: int = 1):
        from .cuda import resolve_backend
        self.backend, self.backend_name = resolve_backend(backend)
        self.defer = defer and self.backend == "cuda"
        #: frames whose outputs the GPU keeps at once (batch mode: the queue depth + 2)
        self.in_flight = max(1, int(in_flight)) if self.defer else 1
        self._cuda = None
        self.model = model
        self.options = options or VoxelizeOptions()
        o = self.options
        self.mesh = BezierMesh(model)
        self.elements = ElementTable(model, self.mesh)
        frames = list(range(model.n_frames)) if frames is None else list(frames)
        if grid is None:
            grid = make_grid(model_bounds(model, self.mesh, frames), resolution=o.resolution
                             if o.voxel_size is None else None, voxel_size=o.voxel_size,
                             padding=o.padding, ray_axis=o.ray_axis)
        self.grid = grid
        self.plans = plan_fields(model, o.fields)
        self._face_tables()
        self._field_tables()
        self.single_element = bool(np.all(self.elements.element_shape.prod(axis=1) == 1))
        self.labels_dtype = np.uint16 if model.n_patches < 65535 else np.uint32
        self._labels = None
        self.reuse_outputs = reuse_outputs
        self._outputs: dict[str, np.ndarray] = {}
        self._compact: dict[str, np.ndarray] = {}

    def _scratch(self, name, n, tail=(), dtype=np.float64):
        """A compact per-voxel buffer of at least ``n`` rows, kept across frames."""
        a = self._compact.get(name)
        if a is None or a.shape[0] < n or a.shape[1:] != tuple(tail) or a.dtype != dtype:
            a = np.empty((max(n, int(1.25 * (0 if a is None else a.shape[0]))),) + tuple(tail),
                         dtype)
            self._compact[name] = a
        return a[:n]

    def _output(self, name, shape, dtype, fill):
        """A dense output array (reused across frames with ``reuse_outputs``)."""
        if not self.reuse_outputs:
            return np.full(shape, fill, dtype)
        a = self._outputs.get(name)
        if a is None or a.shape != shape or a.dtype != dtype:
            a = self._outputs[name] = np.empty(shape, dtype)
        a.fill(fill)
        return a

    # ------------------------------------------------------------ topology
    def _face_tables(self):
        F = self.mesh.n_faces
        self.face_axis = np.empty(F, np.int64)
        self.face_end = np.empty(F, np.int64)
        self.face_dom = np.empty((F, 3, 2))
        for k, fb in enumerate(self.mesh.face_blocks):
            sl = slice(self.mesh.face_offsets[k], self.mesh.face_offsets[k + 1])
            ax = np.array([SIDES[s] for s in fb.side]).reshape(-1, 2)
            self.face_axis[sl] = ax[:, 0]
            self.face_end[sl] = ax[:, 1]
            self.face_dom[sl] = self.mesh.blocks[fb.block].domain[fb.element]

    def _field_tables(self):
        m = self.model
        self.cp_sources = [s for s in dict.fromkeys(p.source for p in self.plans)
                           if m.fields[s].location == "control_points"]
        self.gauss_sources = [s for s in dict.fromkeys(p.source for p in self.plans)
                              if m.fields[s].location == "gauss_points"]
        self.cp_columns = {}
        c = 0
        for s in self.cp_sources:
            n = m.fields[s].n_components
            self.cp_columns[s] = slice(c, c + n)
            c += n
        self.n_cp_columns = c
        if self.options.interp != "exact" and self.cp_sources:
            self.support_ptr, self.support_idx = support_points(m)

    def orientation(self, frame_h_faces) -> np.ndarray:
        """+1 for right-handed patches, -1 for left-handed (sign of int det J).

        Handedness cannot change over time unless a patch folds (then parity has
        no meaning anyway), so it is computed on the first frame voxelized.
        """
        if getattr(self, "_orientation", None) is None:
            vol = face_signed_volumes(self.mesh, frame_h_faces, self.model.n_patches)
            self._orientation = np.where(vol < 0, -1.0, 1.0)
        return self._orientation

    # ---------------------------------------------------------------- frames
    def frame(self, t: int) -> VoxelFrame:
        """Voxelize frame ``t``."""
        from .intersect import find_crossings
        o, g, m = self.options, self.grid, self.model
        timings = dict.fromkeys(PHASES, 0.0)
        # phases on a clock that stops while numba compiles: a first run's compile is
        # booked as "compile", not as inversion
        clock = work_clock
        compile0 = compile_seconds()
        c0 = clock()
        pts = m.check_frame(t)
        exact_cp = o.interp == "exact" and self.n_cp_columns > 0
        F = None
        if exact_cp:  # control-point fields ride along in the same sparse product
            F = np.empty((len(pts), self.n_cp_columns))
            for s in self.cp_sources:
                F[:, self.cp_columns[s]] = m.fields[s].frame(t)
        folds = None
        if self.backend == "cuda":
            # extraction and fold check on the device (the nets stay there); the host
            # extracts the boundary faces its tessellation needs
            geo = self._cuda_rays().geometry
            nets, net_ptr = geo.extract(self.mesh.homogeneous_input(pts, F)), geo.d_net_ptr
            bez = (self.mesh.extract(pts) if o.interp != "exact" and self.gauss_sources
                   else BezierFrame(elements=None, faces=self.mesh.extract_faces(pts)))
        else:
            # nets are internal to this call: reuse the buffers of the previous frame
            bez = self.mesh.extract(pts, fields=F, out=getattr(self, '_bez', None))
            self._bez = bez
            nets, net_ptr = self.elements.flat_nets(bez)
            # folded patches (det J changes sign) are reported, not silently filled: a
            # certified check (Bernstein bounds of det J), so a fold between samples counts
            folds = jacobian_sign_ranges(self.mesh, bez, n_patches=m.n_patches)
        orient = self.orientation(bez.faces)
        c1 = clock()
        Z, Y, X = g.array_shape
        if self.backend == "cpu":   # zeroed here: its page faults are the allocation phase
            if self._labels is None:
                self._labels = np.zeros(Z * Y * X, self.labels_dtype)
            else:
                self._labels[:] = 0
        c2 = clock()
        cr = find_crossings(self.mesh, bez, g, method=o.intersect, orientation=orient,
                            tolerance=o.tolerance, seed=o.seed,
                            raster=self._cuda_rays().raster if self.backend == "cuda" else None)
        fold_s = 0.0   # the wait for the GPU's fold check, booked as extraction (as on the CPU)
        if folds is None:   # it ran while the host found the crossings
            f0 = clock()
            folds = self._cuda_rays().geometry.folds(m.n_patches)
            fold_s = clock() - f0
        c3 = clock()
        if self.backend == "cuda":
            rays = self._cuda_rays().run(t, pts, bez, nets, net_ptr, cr, clock)
        else:
            rays = self._rays_cpu(t, pts, bez, nets, net_ptr, cr, clock)
        timings.update(extraction=c1 - c0 + fold_s, allocation=c2 - c1,
                       intersection=c3 - c2 - fold_s)
        frame = VoxelFrame(labels=None, fields={}, xi=None, flags=None, stats={},
                           timings=timings)

        def finish():
            rays.wait()   # a GPU frame in flight: its copies to the host are done
            self._assemble(frame, rays, cr, folds)
            timings["compile"] = compile_seconds() - compile0
        if self.defer and rays.in_flight:
            frame._finish = finish   # completed by VoxelFrame.ready() (the store writer)
        else:
            finish()
        return frame

    def _assemble(self, frame, rays, cr, folds) -> None:
        """The frame's arrays, statistics and ray-stage timings from ``rays``."""
        Z, Y, X = self.grid.array_shape
        V, counters, k0, k1, iters = rays.V, rays.counters, rays.k0, rays.k1, rays.iters
        frame.fields = {plan.name: rays.dense[j].reshape(Z, Y, X)
                        for j, plan in enumerate(self.plans)}
        frame.xi = None if rays.xi is None else rays.xi.reshape(Z, Y, X, 3)
        frame.timings.update(rays.seconds)
        frame.stats = {
            "inside_voxels": V, "crossings": cr.n_crossings,
            "folded_patches": list(folds.folded),
            "fold_uncertain_patches": list(folds.uncertain),
            "parity_defects": int(counters[:, 0].sum()),
            "defect_rays": int((counters[:, 0] > 0).sum()),
            "overlap_voxels": int(counters[:, 1].sum()),
            "overlapping_patches": overlap_pairs(cr.ray_ptr, cr.patch, k0, k1,
                                                 counters).tolist(),
            "inversion_failures": rays.n_failed,
            "extended_voxels": rays.n_extended,
            "newton_iterations_per_voxel": (float(iters.sum() / V) if V and rays.need_u
                                            else 0.0),
            "backend": self.backend_name,
            "intersect": dict(cr.stats)}
        # with reuse_outputs the internal buffer, overwritten by the next frame
        labels = rays.labels.reshape(Z, Y, X)
        if not self.reuse_outputs and not rays.fresh:
            labels = labels.copy()
        frame.labels = labels
        frame.flags = rays.flags.reshape(Z, Y, X)

    def _rays_cpu(self, t, pts, bez, nets, net_ptr, cr, clock) -> "RayOutputs":
        """Infill, inversion and fields of one frame on the CPU kernels."""
        o, g = self.options, self.grid
        Z, Y, X = g.array_shape
        c3 = clock()
        labels = self._labels
        L = RayLayout.of(g, o)
        H_ = cr.n_crossings
        k0 = np.empty(H_, np.int64)
        k1 = np.empty(H_, np.int64)
        n_owned = np.empty(g.n_rays, np.int64)
        counters = np.zeros((g.n_rays, 3), np.int64)
        infill(cr.ray_ptr, cr.t, cr.patch, cr.entering, L.n_b, L.stride_a, L.stride_b,
               L.stride_k, L.n_k, L.t0, L.h, labels, k0, k1, n_owned, counters)
        c4 = clock()
        offsets = np.r_[0, np.cumsum(n_owned)].astype(np.int64)
        V = int(offsets[-1])
        need_u = self.need_u
        out_voxel = self._scratch("voxel", V, (), np.int64)
        out_patch = self._scratch("patch", V, (), np.int32)
        out_u = self._scratch("u", V, (3,))
        out_status = self._scratch("status", V, (), np.uint8)
        out_status[:] = 0
        out_f = self._scratch("f", V, (nets.shape[1] - 4,))
        iters = np.zeros(g.n_rays, np.int64)
        flags = self._output("flags", (Z * Y * X,), np.uint8, 0)  # written by invert
        et = self.elements
        invert(cr.ray_ptr, cr.patch, cr.face, cr.uv, k0, k1, labels, L.n_b, L.stride_a,
               L.stride_b, L.stride_k, L.t0, L.h, L.axis, L.cross, g.ray_origins(), offsets,
               self.face_axis, self.face_end, self.face_dom,
               nets, net_ptr, et.degrees, et.element_shape, et.element_offset, et.breaks,
               et.break_ptr, et.rational, et.domain, L.tol, o.max_iter, need_u,
               out_voxel, out_patch, out_u, out_status, out_f, iters, flags)
        c5 = clock()
        N = Z * Y * X
        dense = self._output("fields", (len(self.plans), N), np.float32, np.nan)
        self._fill_fields(t, pts, bez, offsets, out_voxel, out_patch, out_u, out_f, need_u,
                          dense)
        # a voxel whose inversion failed has no trustworthy parameters: NaN fields (and xi),
        # not the best iterate's values; its status stays in flags
        failed_at = (out_voxel[np.isin(out_status, FAILED_STATUSES)] if need_u
                     else out_voxel[:0])
        if len(failed_at):
            dense[:, failed_at] = np.nan
        xi = None
        if o.store_xi:
            xi = self._output("xi", (Z * Y * X, 3), np.float32, np.nan)
            xi[out_voxel] = out_u
            xi[failed_at] = np.nan
        c6 = clock()
        extended = int((out_status == STATUS_EXTENDED).sum()) if need_u else 0
        return RayOutputs(labels=labels, dense=dense, xi=xi, flags=flags, V=V,
                          counters=counters, k0=k0, k1=k1, iters=iters, need_u=need_u,
                          n_failed=len(failed_at), n_extended=extended,
                          seconds={"infill": c4 - c3, "inversion": c5 - c4,
                                   "fields": c6 - c5})

    @property
    def need_u(self) -> bool:
        """Whether the inversion must compute parametric coordinates (not only owners)."""
        o = self.options
        return o.interp == "exact" or o.store_xi or not self.single_element

    def _cuda_rays(self):
        if self._cuda is None:
            from .cuda.frames import CudaRays
            self._cuda = CudaRays(self)
        return self._cuda

    def _codes(self, source):
        """Derive-code table of the plans of one source field (rows into ``dense``)."""
        kind = self.model.fields[source].kind
        return derive_codes([(j, p.quantity) for j, p in enumerate(self.plans)
                             if p.source == source], kind)

    def _fill_fields(self, t, pts, bez, offsets, out_voxel, out_patch, out_u, out_f, need_u,
                     dense):
        """Evaluate, derive and store every planned field into ``dense`` (n, Z*Y*X)."""
        o, et = self.options, self.elements
        tables = (et.element_shape, et.element_offset, et.breaks, et.break_ptr)
        if o.interp == "exact":
            for s in self.cp_sources:
                scatter_fields(out_voxel, np.ascontiguousarray(out_f[:, self.cp_columns[s]]),
                               self._codes(s), dense)
            for s in self.gauss_sources:
                gauss_fields(out_voxel, out_patch, out_u, *tables, *self._gauss_tables(s),
                             *self._gauss_values(s, t), self._codes(s), dense)
            return
        owner = (out_voxel, out_patch, out_u, bool(need_u), *tables)
        for s in self.cp_sources + self.gauss_sources:
            ptr, idx, points, vals, codes = self._point_inputs(s, t, pts, bez)
            point_fields(offsets, *owner, *self._grid_args(), ptr, idx, points, vals,
                         o.shepard_power, o.interp == "nearest", codes, dense)

    def _gauss_tables(self, source) -> tuple[np.ndarray, ...]:
        """Gauss positions ``gu, gv, gw`` of a Gauss-point field and their Lagrange
        denominators ``du, dv, dw``."""
        g = [np.asarray(x, np.float64) for x in self.model.fields[source].gauss_points]
        return (*g, *(lagrange_denominators(x) for x in g))

    def _gauss_values(self, source, t) -> tuple[np.ndarray]:
        return (np.ascontiguousarray(self.model.fields[source].frame(t), np.float64),)

    def _grid_args(self) -> tuple:
        """``nx, ny, origin, h, axis`` of :func:`point_fields`."""
        g = self.grid
        return (g.shape[0], g.shape[1], np.asarray(g.origin, np.float64), g.spacing, g.axis)

    def _point_inputs(self, source, t, pts, bez) -> tuple[np.ndarray, ...]:
        """``ptr, idx, points, vals, codes`` of :func:`point_fields` for one source field."""
        m = self.model
        f = m.fields[source]
        if f.location == "control_points":
            ptr, idx, points, vals = self.support_ptr, self.support_idx, pts, f.frame(t)
        else:
            gp = self._gauss_positions(bez, f)
            ptr = np.arange(0, m.n_elements * gp.shape[1] + 1, gp.shape[1], dtype=np.int64)
            idx = np.arange(ptr[-1], dtype=np.int64)
            points, vals = gp.reshape(-1, 3), f.frame(t).reshape(-1, f.n_components)
        codes = self._codes(source)
        if self.options.interp == "nearest":
            # the nearest point's scalar is the scalar of its value: derive per point
            vals = np.stack([derive(vals, f.kind, self.plans[r].quantity)
                             for r in codes[:, 0]], axis=1)
            codes = np.stack([codes[:, 0], np.zeros_like(codes[:, 0]),
                              np.arange(len(codes))], axis=1)
        # C-contiguous, writable float64 (a model's frames may be read-only views): one
        # signature whatever the input
        return (ptr, idx, np.require(points, np.float64, ("C", "W")),
                np.require(vals, np.float64, ("C", "W")), codes)

    def _voxel_xyz(self, voxels):
        g = self.grid
        Z, Y, X = g.array_shape
        iz, rem = np.divmod(voxels, X * Y)
        iy, ix = np.divmod(rem, X)
        idx = np.stack([ix, iy, iz], axis=1)
        return np.asarray(g.origin) + (idx + 0.5) * g.spacing

    def _gauss_positions(self, bez, f):
        """Physical positions ``(E, G, 3)`` of a Gauss-point field's points.

        ``bez`` is the frame's extraction (geometry in columns 0-3, possibly
        followed by field columns).
        """
        from ..spline.evaluate import evaluate_bezier
        gu, gv, gw = (np.asarray(x, np.float64) for x in f.gauss_points)
        grid = np.stack(np.meshgrid(gu, gv, gw, indexing="ij"), -1).reshape(-1, 3)
        out = np.empty((self.model.n_elements, len(grid), 3))
        for blk, nets in zip(self.mesh.blocks, bez.elements):
            e = np.repeat(np.arange(blk.n_elements), len(grid))
            x = evaluate_bezier(nets[..., :4], np.tile(grid, (blk.n_elements, 1)), element=e)
            out[blk.elements] = x.reshape(blk.n_elements, len(grid), 3)
        return out


def voxelize(model, frame: int = 0, *, grid: VoxelGrid | None = None, backend: str = "cpu",
             **options) -> VoxelFrame:
    """Voxelize one frame of a model.

    Parameters
    ----------
    model : Model
    frame : int
    grid : VoxelGrid, optional
        Default: from the bounding box over all frames and ``resolution``.
    backend : {"cpu", "cuda", "auto"}
        Where the ray stages run (see :class:`Voxelizer`).
    **options
        Fields of :class:`VoxelizeOptions` (``resolution=256``,
        ``intersect="watertight"``, ``interp="exact"``, ``fields=None``, ...).

    Returns
    -------
    VoxelFrame
        ``labels`` (Z, Y, X) uint16/uint32 (0 outside, patch + 1 inside),
        ``fields`` name -> (Z, Y, X) float32 (NaN outside), ``xi`` optional,
        ``stats`` and per-phase ``timings``.
    """
    if "fields" in options and options["fields"] is not None:
        options["fields"] = tuple(options["fields"])
    return Voxelizer(model, VoxelizeOptions(**options), grid=grid,
                     backend=backend).frame(frame)
