"""Add fields to a store from its kept parametric coordinates (exact evaluation)."""

from __future__ import annotations

import numpy as np

from ..derived import derive
from ..errors import IgavoxError
from .fieldeval import element_of, eval_at, gauss_lagrange
from ..spline.extraction import BezierMesh
from .bezeval import ElementTable
from .pipeline import plan_fields

__all__ = ["add_fields"]


def add_fields(path: str, model, specs, *, dtype: str = "float32",
               overwrite: bool = False) -> list[str]:
    """Evaluate ``specs`` (``name[:quantity]``) at the store's ``xi`` and add them.

    Raises
    ------
    IgavoxError
        The store keeps no ``xi``, or was made from another model.
    """
    from ..store import FieldSpec, VoxelStore
    from .run import model_checksum
    store = VoxelStore.open(path, mode="r+")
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
            patch = (labels[inside].astype(np.int64) - 1)
            u = np.asarray(frame["xi"], np.float64).reshape(-1, 3)[inside]
            if f.location == "control_points":
                nets, first = et.flat_nets(mesh.extract(model.control_points(t),
                                                        fields=f.frame(t)))
                out = np.empty((len(inside), f.n_components))
                eval_at(patch, u, nets, first, et.degrees, et.element_shape, et.element_offset,
                        et.breaks, et.break_ptr, out)
            else:
                elem = np.empty(len(inside), np.int64)
                xi = np.empty((len(inside), 3))
                element_of(patch.astype(np.int32), u, et.element_shape, et.element_offset,
                           et.breaks, et.break_ptr, elem, xi)
                out = np.empty((len(inside), f.n_components))
                gu, gv, gw = (np.asarray(g, np.float64) for g in f.gauss_points)
                gauss_lagrange(elem, xi, gu, gv, gw, np.ascontiguousarray(f.frame(t)), out)
            dense = np.full(labels.shape, np.nan, np.float32)
            dense[inside] = derive(out, plan.kind, plan.quantity)
            return dense.reshape(spec.grid.array_shape)
        return values

    for plan in plans:
        store.add_field(FieldSpec(name=plan.name, units=plan.units, dtype=dtype,
                                  source_field=plan.source, quantity=plan.quantity),
                        values_for(plan), overwrite=overwrite)
    return [p.name for p in plans]
