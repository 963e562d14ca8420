"""Per frame on the GPU, before the ray stages: the Bézier extraction and the fold check.

The extraction operators (one CSR matrix per element block), the screen's
Bernstein tables and the exact step's scratch are uploaded or allocated once
per topology (:class:`CudaGeometry`); per frame only the homogeneous control
points (and control-point fields) go up.  The element nets then stay on the
device for the inversion; the host extracts only the boundary faces
(:meth:`~igavox.spline.extraction.BezierMesh.extract_faces`, the same rows of
the same operators, bit for bit), which its tessellation and crossings need.

The fold check runs the CPU's own per-element functions
(:mod:`igavox.spline.detj`): the screen on every element, the exact Bernstein
step on the elements the screen leaves, then the per-element bounds come back
and the host classifies the patches (:func:`~igavox.spline.folds.classify_folds`);
the rare doubtful elements that need subdivision have their nets copied back.
"""

from __future__ import annotations

import numpy as np
from numba import cuda

from ...spline.detj import exact_scratch_shapes
from ...spline.folds import classify_folds, screen_tables
from ..bezeval import net_layout
from . import kernels as K

#: scratch bytes of the exact step's workers per block (they loop over the doubtful
#: elements): 64 MB holds ~1,000 tricubic-rational or ~3,500 triquadratic workers
_EXACT_SCRATCH_BYTES = 64 << 20

#: thread blocks of the grid-stride loops (extraction, screen): enough to fill a GPU
#: (a thread per row of the heart, about 20 rows per thread of the aorta); under the
#: simulator, where every thread is a Python thread, two blocks
_GRID_BLOCKS = 2 if K.SIMULATOR else 2048
#: the exact step's workers under the simulator (on a GPU: as many as the scratch holds)
_SIM_WORKERS = 64


class _Block:
    """One element block's device tables."""

    def __init__(self, blk, row0, e0):
        op = blk.operator
        self.blk, self.row0, self.e0 = blk, int(row0), int(e0)
        self.rows = op.shape[0]
        self.op = tuple(cuda.to_device(np.ascontiguousarray(a))
                        for a in (op.indptr, op.indices, op.data))
        self.tabs = tuple(cuda.to_device(t) for t in screen_tables(blk))
        shapes = exact_scratch_shapes(*blk.net_shape)
        per_worker = sum(int(np.prod(s)) for s in shapes) * 8
        self.workers = int(max(1, min(blk.n_elements, _EXACT_SCRATCH_BYTES // per_worker,
                                      _SIM_WORKERS if K.SIMULATOR else blk.n_elements)))
        self.scratch = tuple(cuda.device_array((self.workers,) + s) for s in shapes)
        self.doubtful = cuda.device_array(blk.n_elements, np.int64)
        self.n_doubtful = cuda.device_array(1, np.int64)


class CudaGeometry:
    """Extraction and fold check of each frame on the device (see the module notes)."""

    def __init__(self, mesh, stream):
        self.mesh, self.stream = mesh, stream
        self.row_start, self.net_ptr = net_layout(mesh)
        e0 = np.cumsum([0] + [b.n_elements for b in mesh.blocks])
        self.blocks = [_Block(b, self.row_start[k], e0[k]) for k, b in enumerate(mesh.blocks)]
        self.d_net_ptr = cuda.to_device(self.net_ptr)
        E = mesh.n_elements
        self.bounds = cuda.device_array((4, E))      # lo, hi, smin, smax per element
        self.h_bounds = cuda.pinned_array((4, E))
        self.nets = None
        self.ready = None

    def _net_buffer(self, K):
        rows = int(self.row_start[-1])
        if self.nets is None or self.nets.shape[1] != K:
            self.nets = cuda.device_array((rows, K))
        return self.nets

    def extract(self, X):
        """Queue frame ``X`` (``(N, 4 + C)`` homogeneous control points and fields):
        the element nets (device ``(rows, 4 + C)``, kept for the ray stages) and the fold
        check's per-element bounds (copied to the host when :meth:`folds` asks)."""
        st = self.stream
        d_X = cuda.to_device(np.ascontiguousarray(X), stream=st)
        nets = self._net_buffer(X.shape[1])
        lo, hi, smin, smax = (self.bounds[i] for i in range(4))
        for b in self.blocks:
            out = nets[b.row0:b.row0 + b.rows]
            K.extract_kernel[min(K.blocks(b.rows), _GRID_BLOCKS), K.THREADS, st](*b.op, d_X, out)
            E = b.blk.n_elements
            nets5 = out.reshape((E,) + b.blk.net_shape + (X.shape[1],))
            sl = slice(b.e0, b.e0 + E)
            K.fill_kernel[1, K.THREADS, st](b.n_doubtful, 0)
            K.fold_screen_kernel[min(K.blocks(E), _GRID_BLOCKS), K.THREADS, st](
                nets5, *b.tabs, lo[sl], hi[sl], smin[sl], smax[sl], b.doubtful, b.n_doubtful)
            K.fold_exact_kernel[K.blocks(b.workers), K.THREADS, st](
                nets5, b.doubtful, b.n_doubtful, *b.scratch, lo[sl], hi[sl], smin[sl],
                smax[sl])
        self.bounds.copy_to_host(self.h_bounds, stream=st)
        self.ready = cuda.event()
        self.ready.record(st)
        return nets

    def folds(self, n_patches):
        """The frame's :class:`~igavox.spline.folds.FoldCheck` (waits for the bounds)."""
        self.ready.synchronize()
        lo, hi, smin, smax = (self.h_bounds[i].copy() for i in range(4))

        def net_of(b, r):   # a doubtful element's net, for the host's subdivision
            blk = self.blocks[b]
            n = int(np.prod(blk.blk.net_shape))
            rows = self.nets[blk.row0 + r * n:blk.row0 + (r + 1) * n].copy_to_host()
            return np.ascontiguousarray(rows.reshape(blk.blk.net_shape + (rows.shape[1],)))
        return classify_folds(self.mesh, lo, hi, smin, smax, net_of, n_patches=n_patches)
