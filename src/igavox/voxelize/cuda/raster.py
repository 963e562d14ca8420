"""The watertight rasterization on the GPU: the CPU kernels' counting and fill passes
(:func:`~igavox.voxelize.intersect.watertight.raster_count`,
:func:`~igavox.voxelize.intersect.watertight.raster_fill`) with their signatures."""

from __future__ import annotations

import numpy as np
from numba import cuda

from . import kernels as K

__all__ = ["CudaRaster"]


class CudaRaster:
    """The watertight rasterization on the GPU, with the CPU kernels' signatures.

    Host arrays in and out: the tessellation is built on the host, the hits go
    back to it for the ordering along the rays.
    """

    def __init__(self, stream):
        self.stream = stream

    def raster_count(self, tptr, TRI, VX, VY, na, nb, counts):
        st, up = self.stream, cuda.to_device
        n = counts.shape[0]
        d = cuda.device_array(n, np.int64, stream=st)
        if n:
            K.raster_count_kernel[K.blocks(n), K.THREADS, st](
                up(tptr, stream=st), up(TRI, stream=st), up(VX, stream=st), up(VY, stream=st),
                na, nb, d)
        d.copy_to_host(counts, stream=st)
        st.synchronize()

    def raster_fill(self, nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor, oa, ob,
                    h, na, nb, eps, max_iter, o_ray, o_t, o_ttri, o_uv, o_ent, o_flag,
                    counters):
        st, up = self.stream, cuda.to_device
        outs = (o_ray, o_t, o_ttri, o_uv, o_ent, o_flag, counters)
        dev = [cuda.device_array(a.shape, a.dtype, stream=st) for a in outs]
        if faces.shape[0] and o_ray.shape[0]:
            K.raster_fill_kernel[K.blocks(faces.shape[0]), K.THREADS, st](
                *(up(np.ascontiguousarray(a), stream=st)
                  for a in (nets, faces, tptr, TRI, VX, VY, VZ, VS, VT, offsets, factor)),
                float(oa), float(ob), float(h), na, nb, float(eps), max_iter, *dev)
        for a, d in zip(outs, dev):
            if a.size:
                d.copy_to_host(a, stream=st)
        st.synchronize()
