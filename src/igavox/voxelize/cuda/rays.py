"""One frame's ray stages on the GPU: the device side of :class:`~..voxelizer.Voxelizer`.

The watertight rasterization (:class:`~.raster.CudaRaster`) runs on the
device too, between the host's tessellation and its ordering of the crossings
along the rays.

Per topology (once): the element and face tables, the ray origins, the field
support tables.  Per frame: the Bézier nets are on the device already
(:class:`~.geometry.CudaGeometry`) and the crossings go up; infill,
inversion (with the exact control-point fields), Gauss-point, Shepard or
nearest fields, the NaN of failed voxels and ``xi`` run on the compute
stream; the outputs (labels, fields, flags, ``xi``, counters) come back on a
copy stream into pinned host buffers.  A frame has one of ``in_flight`` output
slots: in batch mode the host goes on with the next frame's faces and
crossings, and the GPU with its kernels, while the copies run.
"""

from __future__ import annotations

import numpy as np
from numba import cuda

from ...errors import IgavoxError
from ...spline.extraction import BezierFrame
from ..outputs import RayLayout, RayOutputs
from ..rays.field_inputs import point_grid_args
from ..rays.pointinv import FAILED_STATUSES, STATUS_EXTENDED
from . import kernels as K
from .geometry import CudaGeometry
from .raster import CudaRaster


class _Slot:
    """Device outputs of one frame and the pinned host buffers they are copied into."""

    def __init__(self, N, n_fields, labels_dtype, store_xi, n_rays):
        self.d = {"labels": cuda.device_array(N, labels_dtype),
                  "dense": cuda.device_array((n_fields, N), np.float32),
                  "flags": cuda.device_array(N, np.uint8),
                  "counters": cuda.device_array((n_rays, 3), np.int64),
                  "iters": cuda.device_array(n_rays, np.int64),
                  "counts": cuda.device_array(2, np.int64)}
        if store_xi:
            self.d["xi"] = cuda.device_array((N, 3), np.float32)
        self.h = {k: cuda.pinned_array(a.shape, a.dtype) for k, a in self.d.items()}
        self.k = None      # the crossings' interval tables, sized per frame
        self.done = None   # event: this slot's copies to the host have finished
        self.stream = cuda.stream()

    def interval_buffers(self, H):
        if self.k is None or self.k[0].shape[0] < H:
            n = max(H, int(1.25 * (0 if self.k is None else self.k[0].shape[0])))
            self.k = tuple(cuda.device_array(n, np.int64) for _ in range(2))
            self.hk = tuple(cuda.pinned_array(n, np.int64) for _ in range(2))
        return tuple(a[:H] for a in self.k)


