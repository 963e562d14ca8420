"""The voxel store: voxel frames in a Zarr v3 group (layout in docs/store.md).

A store holds one animation: ``labels`` (patch + 1, 0 outside) and one array
per field under ``fields/``, all ``(T, Z, Y, X)`` with one frame per chunk,
optionally ``xi`` (parametric coordinates) so fields can be added later
without voxelizing again.  The group attribute ``"igavox"`` holds the
:class:`StoreSpec` (grid, frames, fields, every parameter, input checksum),
one record per written frame, and the per-field and per-phase totals;
``"ome"`` holds OME-NGFF 0.5 ``multiscales`` metadata for OME-Zarr readers.

Crash safety: the skeleton is built beside the target and renamed into
place; a frame's chunks are written first and the frame is marked done in
the same atomic write of the group metadata that updates the totals, so a
kill leaves the frame "not done" and the same command rewrites it.
"""

from .spec import (ATTR_KEY, FIELD_DTYPES, LABEL_DTYPES, LABELS_PATH, LAYOUT_VERSION,
                   FieldSpec, StoreSpec, labels_dtype_for)
from .zarrstore import VoxelStore

__all__ = ["VoxelStore", "StoreSpec", "FieldSpec", "labels_dtype_for", "LAYOUT_VERSION",
           "ATTR_KEY", "FIELD_DTYPES", "LABEL_DTYPES", "LABELS_PATH"]
