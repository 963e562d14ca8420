"""Add fields to a store from its kept parametric coordinates (exact evaluation)."""

from __future__ import annotations

import numpy as np

from ...errors import IgavoxError
from ..rays.fields import (
    derive_codes,
    eval_at,
    gauss_fields,
    lagrange_denominators,
    scatter_fields,
)
from ...spline.extraction import BezierMesh
from ..bezeval import ElementTable
from ..options import plan_fields

__all__ = ["add_fields"]


def add_fields(path: str, model, specs, *, dtype: str = "float32",
               overwrite: bool = False, wait: bool = False) -> tuple[list[str], list[str]]:
    """Evaluate ``specs`` (``name[:quantity]``) at the store's ``xi`` and add them.

    Holds the store's writer lock throughout (``wait``: wait for another
    writer instead of failing).  A field already added with the same settings
    is left as it is unless ``overwrite``.

    Returns
    -------
    (list of str, list of str)
        The fields added now, and those already there (nothing to do).

    Raises
    ------
    IgavoxError
        The store keeps no ``xi``, was made from another model, or is being
        written by another process.
    """
    from ...store import VoxelStore
    with VoxelStore.open(path, mode="r+", wait=wait) as store:
        return _add(store, path, model, specs, dtype, overwrite)


def _add(store, path, model, specs, dtype, overwrite):
    from ...store import FieldSpec
    from ...model import model_checksum
    spec = store.spec
    if not spec.store_xi:
        raise IgavoxError(f"{path}: the store keeps no parametric coordinates; voxelize "
                          "with --store-xi to add fields later")
    if spec.input_checksum and spec.input_checksum != model_checksum(model):
        raise IgavoxError(f"{path}: was voxelized from another model (input checksum "
                          "differs)")
    plans = plan_fields(model, specs)
    mesh = BezierMesh(model)
    et = ElementTable(model, mesh)

    def values_for(plan):
        f = model.fields[plan.source]

        def values(i, frame):
            t = spec.frame_indices[i]
            labels = np.asarray(frame["labels"]).reshape(-1)
            inside = np.flatnonzero(labels)
            # int32 owners, as the inversion writes them (one compiled field kernel)
            patch = (labels[inside].astype(np.int32) - np.int32(1))
            u = np.asarray(frame["xi"], np.float64).reshape(-1, 3)[inside]
            dense = np.full((1, labels.size), np.nan, np.float32)
            codes = derive_codes([(0, plan.quantity)], plan.kind)
            if f.location == "control_points":
                nets, first = et.flat_nets(mesh.extract(model.control_points(t),
                                                        fields=f.frame(t)))
                out = np.empty((len(inside), f.n_components))
                eval_at(patch, u, nets, first, et.degrees, et.element_shape, et.element_offset,
                        et.breaks, et.break_ptr, et.rational, out)
                scatter_fields(inside, out, codes, dense)
            else:
                g = [np.asarray(x, np.float64) for x in f.gauss_points]
                gauss_fields(inside, patch, u, et.element_shape, et.element_offset, et.breaks,
                             et.break_ptr, *g, *(lagrange_denominators(x) for x in g),
                             np.ascontiguousarray(f.frame(t)), codes, dense)
            return dense.reshape(spec.grid.array_shape)
        return values

    added, kept = [], []
    for plan in plans:
        new = store.add_field(FieldSpec(name=plan.name, units=plan.units, dtype=dtype,
                                        source_field=plan.source, quantity=plan.quantity),
                              values_for(plan), overwrite=overwrite)
        (added if new else kept).append(plan.name)
    return added, kept
