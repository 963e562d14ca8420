"""Small synthetic voxel stores for the viewer tests (through the store API, no voxelizer).

Two patches inside a 24 x 20 x 16 grid (X, Y, Z), spacing 0.5, origin (-6, -5, -4):
patch 0 (label 1) is the ball of radius 3.5 centred at (-2, 0, 0), patch 1
(label 2) the box |x - 3| <= 2, |y| <= 3, |z| <= 2.5.  Field ``temp`` (K) is
``x + 10 + 2 * frame``; ``pressure`` (kPa, float16) is ``y**2 + z``.  Four
frames at times 0, 0.25, 0.5, 0.75 s; the ball moves by +1 in y per frame.
"""

from __future__ import annotations

import numpy as np

from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.grid import VoxelGrid

GRID = VoxelGrid(origin=(-6.0, -5.0, -4.0), spacing=0.5, shape=(24, 20, 16))
TIMES = (0.0, 0.25, 0.5, 0.75)


def centres():
    """World coordinates of the voxel centres, each ``(Z, Y, X)``."""
    g = GRID
    x, y, z = (g.centres(a) for a in range(3))
    Z, Y, X = np.meshgrid(z, y, x, indexing="ij")
    return X, Y, Z


def frame_arrays(i: int):
    X, Y, Z = centres()
    labels = np.zeros(X.shape, np.uint16)
    ball = (X + 2) ** 2 + (Y - (i - 1.5)) ** 2 + Z ** 2 <= 3.5 ** 2
    box = (np.abs(X - 3) <= 2) & (np.abs(Y) <= 3) & (np.abs(Z) <= 2.5)
    labels[ball] = 1
    labels[box] = 2
    inside = labels > 0
    temp = np.where(inside, X + 10 + 2 * i, np.nan).astype(np.float32)
    pressure = np.where(inside, Y ** 2 + Z, np.nan).astype(np.float32)
    return labels, {"temp": temp, "pressure": pressure}


def make_store(path, *, frames=None, finalize=True):
    """Write the store at ``path``; ``frames``: which to write (default all)."""
    spec = StoreSpec(grid=GRID, frame_indices=(0, 1, 2, 3), times=TIMES,
                     fields=(FieldSpec(name="temp", units="K", source_field="T"),
                             FieldSpec(name="pressure", units="kPa", dtype="float16",
                                       source_field="p")),
                     parameters={"resolution": 24}, input_checksum="sha256:test",
                     length_unit="mm", time_unit="s")
    store = VoxelStore.create_or_resume(path, spec)
    for i in (range(4) if frames is None else frames):
        labels, fields = frame_arrays(i)
        store.write_frame(i, labels, fields)
    if finalize and frames is None:
        store.finalize()
    return str(path)


def first_view_truth(name="temp"):
    """The first view's frame and range of this store, from the arrays written: the frame
    where the field spreads most, the 1st and 99th percentiles over all four frames."""
    vals = [frame_arrays(i)[1][name].astype(np.float64) for i in range(4)]
    spread = [np.nanmax(v) - np.nanmin(v) for v in vals]
    allv = np.concatenate([v[np.isfinite(v)] for v in vals])
    return int(np.argmax(spread)), tuple(np.percentile(allv, [1, 99]))
