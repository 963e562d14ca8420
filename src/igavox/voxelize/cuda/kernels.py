"""CUDA launch wrappers around the CPU kernels' own per-ray and per-voxel functions.

Every function called here is the ``numba.njit`` function that the CPU kernels
call (:func:`~igavox.voxelize.rays.infill.infill_ray`,
:func:`~igavox.voxelize.rays.invert.invert_rays`, the field ranges of
:mod:`~igavox.voxelize.rays.fields`, and through them the Bézier evaluators,
Newton, the recovery and the derived quantities).  numba-cuda compiles a
``njit`` function called from a kernel as a device function from the same
Python source, so the mathematics exists once; what is here is only the
thread mapping and the per-thread scratch (local arrays of compile-time
size).  The shared functions therefore allocate nothing and use the ``math``
module (numba-cuda has no NumPy scalar ufuncs).

Under the CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) a kernel runs as Python
and calls the compiled CPU functions; :func:`_shared` hands them the plain
NumPy arrays behind the simulator's array wrappers.

Importing this module imports ``numba.cuda`` (the caller checks it is usable).
"""

from __future__ import annotations

import math
import os

from numba import cuda, float64, int64

from ...spline._kernels import csr_row_into
from ...spline.detj import exact_element, screen_element
from ..bezeval import MAX_P1
from ..rays.fields import gauss_range, point_ray, scatter_range
from ..rays.infill import MAX_OPEN, infill_ray
from ..rays.invert import accept_radius, invert_rays
from ..intersect.watertight import raster_count_face, raster_fill_face

#: control-point field columns the inversion kernel carries (its ``fv`` scratch)
MAX_FIELD_COLUMNS = 32
#: Gauss points per direction of a Gauss-point field
MAX_GAUSS_1D = 6
_ACC = max(MAX_FIELD_COLUMNS, 6)
_WTS = MAX_GAUSS_1D ** 3

SIMULATOR = os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1"

#: threads per block of every launch
THREADS = 128


