"""Every array of a voxel store, for bit-for-bit comparisons in the tests."""

from __future__ import annotations

import zarr


def store_arrays(path) -> tuple[dict, dict]:
    """``(name -> array, the store's igavox metadata)`` for every array of the hierarchy
    (names are paths such as ``fields/strain_von_mises``)."""
    out = {}
    root = zarr.open_group(path, mode="r")

    def walk(g, prefix):
        for name, a in g.arrays():
            out[prefix + name] = a[...]
        for name, sub in g.groups():
            walk(sub, prefix + name + "/")
    walk(root, "")
    return out, root.attrs["igavox"]
