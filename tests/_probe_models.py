"""Models with known maps for the probe tests, and stores voxelized from them.

``translating_cube``: a curved quadratic cube moved by :data:`SHIFT` per frame,
field ``refx`` the reference x of each material point (constant along its path), and
a Gauss-point field ``gq`` whose values at the 3 x 3 x 3 Gauss points of the one element
are those of :func:`gq` (quadratic per direction: the Lagrange interpolant reproduces it).
"""

from __future__ import annotations

import numpy as np

import igavox
from igavox.voxelize.jobs.run import run_voxelize
from igavox.voxelize.options import VoxelizeOptions

SHIFT = np.array([0.3, -0.2, 0.1])          # the cube's translation per frame


GAUSS = np.array([0.5 - 0.5 * np.sqrt(0.6), 0.5, 0.5 + 0.5 * np.sqrt(0.6)])


def gq(xi):
    """The Gauss-point field's exact value at parameters ``xi`` (u, v, w)."""
    u, v, w = xi
    return u * u - 2 * v * w + 0.5 * w


def translating_cube(n_frames=3):
    k = np.array([0, 0, 0, 1, 1, 1.0])
    g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 3)], indexing="ij"), -1)
    g = g + 0.08 * np.sin(3 * g[..., [1, 2, 0]])        # curved, still one-to-one
    frames = np.stack([g + t * SHIFT for t in range(n_frames)])
    ref = np.stack([g[..., 0]] * n_frames)              # the reference x of each point
    pts = np.stack(np.meshgrid(GAUSS, GAUSS, GAUSS, indexing="ij"), -1).reshape(-1, 3)
    g = np.array([gq(p) for p in pts])
    gvals = np.broadcast_to(g[None, None, :, None], (n_frames, 1, len(g), 1)).copy()
    return igavox.from_arrays(patches=[{"degrees": (2, 2, 2), "knots": (k, k, k)}],
                              control_points=[frames],
                              fields={"refx": {"values": [ref], "kind": "scalar"},
                                      "gq": {"values": gvals, "kind": "scalar",
                                             "location": "gauss_points",
                                             "gauss_points": (GAUSS, GAUSS, GAUSS)}},
                              source="translating cube")


def cube_store(d, resolution=20):
    """``(model, store path, model file)``: the cube saved, read back and voxelized."""
    igavox.save(translating_cube(), str(d / "cube.igv"))
    m = igavox.load(str(d / "cube.igv"))          # the store's checksum: the file's
    path = str(d / "cube.zarr")
    run_voxelize(m, path, options=VoxelizeOptions(resolution=resolution, store_xi=True),
                 frames=[0, 1, 2])
    return m, path, str(d / "cube.igv")