def blocks(n: int) -> int:
    """Blocks of :data:`THREADS` threads that cover ``n`` items (at least one)."""
    return max(1, (int(n) + THREADS - 1) // THREADS)


def _plain(a):
    """The NumPy array behind a simulator array (anything else unchanged)."""
    item = getattr(a, "_item", None)   # FakeWithinKernelCUDAArray
    if item is not None and hasattr(item, "_ary"):
        return item._ary
    ary = getattr(a, "_ary", None)     # FakeCUDAArray
    return a if ary is None else ary


def _shared(fn):
    """``fn`` as the kernels call it: itself on a GPU, a NumPy shim under the simulator."""
    if not SIMULATOR:
        return fn

    def call(*args):
        return fn(*[_plain(a) for a in args])
    call.__name__ = fn.__name__
    return call


_infill_ray = _shared(infill_ray)
_invert_rays = _shared(invert_rays)
_scatter_range = _shared(scatter_range)
_gauss_range = _shared(gauss_range)
_point_ray = _shared(point_ray)
_accept_radius = _shared(accept_radius)
_raster_count_face = _shared(raster_count_face)
_raster_fill_face = _shared(raster_fill_face)
_csr_row_into = _shared(csr_row_into)
_screen_element = _shared(screen_element)
_exact_element = _shared(exact_element)


@cuda.jit(cache=not SIMULATOR)
def extract_kernel(indptr, indices, data, X, out):
    """Net rows in a grid-stride loop: the Bézier extraction ``out = A @ X`` (the CPU's
    :func:`~igavox.spline._kernels.csr_matmul`), four columns at a time."""
    for r in range(cuda.grid(1), indptr.shape[0] - 1, cuda.gridsize(1)):
        for c0 in range(0, X.shape[1], 4):
            _csr_row_into(indptr, indices, data, X, out, r, c0, min(4, X.shape[1] - c0))


@cuda.jit(cache=not SIMULATOR)
def fold_screen_kernel(nets, tu, tv, tw, lo, hi, smin, smax, doubtful, n_doubtful):
    """Elements in a grid-stride loop: the fold check's screen
    (:func:`~igavox.spline.detj.screen_element`); the elements it cannot certify are
    appended to ``doubtful`` for :func:`fold_exact_kernel`."""
    if cuda.grid(1) < nets.shape[0]:
        h = cuda.local.array((4, 4), float64)
        dlo = cuda.local.array((3, 4), float64)
        dhi = cuda.local.array((3, 4), float64)
        J = cuda.local.array((3, 3), float64)
        A = cuda.local.array((3, 3), float64)
        E = cuda.local.array((3, 3), float64)
        blo = cuda.local.array(3, float64)
        bhi = cuda.local.array(3, float64)
        for e in range(cuda.grid(1), nets.shape[0], cuda.gridsize(1)):
            ok, lo[e], hi[e], centre = _screen_element(nets[e], tu, tv, tw, h, dlo, dhi, J, A,
                                                       E, blo, bhi)
            smin[e] = centre
            smax[e] = centre
            if not ok:
                doubtful[cuda.atomic.add(n_doubtful, 0, 1)] = e


@cuda.jit(cache=not SIMULATOR)
def fold_exact_kernel(nets, doubtful, n_doubtful, H, Hu, Hv, Hw, M, D, N, tabs,
                      lo, hi, smin, smax):
    """Worker ``w`` of ``H.shape[0]``: the exact Bernstein step
    (:func:`~igavox.spline.detj.exact_element`) on doubtful elements ``w, w + W, ...``,
    with its own slice of the scratch arrays (sized per block on the host)."""
    w = cuda.grid(1)
    W = H.shape[0]
    if w < W:
        for m in range(w, n_doubtful[0], W):
            e = doubtful[m]
            lo[e], hi[e], smin[e], smax[e] = _exact_element(nets[e], H[w], Hu[w], Hv[w], Hw[w],
                                                            M[w], D[w], N[w], tabs[w])


@cuda.jit(cache=not SIMULATOR)
def raster_count_kernel(tptr, TRI, VX, VY, na, nb, counts):
    """One thread per face: :func:`~igavox.voxelize.intersect.watertight.raster_count`."""
    x = cuda.grid(1)
    if x < tptr.shape[0] - 1:
        counts[x] = _raster_count_face(x, tptr, TRI, VX, VY, na, nb)


@cuda.jit(cache=not SIMULATOR)
def raster_fill_kernel(nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor, oa, ob, h,
                       na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent, o_flag, counters):
    """One thread per face: :func:`~igavox.voxelize.intersect.watertight.raster_fill`."""
    x = cuda.grid(1)
    if x < faces.shape[0]:
        Bs = cuda.local.array(MAX_P1, float64)
        dBs = cuda.local.array(MAX_P1, float64)
        Bt = cuda.local.array(MAX_P1, float64)
        dBt = cuda.local.array(MAX_P1, float64)
        ev = cuda.local.array(12, float64)
        _raster_fill_face(x, nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor,
                          oa, ob, h, na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent,
                          o_flag, counters, Bs, dBs, Bt, dBt, ev)


@cuda.jit(cache=not SIMULATOR)
def infill_kernel(ray_ptr, t, patch, entering, n_b, stride_a, stride_b, stride_k, n_k, t0, h,
                  labels, interval_k0, interval_k1, n_owned, counters):
    """One thread per ray: :func:`~igavox.voxelize.rays.infill.infill`."""
    r = cuda.grid(1)
    if r < ray_ptr.shape[0] - 1:
        open_patch = cuda.local.array(MAX_OPEN, int64)
        open_idx = cuda.local.array(MAX_OPEN, int64)
        _infill_ray(r, ray_ptr, t, patch, entering, n_b, stride_a, stride_b, stride_k, n_k,
                    t0, h, labels, interval_k0, interval_k1, n_owned, counters, open_patch,
                    open_idx)


@cuda.jit(cache=not SIMULATOR)
def invert_kernel(ray_ptr, patch, face, uv, interval_k0, interval_k1, labels, n_b, stride_a,
                  stride_b, stride_k, t0, h, axis, cross, ray_xy, offsets,
                  face_axis, face_end, face_dom,
                  nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational, dom,
                  tol, max_iter, do_invert,
                  out_voxel, out_patch, out_u, out_status, out_f, out_iters, out_flags):
    """One thread per ray: :func:`~igavox.voxelize.rays.invert.invert`."""
    r = cuda.grid(1)
    if r < ray_ptr.shape[0] - 1:
        x = cuda.local.array(3, float64)
        J = cuda.local.array((3, 3), float64)
        fv = cuda.local.array(MAX_FIELD_COLUMNS, float64)
        u = cuda.local.array(3, float64)
        B = cuda.local.array((3, MAX_P1), float64)
        dB = cuda.local.array((3, MAX_P1), float64)
        xc = cuda.local.array(3, float64)
        u_start = cuda.local.array(3, float64)
        hist = cuda.local.array((3, 3), float64)
        Jinv = cuda.local.array((3, 3), float64)
        ucorr = cuda.local.array(3, float64)
        u_lat = cuda.local.array(3, float64)
        u_near = cuda.local.array(3, float64)
        accept = _accept_radius(nets.shape[1] - 4, tol, h)
        _invert_rays(r, r + 1, ray_ptr, patch, face, uv, interval_k0, interval_k1, labels, n_b,
                     stride_a, stride_b, stride_k, t0, h, axis, cross, ray_xy, offsets,
                     face_axis, face_end, face_dom,
                     nets, net_ptr, degrees, elem_shape, elem_off, breaks, break_ptr, rational,
                     dom, tol, accept, max_iter, do_invert,
                     out_voxel, out_patch, out_u, out_status, out_f, out_iters, out_flags,
                     x, J, fv, u, B, dB, xc, u_start, hist, Jinv, ucorr, u_lat, u_near)


@cuda.jit(cache=not SIMULATOR)
def scatter_kernel(voxels, values, codes, dense):
    """One thread per voxel: :func:`~igavox.voxelize.rays.fields.scatter_fields`."""
    i = cuda.grid(1)
    if i < voxels.shape[0]:
        acc = cuda.local.array(_ACC, float64)
        _scatter_range(i, i + 1, voxels, values, codes, dense, acc)


@cuda.jit(cache=not SIMULATOR)
def gauss_kernel(voxels, patch, u, elem_shape, elem_off, breaks, break_ptr,
                 gu, gv, gw, du, dv, dw, values, codes, dense):
    """One thread per voxel: :func:`~igavox.voxelize.rays.fields.gauss_fields`."""
    i = cuda.grid(1)
    if i < voxels.shape[0]:
        Lu = cuda.local.array(MAX_GAUSS_1D, float64)
        Lv = cuda.local.array(MAX_GAUSS_1D, float64)
        Lw = cuda.local.array(MAX_GAUSS_1D, float64)
        wts = cuda.local.array(_WTS, float64)
        xi = cuda.local.array(3, float64)
        acc = cuda.local.array(_ACC, float64)
        _gauss_range(i, i + 1, voxels, patch, u, elem_shape, elem_off, breaks, break_ptr,
                     gu, gv, gw, du, dv, dw, values, codes, dense, Lu, Lv, Lw, wts, xi, acc)


@cuda.jit(cache=not SIMULATOR)
def point_kernel(offsets, voxels, patch, u, use_u, elem_shape, elem_off, breaks, break_ptr,
                 nx, ny, origin, h, axis, pts_ptr, pts_idx, pts, vals, power, nearest, codes,
                 dense):
    """One thread per ray: :func:`~igavox.voxelize.rays.fields.point_fields`."""
    r = cuda.grid(1)
    if r < offsets.shape[0] - 1:
        acc = cuda.local.array(_ACC, float64)
        xi = cuda.local.array(3, float64)
        c = cuda.local.array(3, float64)
        _point_ray(offsets[r], offsets[r + 1], voxels, patch, u, use_u, elem_shape, elem_off,
                   breaks, break_ptr, nx, ny, origin, h, axis, pts_ptr, pts_idx, pts, vals,
                   power, nearest, codes, dense, acc, xi, c)


@cuda.jit(cache=not SIMULATOR)
def xi_kernel(voxels, u, status, failed_codes, xi):
    """One thread per voxel: parametric coordinates into the dense ``xi`` (NaN where failed)."""
    i = cuda.grid(1)
    if i < voxels.shape[0]:
        v = voxels[i]
        bad = _is_failed(status[i], failed_codes)
        for d in range(3):
            xi[v, d] = math.nan if bad else u[i, d]


@cuda.jit(cache=not SIMULATOR)
def failed_kernel(voxels, status, failed_codes, dense):
    """One thread per voxel: NaN fields where the inversion failed (as the CPU path)."""
    i = cuda.grid(1)
    if i < voxels.shape[0] and _is_failed(status[i], failed_codes):
        v = voxels[i]
        for j in range(dense.shape[0]):
            dense[j, v] = math.nan


@cuda.jit(device=True)
def _is_failed(s, failed_codes):
    for j in range(failed_codes.shape[0]):
        if s == failed_codes[j]:
            return True
    return False


@cuda.jit(cache=not SIMULATOR)
def fill_kernel(a, value):
    """One thread per element of a 1-D array: ``a[:] = value`` (numba has no memset)."""
    i = cuda.grid(1)
    if i < a.shape[0]:
        a[i] = value


@cuda.jit(cache=not SIMULATOR)
def status_count_kernel(status, extended_code, failed_codes, counts):
    """``counts[0]`` += failed voxels, ``counts[1]`` += voxels on the extension."""
    i = cuda.grid(1)
    if i < status.shape[0]:
        s = status[i]
        if _is_failed(s, failed_codes):
            cuda.atomic.add(counts, 0, 1)
        elif s == extended_code:
            cuda.atomic.add(counts, 1, 1)
