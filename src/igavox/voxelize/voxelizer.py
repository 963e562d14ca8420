"""One frame of a model to voxel arrays: the path both the API and the CLI take.

:class:`Voxelizer` holds everything that is fixed over time (Bézier
extraction operators, patch and face tables, the grid, field plans and the
ray stages of one backend); :meth:`Voxelizer.frame` turns one frame into a
:class:`~.outputs.VoxelFrame`: extraction and fold check, allocation,
ray/face crossings (:mod:`.intersect`), then the ray stages (infill,
inversion, fields) of :class:`~.rays.cpu.CpuRays` or
:class:`~.cuda.rays.CudaRays`, which share one interface.  :func:`voxelize`
is the one-call convenience.  docs/architecture.md walks a frame through the
stages.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..errors import IgavoxError
from ..grid import VoxelGrid, make_grid, model_bounds
from ..jit import compile_seconds, work_clock
from ..spline.extraction import SIDES, BezierMesh
from ..spline.quadrature import face_signed_volumes
from .bezeval import ElementTable
from .options import PHASES, VoxelizeOptions, plan_fields
from .outputs import VoxelFrame
from .rays.field_inputs import FieldInputs
from .rays.infill import overlap_pairs

__all__ = ["Voxelizer", "voxelize", "FaceTable"]


class FaceTable(NamedTuple):
    """Per boundary face: the parametric axis it is normal to, which end of it, and the
    domain of its element (what the inversion's entry points are computed from)."""

    axis: np.ndarray     # (F,) int64
    end: np.ndarray      # (F,) int64: 0 at the lower end of ``axis``, 1 at the upper
    domain: np.ndarray   # (F, 3, 2) float64

    @classmethod
    def of(cls, mesh) -> "FaceTable":
        F = mesh.n_faces
        axis = np.empty(F, np.int64)
        end = np.empty(F, np.int64)
        dom = np.empty((F, 3, 2))
        for k, fb in enumerate(mesh.face_blocks):
            sl = slice(mesh.face_offsets[k], mesh.face_offsets[k + 1])
            ax = np.array([SIDES[s] for s in fb.side]).reshape(-1, 2)
            axis[sl] = ax[:, 0]
            end[sl] = ax[:, 1]
            dom[sl] = mesh.blocks[fb.block].domain[fb.element]
        return cls(axis=axis, end=end, domain=dom)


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
        Return output arrays from a ring of ``in_flight`` sets, each overwritten
        ``in_flight`` frames later: saves the page faults of fresh 100 MB arrays
        per frame when the caller is done with a frame by then (sequential mode:
        one frame written while the next is computed).
    backend : {"cpu", "cuda", "auto"}
        Where the ray stages run (:mod:`igavox.voxelize.cuda`); ``auto`` takes a
        usable GPU, else the CPU.  The values agree to float rounding.
    defer : bool
        GPU batch mode: :meth:`frame` returns while the frame's copies to the
        host are still running; :meth:`VoxelFrame.ready` completes it.
    in_flight : int
        Frames whose outputs are alive at once: the sets of reused outputs (CPU and
        GPU), and in GPU batch mode the frames whose outputs the device keeps.
    orientation : (n_patches,) float64, optional
        The patches' handedness (+1 / -1) if known (a Dask worker gets the
        driver's); by default from the first frame voxelized.
    """

    def __init__(self, model, options: VoxelizeOptions | None = None, *,
                 grid: VoxelGrid | None = None, frames: Sequence[int] | None = None,
                 reuse_outputs: bool = False, backend: str = "cpu", defer: bool = False,
                 in_flight: int = 1, orientation=None):
        from .cuda import resolve_backend
        self.backend, self.backend_name = resolve_backend(backend)
        self.defer = defer and self.backend == "cuda"
        #: frames whose outputs are alive at once (one written while the next is
        #: computed: 2; GPU batch mode: the queue depth + 2)
        self.in_flight = max(1, int(in_flight))
        self.model = model
        self.options = options or VoxelizeOptions()
        o = self.options
        self.mesh = BezierMesh(model)
        self.elements = ElementTable(model, self.mesh)
        frames = list(range(model.n_frames)) if frames is None else list(frames)
        if grid is None:
            try:
                grid = make_grid(model_bounds(model, self.mesh, frames),
                                 resolution=o.resolution if o.voxel_size is None else None,
                                 voxel_size=o.voxel_size, padding=o.padding,
                                 ray_axis=o.ray_axis)
            except IgavoxError as exc:        # say which model the grid was sized for
                raise IgavoxError(f"{model.source}: {exc}") from None
        self.grid = grid
        self.plans = plan_fields(model, o.fields)
        self.faces = FaceTable.of(self.mesh)
        self.field_inputs = FieldInputs(model, self.mesh, self.plans, o.interp)
        self.single_element = bool(np.all(self.elements.element_shape.prod(axis=1) == 1))
        self.labels_dtype = np.uint16 if model.n_patches < 65535 else np.uint32
        self.reuse_outputs = reuse_outputs
        self._orientation = (None if orientation is None
                             else np.asarray(orientation, np.float64))
        if self.backend == "cuda":
            from .cuda.rays import CudaRays
            self.rays = CudaRays(self)
        else:
            from .rays.cpu import CpuRays
            self.rays = CpuRays(self)

    @property
    def need_u(self) -> bool:
        """Whether the inversion must compute parametric coordinates (not only owners)."""
        o = self.options
        return o.interp == "exact" or o.store_xi or not self.single_element

    def orientation(self, frame_h_faces) -> np.ndarray:
        """+1 for right-handed patches, -1 for left-handed (sign of int det J).

        Handedness cannot change over time unless a patch folds (then parity has
        no meaning anyway), so it is computed on the first frame voxelized.
        """
        if self._orientation is None:
            vol = face_signed_volumes(self.mesh, frame_h_faces, self.model.n_patches)
            self._orientation = np.where(vol < 0, -1.0, 1.0)
        return self._orientation

    # ---------------------------------------------------------------- frames
    def frame(self, t: int) -> VoxelFrame:
        """Voxelize frame ``t``."""
        from .intersect.faces import find_crossings
        o, m, rays = self.options, self.model, self.rays
        timings = dict.fromkeys(PHASES, 0.0)
        # phases on a clock that stops while numba compiles: a first run's compile is
        # booked as "compile", not as inversion
        clock = work_clock
        compile0 = compile_seconds()
        c0 = clock()
        pts = m.check_frame(t)
        bez, nets, net_ptr = rays.extract(pts, self.field_inputs.extraction_columns(t))
        orient = self.orientation(bez.faces)
        c1 = clock()
        rays.allocate()
        c2 = clock()
        cr = find_crossings(self.mesh, bez, self.grid, method=o.intersect,
                            orientation=orient, tolerance=o.tolerance, seed=o.seed,
                            raster=rays.raster)
        # the fold check: done on the CPU during extraction; the GPU ran it while the
        # host found the crossings, and the wait for it is booked as extraction
        f0 = clock()
        folds = rays.folds()
        fold_s = clock() - f0
        c3 = clock()
        out = rays.run(t, pts, bez, nets, net_ptr, cr, clock)
        timings.update(extraction=c1 - c0 + fold_s, allocation=c2 - c1,
                       intersection=c3 - c2 - fold_s)
        frame = VoxelFrame(labels=None, fields={}, xi=None, flags=None, stats={},
                           timings=timings)

        def finish():
            out.wait()   # a GPU frame in flight: its copies to the host are done
            self._assemble(frame, out, cr, folds)
            timings["compile"] = compile_seconds() - compile0
        if self.defer and out.in_flight:
            frame.finish_later(finish)   # completed by VoxelFrame.ready() (the store writer)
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