class CudaRays:
    """The ray stages of :class:`~igavox.voxelize.voxelizer.Voxelizer` frames on the GPU
    (the interface of :class:`~igavox.voxelize.rays.cpu.CpuRays`)."""

    name = "cuda"

    def __init__(self, vox):
        o = vox.options
        fi = vox.field_inputs
        if o.interp == "exact" and fi.n_cp_columns > K.MAX_FIELD_COLUMNS:
            raise IgavoxError(f"--backend cuda carries at most {K.MAX_FIELD_COLUMNS} "
                              f"control-point field components in the inversion kernel; "
                              f"this run asks for {fi.n_cp_columns}: fewer --field, or "
                              "--backend cpu")
        for s in fi.gauss_sources:
            n = max(len(g) for g in vox.model.fields[s].gauss_points)
            if n > K.MAX_GAUSS_1D:
                raise IgavoxError(f"--backend cuda: field {s!r} has {n} Gauss points per "
                                  f"direction, the kernels at most {K.MAX_GAUSS_1D}; use "
                                  "--backend cpu")
        self.vox = vox
        self.stream = cuda.stream()
        self.raster = CudaRaster(self.stream)
        self.geometry = CudaGeometry(vox.mesh, self.stream)
        g, et = vox.grid, vox.elements
        up = cuda.to_device
        a, b = g.cross_axes
        self.topo = {name: up(np.ascontiguousarray(arr)) for name, arr in {
            "degrees": et.degrees, "elem_shape": et.element_shape,
            "elem_off": et.element_offset, "breaks": et.breaks, "break_ptr": et.break_ptr,
            "rational": et.rational, "dom": et.domain, "face_axis": vox.faces.axis,
            "face_end": vox.faces.end, "face_dom": vox.faces.domain,
            "cross": np.array([a, b], np.int64), "ray_xy": g.ray_origins(),
            "failed": np.array(FAILED_STATUSES, np.uint8)}.items()}
        if o.interp != "exact" and fi.cp_sources:
            self.topo["support_ptr"] = up(fi.support_ptr)
            self.topo["support_idx"] = up(fi.support_idx)
        self.gauss = {s: tuple(up(x) for x in fi.gauss_tables(s)) for s in fi.gauss_sources}
        self.codes = {s: up(fi.codes(s)) for s in fi.cp_sources + fi.gauss_sources}
        self.layout = RayLayout.of(g, o.inversion_tolerance)
        self.slots: list[_Slot] = []
        self.n_frames = 0
        self.compact: dict[str, object] = {}

    # --------------------------------------------------------------- buffers
    def _slot(self) -> _Slot:
        vox = self.vox
        k = self.n_frames % vox.in_flight
        self.n_frames += 1
        if k == len(self.slots):
            g = vox.grid
            self.slots.append(_Slot(int(np.prod(g.array_shape)), len(vox.plans),
                                    vox.labels_dtype, vox.options.store_xi, g.n_rays))
        slot = self.slots[k]
        if slot.done is not None:   # its previous frame's copies must be complete
            slot.done.synchronize()
        return slot

    def _compact(self, name, n, tail=(), dtype=np.float64):
        a = self.compact.get(name)
        if a is None or a.shape[0] < n or a.shape[1:] != tuple(tail):
            rows = max(n, int(1.25 * (0 if a is None else a.shape[0])), 1)
            a = self.compact[name] = cuda.device_array((rows,) + tuple(tail), dtype)
        return a[:n]

    # ----------------------------------------------------------------- frame
    def extract(self, pts, F):
        """The element nets on the device (their fold check starts there too); the host
        extracts the boundary faces its tessellation needs, and the element nets only
        where Gauss-point positions are needed (``shepard``/``nearest`` modes)."""
        vox = self.vox
        nets = self.geometry.extract(vox.mesh.homogeneous_input(pts, F))
        bez = (vox.mesh.extract(pts)
               if vox.options.interp != "exact" and vox.field_inputs.gauss_sources
               else BezierFrame(elements=None, faces=vox.mesh.extract_faces(pts)))
        return bez, nets, self.geometry.d_net_ptr

    def folds(self):
        """The fold report of the frame extracted last (waits for the device)."""
        return self.geometry.folds(self.vox.model.n_patches)

    def allocate(self) -> None:
        """Nothing: the outputs live in the frame's slot, zeroed by its kernels."""

    def run(self, t, pts, bez, nets, net_ptr, cr, clock):
        """Infill, inversion and fields of frame ``t`` (see :meth:`CpuRays.run`);
        ``nets`` and ``net_ptr`` are device arrays (:meth:`CudaGeometry.extract`)."""
        vox, o, g = self.vox, self.vox.options, self.vox.grid
        T, st = self.topo, self.stream
        Z, Y, X = g.array_shape
        N = Z * Y * X
        c3 = clock()
        slot = self._slot()
        d = slot.d
        up = cuda.to_device
        ray_ptr, ct, cpatch = up(cr.ray_ptr, stream=st), up(cr.t, stream=st), up(cr.patch, stream=st)
        entering = up(np.ascontiguousarray(cr.entering), stream=st)
        k0, k1 = slot.interval_buffers(cr.n_crossings)
        K.fill_kernel[K.blocks(N), K.THREADS, st](d["labels"], 0)
        K.fill_kernel[K.blocks(N), K.THREADS, st](d["flags"], 0)
        n_owned = cuda.device_array(g.n_rays, np.int64, stream=st)
        L = self.layout
        K.infill_kernel[K.blocks(g.n_rays), K.THREADS, st](
            ray_ptr, ct, cpatch, entering, L.n_b, L.stride_a, L.stride_b, L.stride_k, L.n_k,
            L.t0, L.h, d["labels"], k0, k1, n_owned, d["counters"])
        # the compact outputs are sized by the owned voxels: the one sync of a frame
        owned = n_owned.copy_to_host(stream=st)
        st.synchronize()
        offsets = np.r_[0, np.cumsum(owned)].astype(np.int64)
        V = int(offsets[-1])
        c4 = clock()
        need_u = vox.need_u
        d_offsets = up(offsets, stream=st)
        out_voxel = self._compact("voxel", V, (), np.int64)
        out_patch = self._compact("patch", V, (), np.int32)
        out_u = self._compact("u", V, (3,))
        out_status = self._compact("status", V, (), np.uint8)
        if V:
            K.fill_kernel[K.blocks(V), K.THREADS, st](out_status, 0)
        out_f = self._compact("f", V, (nets.shape[1] - 4,))
        d_nets, d_net_ptr = nets, net_ptr   # on the device already (CudaGeometry.extract)
        ev = [cuda.event() for _ in range(3)]
        ev[0].record(st)
        K.invert_kernel[K.blocks(g.n_rays), K.THREADS, st](
            ray_ptr, cpatch, up(cr.face, stream=st), up(cr.uv, stream=st), k0, k1, d["labels"],
            L.n_b, L.stride_a, L.stride_b, L.stride_k, L.t0, L.h, L.axis, T["cross"],
            T["ray_xy"], d_offsets, T["face_axis"], T["face_end"], T["face_dom"],
            d_nets, d_net_ptr, T["degrees"], T["elem_shape"], T["elem_off"], T["breaks"],
            T["break_ptr"], T["rational"], T["dom"], L.tol, o.max_iter, need_u,
            out_voxel, out_patch, out_u, out_status, out_f, d["iters"], d["flags"])
        ev[1].record(st)
        self._fields(t, pts, bez, d_offsets, out_voxel, out_patch, out_u, out_f, out_status,
                     need_u, d, V)
        ev[2].record(st)
        # copies to the host on the slot's stream, after the compute stream's work
        cs = slot.stream
        ev[2].wait(cs)
        for name, arr in d.items():
            arr.copy_to_host(slot.h[name], stream=cs)
        k0.copy_to_host(slot.hk[0][:cr.n_crossings], stream=cs)
        k1.copy_to_host(slot.hk[1][:cr.n_crossings], stream=cs)
        slot.done = cuda.event()
        slot.done.record(cs)
        c5 = clock()

        def wait(rays):
            slot.done.synchronize()
            h = slot.h
            fresh = not vox.reuse_outputs   # the slot's buffers serve the next frames
            take = (lambda x: x.copy()) if fresh else (lambda x: x)
            rays.labels, rays.dense, rays.flags = take(h["labels"]), take(h["dense"]), take(
                h["flags"])
            rays.xi = take(h["xi"]) if o.store_xi else None
            rays.counters, rays.iters = h["counters"].copy(), h["iters"].copy()
            rays.k0 = slot.hk[0][:cr.n_crossings].copy()
            rays.k1 = slot.hk[1][:cr.n_crossings].copy()
            rays.n_failed, rays.n_extended = (int(x) for x in h["counts"])
            if not need_u:
                rays.n_failed = rays.n_extended = 0
            rays.fresh = fresh
            rays.seconds = {"infill": c4 - c3,
                            "inversion": ev[0].elapsed_time(ev[1]) / 1e3 if V else 0.0,
                            "fields": ev[1].elapsed_time(ev[2]) / 1e3 if V else 0.0,
                            "transfer": c5 - c4}
        rays = RayOutputs(V=V, need_u=need_u, _wait=wait)
        if not vox.defer:
            rays.wait()
        return rays

    def _fields(self, t, pts, bez, offsets, out_voxel, out_patch, out_u, out_f, out_status,
                need_u, d, V):
        """Fields on the compute stream (the twin of :meth:`CpuRays._fields`)."""
        vox, o, T, st = self.vox, self.vox.options, self.topo, self.stream
        fi = vox.field_inputs
        up = cuda.to_device
        dense = d["dense"]
        for j in range(dense.shape[0]):
            K.fill_kernel[K.blocks(dense.shape[1]), K.THREADS, st](dense[j], np.nan)
        tables = (T["elem_shape"], T["elem_off"], T["breaks"], T["break_ptr"])
        nb = K.blocks(V)
        if V and o.interp == "exact":
            for s in fi.cp_sources:
                cols = fi.cp_columns[s]
                K.scatter_kernel[nb, K.THREADS, st](out_voxel, out_f[:, cols], self.codes[s],
                                                   dense)
            for s in fi.gauss_sources:
                (vals,) = fi.gauss_values(s, t)
                K.gauss_kernel[nb, K.THREADS, st](out_voxel, out_patch, out_u, *tables,
                                                 *self.gauss[s], up(vals, stream=st),
                                                 self.codes[s], dense)
        elif V:
            g = vox.grid
            nx, ny, origin, h, axis = point_grid_args(vox.grid)
            for s in fi.cp_sources + fi.gauss_sources:
                ptr, idx, points, vals, codes = fi.point_inputs(s, t, pts, bez)
                if vox.model.fields[s].location == "control_points":
                    ptr, idx = T["support_ptr"], T["support_idx"]
                else:
                    ptr, idx = up(ptr, stream=st), up(idx, stream=st)
                K.point_kernel[K.blocks(g.n_rays), K.THREADS, st](
                    offsets, out_voxel, out_patch, out_u, bool(need_u), *tables, nx, ny,
                    up(origin, stream=st), h, axis, ptr, idx, up(points, stream=st),
                    up(vals, stream=st), float(o.shepard_power), o.interp == "nearest",
                    up(codes, stream=st), dense)
        counts = d["counts"]
        K.fill_kernel[1, K.THREADS, st](counts, 0)
        if V and need_u:
            K.failed_kernel[nb, K.THREADS, st](out_voxel, out_status, T["failed"], dense)
            K.status_count_kernel[nb, K.THREADS, st](out_status, np.uint8(STATUS_EXTENDED),
                                                    T["failed"], counts)
        if o.store_xi:
            xi = d["xi"]
            flat = xi.reshape(xi.shape[0] * 3)
            K.fill_kernel[K.blocks(flat.shape[0]), K.THREADS, st](flat, np.nan)
            if V:
                K.xi_kernel[nb, K.THREADS, st](out_voxel, out_u, out_status, T["failed"], xi)
