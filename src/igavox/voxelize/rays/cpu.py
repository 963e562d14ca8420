"""One frame's per-topology stages on the CPU: extraction, fold check, infill, inversion, fields.

:class:`CpuRays` is the CPU twin of :class:`~igavox.voxelize.cuda.rays.CudaRays`;
the :class:`~igavox.voxelize.voxelizer.Voxelizer` holds one of the two and
calls the same methods on either:

``extract(pts, F)``
    The frame's Bézier extraction; returns ``(bez, nets, net_ptr)``.
``folds()``
    The certified fold check of the frame extracted last (on the CPU it ran
    inside ``extract``: its time is extraction time).
``allocate()``
    Zero the label buffer (its page faults are the allocation phase).
``raster``
    The watertight rasterizer ``find_crossings`` uses (``None``: the CPU kernels).
``run(t, pts, bez, nets, net_ptr, cr, clock)``
    Infill, inversion and fields; returns :class:`~igavox.voxelize.outputs.RayOutputs`.
"""

from __future__ import annotations

import numpy as np

from ...spline.folds import jacobian_sign_ranges
from ..outputs import RayLayout, RayOutputs
from .field_inputs import point_grid_args
from .fields import gauss_fields, point_fields, scatter_fields
from .infill import infill
from .invert import invert
from .pointinv import FAILED_STATUSES, STATUS_EXTENDED

__all__ = ["CpuRays"]


class CpuRays:
    """The ray stages of a :class:`~igavox.voxelize.voxelizer.Voxelizer`'s frames on the CPU.

    Parameters
    ----------
    vox : Voxelizer
        Read for its public per-topology state (model, mesh, elements, grid,
        options, plans, field inputs, face tables, output settings).
    """

    name = "cpu"
    raster = None

    def __init__(self, vox):
        self.vox = vox
        self.layout = RayLayout.of(vox.grid, vox.options.inversion_tolerance)
        #: the extraction of the frame voxelized last (its buffers serve the next frame)
        self.bez = None
        self._folds = None
        #: with ``reuse_outputs``: ``vox.in_flight`` sets of dense outputs used in turn, so
        #: that the store writes one frame's arrays while the next frame fills another set
        self._slot = -1
        self._labels: dict[int, np.ndarray] = {}
        self._outputs: dict[tuple[str, int], np.ndarray] = {}
        self._compact: dict[str, np.ndarray] = {}

    # ---------------------------------------------------------------- buffers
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
        if not self.vox.reuse_outputs:
            return np.full(shape, fill, dtype)
        key = (name, self._slot)
        a = self._outputs.get(key)
        if a is None or a.shape != shape or a.dtype != dtype:
            a = self._outputs[key] = np.empty(shape, dtype)
        a.fill(fill)
        return a

    # ------------------------------------------------------------ the stages
    def extract(self, pts, F):
        """Extraction of a frame (``F``: control-point field columns or ``None``) and its
        certified fold check (Bernstein bounds of det J, so a fold between samples counts)."""
        vox = self.vox
        # nets are internal to the frame: reuse the buffers of the previous frame
        self.bez = vox.mesh.extract(pts, fields=F, out=self.bez)
        nets, net_ptr = vox.elements.flat_nets(self.bez)
        self._folds = jacobian_sign_ranges(vox.mesh, self.bez, n_patches=vox.model.n_patches)
        return self.bez, nets, net_ptr

    def folds(self):
        """The fold report of the frame extracted last."""
        return self._folds

    def allocate(self) -> None:
        """Start a frame: the next set of outputs, its labels zeroed."""
        Z, Y, X = self.vox.grid.array_shape
        self._slot = (self._slot + 1) % max(1, self.vox.in_flight)
        labels = self._labels.get(self._slot)
        if labels is None or labels.size != Z * Y * X:
            # (another size: the grid of a slab of another thickness; a frame being
            # written keeps its own buffer alive)
            self._labels[self._slot] = np.zeros(Z * Y * X, self.vox.labels_dtype)
        else:
            labels[:] = 0

    def run(self, t, pts, bez, nets, net_ptr, cr, clock) -> RayOutputs:
        """Infill, inversion and fields of frame ``t``."""
        vox = self.vox
        o, g, L = vox.options, vox.grid, self.layout
        Z, Y, X = g.array_shape
        c3 = clock()
        labels = self._labels[self._slot]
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
        need_u = vox.need_u
        out_voxel = self._scratch("voxel", V, (), np.int64)
        out_patch = self._scratch("patch", V, (), np.int32)
        out_u = self._scratch("u", V, (3,))
        out_status = self._scratch("status", V, (), np.uint8)
        out_status[:] = 0
        out_f = self._scratch("f", V, (nets.shape[1] - 4,))
        iters = np.zeros(g.n_rays, np.int64)
        flags = self._output("flags", (Z * Y * X,), np.uint8, 0)  # written by invert
        et, ft = vox.elements, vox.faces
        invert(cr.ray_ptr, cr.patch, cr.face, cr.uv, k0, k1, labels, L.n_b, L.stride_a,
               L.stride_b, L.stride_k, L.t0, L.h, L.axis, L.cross, g.ray_origins(), offsets,
               ft.axis, ft.end, ft.domain,
               nets, net_ptr, et.degrees, et.element_shape, et.element_offset, et.breaks,
               et.break_ptr, et.rational, et.domain, L.tol, o.max_iter, need_u,
               out_voxel, out_patch, out_u, out_status, out_f, iters, flags)
        c5 = clock()
        N = Z * Y * X
        dense = self._output("fields", (len(vox.plans), N), np.float32, np.nan)
        self._fields(t, pts, bez, offsets, out_voxel, out_patch, out_u, out_f, need_u, dense)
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

    def _fields(self, t, pts, bez, offsets, out_voxel, out_patch, out_u, out_f, need_u, dense):
        """Evaluate, derive and store every planned field into ``dense`` (n, Z*Y*X)."""
        vox = self.vox
        o, et, fi = vox.options, vox.elements, vox.field_inputs
        tables = (et.element_shape, et.element_offset, et.breaks, et.break_ptr)
        if o.interp == "exact":
            for s in fi.cp_sources:
                scatter_fields(out_voxel, np.ascontiguousarray(out_f[:, fi.cp_columns[s]]),
                               fi.codes(s), dense)
            for s in fi.gauss_sources:
                gauss_fields(out_voxel, out_patch, out_u, *tables, *fi.gauss_tables(s),
                             *fi.gauss_values(s, t), fi.codes(s), dense)
            return
        owner = (out_voxel, out_patch, out_u, bool(need_u), *tables)
        for s in fi.cp_sources + fi.gauss_sources:
            ptr, idx, points, vals, codes = fi.point_inputs(s, t, pts, bez)
            point_fields(offsets, *owner, *point_grid_args(vox.grid), ptr, idx, points, vals,
                         o.shepard_power, o.interp == "nearest", codes, dense)
