"""What the field stage takes of a model's fields, on either backend.

:class:`FieldInputs` is fixed per topology: which model fields the planned
arrays come from, where their control-point values ride along in the
extraction, the derive-code tables, the Gauss tables of Gauss-point fields
and, per frame, the scattered points and values of the ``shepard`` and
``nearest`` modes.  :class:`~.cpu.CpuRays` and
:class:`~igavox.voxelize.cuda.rays.CudaRays` read the same tables.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ...derived import derive
from ...grid import VoxelGrid
from ..options import FieldPlan
from .fields import derive_codes, lagrange_denominators, support_points

__all__ = ["FieldInputs", "point_grid_args"]


def point_grid_args(grid: VoxelGrid) -> tuple:
    """``nx, ny, origin, h, axis`` of :func:`~.fields.point_fields` for ``grid``."""
    return (grid.shape[0], grid.shape[1], np.asarray(grid.origin, np.float64), grid.spacing,
            grid.axis)


class FieldInputs:
    """The field stage's per-topology tables and per-frame inputs.

    Parameters
    ----------
    model : Model
    mesh : BezierMesh
    plans : sequence of FieldPlan
    interp : {"exact", "shepard", "nearest"}

    Attributes
    ----------
    cp_sources, gauss_sources : list of str
        Model fields at control points / at Gauss points that the plans read.
    cp_columns : dict of str -> slice
        Columns of each control-point source in the extraction's field block.
    n_cp_columns : int
    support_ptr, support_idx : (E + 1,), (S,) int64
        The control points supporting each element (``shepard``/``nearest`` modes
        with control-point fields only).
    """

    def __init__(self, model, mesh, plans: Sequence[FieldPlan], interp: str):
        self.model, self.mesh, self.plans, self.interp = model, mesh, list(plans), interp
        sources = list(dict.fromkeys(p.source for p in self.plans))
        self.cp_sources = [s for s in sources if model.fields[s].location == "control_points"]
        self.gauss_sources = [s for s in sources if model.fields[s].location == "gauss_points"]
        self.cp_columns: dict[str, slice] = {}
        c = 0
        for s in self.cp_sources:
            n = model.fields[s].n_components
            self.cp_columns[s] = slice(c, c + n)
            c += n
        self.n_cp_columns = c
        self.support_ptr = self.support_idx = None
        if interp != "exact" and self.cp_sources:
            self.support_ptr, self.support_idx = support_points(model)

    def extraction_columns(self, t: int) -> np.ndarray | None:
        """``(N_cp, n_cp_columns)`` control-point field values of frame ``t`` that ride
        along in the extraction (``exact`` mode), else ``None``."""
        if self.interp != "exact" or self.n_cp_columns == 0:
            return None
        F = np.empty((self.model.n_control_points, self.n_cp_columns))
        for s in self.cp_sources:
            F[:, self.cp_columns[s]] = self.model.fields[s].frame(t)
        return F

    def codes(self, source: str) -> np.ndarray:
        """Derive-code table of the plans of one source field (rows into ``dense``)."""
        kind = self.model.fields[source].kind
        return derive_codes([(j, p.quantity) for j, p in enumerate(self.plans)
                             if p.source == source], kind)

    def gauss_tables(self, source: str) -> tuple[np.ndarray, ...]:
        """Gauss positions ``gu, gv, gw`` of a Gauss-point field and their Lagrange
        denominators ``du, dv, dw``."""
        g = [np.asarray(x, np.float64) for x in self.model.fields[source].gauss_points]
        return (*g, *(lagrange_denominators(x) for x in g))

    def gauss_values(self, source: str, t: int) -> tuple[np.ndarray]:
        """``(E, G, C)`` float64 values of a Gauss-point field at frame ``t``."""
        return (np.ascontiguousarray(self.model.fields[source].frame(t), np.float64),)

    def point_inputs(self, source: str, t: int, pts, bez) -> tuple[np.ndarray, ...]:
        """``ptr, idx, points, vals, codes`` of :func:`~.fields.point_fields` for one
        source field at frame ``t`` (``pts`` its control points, ``bez`` its extraction)."""
        m = self.model
        f = m.fields[source]
        if f.location == "control_points":
            ptr, idx, points, vals = self.support_ptr, self.support_idx, pts, f.frame(t)
        else:
            gp = self.gauss_positions(bez, f)
            ptr = np.arange(0, m.n_elements * gp.shape[1] + 1, gp.shape[1], dtype=np.int64)
            idx = np.arange(ptr[-1], dtype=np.int64)
            points, vals = gp.reshape(-1, 3), f.frame(t).reshape(-1, f.n_components)
        codes = self.codes(source)
        if self.interp == "nearest":
            # the nearest point's scalar is the scalar of its value: derive per point
            vals = np.stack([derive(vals, f.kind, self.plans[r].quantity)
                             for r in codes[:, 0]], axis=1)
            codes = np.stack([codes[:, 0], np.zeros_like(codes[:, 0]),
                              np.arange(len(codes))], axis=1)
        # C-contiguous, writable float64 (a model's frames may be read-only views): one
        # signature whatever the input
        return (ptr, idx, np.require(points, np.float64, ("C", "W")),
                np.require(vals, np.float64, ("C", "W")), codes)

    def gauss_positions(self, bez, f) -> np.ndarray:
        """Physical positions ``(E, G, 3)`` of a Gauss-point field's points.

        ``bez`` is the frame's extraction (geometry in columns 0-3, possibly
        followed by field columns).
        """
        from ...spline.evaluate import evaluate_bezier
        gu, gv, gw = (np.asarray(x, np.float64) for x in f.gauss_points)
        grid = np.stack(np.meshgrid(gu, gv, gw, indexing="ij"), -1).reshape(-1, 3)
        out = np.empty((self.model.n_elements, len(grid), 3))
        for blk, nets in zip(self.mesh.blocks, bez.elements):
            e = np.repeat(np.arange(blk.n_elements), len(grid))
            x = evaluate_bezier(nets[..., :4], np.tile(grid, (blk.n_elements, 1)), element=e)
            out[blk.elements] = x.reshape(blk.n_elements, len(grid), 3)
        return out
