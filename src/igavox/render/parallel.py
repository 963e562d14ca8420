"""The renderer's thread pool: :mod:`igavox.threads` (shared with the voxelizer)."""

from ..threads import n_threads, run_chunks

__all__ = ["n_threads", "run_chunks"]
