"""Where the list of every kernel signature igavox compiles lives, and which kernels
have uint32-label twins: shared by :mod:`igavox.warmup` (which writes and compiles
the list) and :mod:`igavox.precompile` (which compiles it in parallel on a cold
cache), without either importing the other."""

from __future__ import annotations

import os

__all__ = ["SIGNATURES_FILE", "LABEL_KERNELS"]

#: Every signature each kernel is compiled for (written by ``python -m igavox.warmup --write``).
SIGNATURES_FILE = os.path.join(os.path.dirname(__file__), "kernel_signatures.json")

#: Kernels whose label arrays are uint16, or uint32 for models of 65,535 patches or more.
LABEL_KERNELS = ("igavox.voxelize.rays.infill.infill", "igavox.voxelize.rays.invert.invert_rays",
                 "igavox.store.pyramid._labels_task")
