"""The model itself for ParaView: Bézier elements as VTK_BEZIER_HEXAHEDRON cells.

Every Bézier element of the extraction (:class:`~igavox.spline.extraction.BezierMesh`)
becomes one ``VTK_BEZIER_HEXAHEDRON`` with its own ``(p+1)(q+1)(r+1)`` control
points in VTK's order (``vtkBezierHexahedron.PointIndexFromIJK``), its degrees
in the cell array ``HigherOrderDegrees`` and the NURBS weights in the point
array ``RationalWeights``, so ParaView draws the exact geometry.  Cell
parameter ``(r, s, t)`` in [0, 1]^3 is the element's local ``(u, v, w)``.

Fields go to the cell points:

* control-point fields: their Bézier coefficients from the same extraction
  (rational with the geometry weights, as VTK interpolates point data);
* Gauss-point fields on non-rational elements with at most ``p + 1`` points
  per direction: the Bernstein coefficients of the tensor-product Lagrange
  polynomial through the Gauss points (what igavox's ``exact`` mode
  evaluates), degree-elevated to the element's degree.  Others are skipped
  (and listed in the result).

Tensors are written in VTK's symmetric order (xx, yy, zz, xy, yz, xz).
Cell data ``PatchId`` and ``ElementId`` name each element.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import linalg
from ..errors import IgavoxError

__all__ = ["MeshFrame", "bezier_frame", "lagrange_to_bezier", "to_vtk", "VTK_BEZIER_HEXAHEDRON"]

VTK_BEZIER_HEXAHEDRON = 79
_TENSOR_TO_VTK = [0, 1, 2, 5, 3, 4]      # igavox (xx yy zz yz xz xy) -> VTK (xx yy zz xy yz xz)
_VTK_TENSOR_NAMES = ("XX", "YY", "ZZ", "XY", "YZ", "XZ")


@dataclass(frozen=True, kw_only=True, eq=False)
class MeshFrame:
    """One frame's Bézier cells as flat arrays (VTK point order inside each cell).

    Attributes
    ----------
    points : (P, 3) float64
    weights : (P,) float64
    offsets : (E + 1,) int64
        Cell ``e`` owns points ``offsets[e]:offsets[e+1]`` (connectivity is the identity).
    degrees : (E, 3) int64
    patch, element : (E,) int64
    point_data : dict of str to (P, C) float64
    component_names : dict of str to tuple of str
    skipped : tuple of str
        Fields that cannot be represented exactly on the cells (with why).
    """

    points: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray
    degrees: np.ndarray
    patch: np.ndarray
    element: np.ndarray
    point_data: dict
    component_names: dict
    skipped: tuple = ()

    @property
    def n_cells(self) -> int:
        return len(self.degrees)


def _vtk_order(degrees) -> np.ndarray:
    """``src[n]``: the C-order net index (a, b, c) of VTK point ``n``."""
    from vtkmodules.vtkCommonDataModel import vtkBezierHexahedron
    p, q, r = (int(d) for d in degrees)
    src = np.empty((p + 1) * (q + 1) * (r + 1), np.int64)
    for a in range(p + 1):
        for b in range(q + 1):
            for c in range(r + 1):
                src[vtkBezierHexahedron.PointIndexFromIJK(a, b, c, [p, q, r])] = \
                    (a * (q + 1) + b) * (r + 1) + c
    return src


def _elevate(n: int, p: int) -> np.ndarray:
    """``(p+1, n+1)``: Bernstein coefficients of degree n to degree p >= n."""
    E = np.zeros((p + 1, n + 1))
    for k in range(p + 1):
        for i in range(max(0, k - (p - n)), min(n, k) + 1):
            E[k, i] = math.comb(n, i) * math.comb(p - n, k - i) / math.comb(p, k)
    return E


def lagrange_to_bezier(nodes, degree: int) -> np.ndarray:
    """``(degree+1, g)`` matrix: Lagrange values at ``g`` nodes in [0, 1] to the
    degree-``degree`` Bernstein coefficients of the interpolating polynomial.

    Raises
    ------
    IgavoxError
        More nodes than ``degree + 1`` (the polynomial has a higher degree).
    """
    s = np.asarray(nodes, np.float64)
    n = len(s) - 1
    if n > degree:
        raise IgavoxError(f"{len(s)} Gauss points need degree {n} > the element's {degree}")
    A = np.array([[math.comb(n, a) * x ** a * (1 - x) ** (n - a) for a in range(n + 1)]
                  for x in s])
    return linalg.matmul(_elevate(n, degree), linalg.inv(A))


def _columns(f, values) -> np.ndarray:
    v = np.asarray(values, np.float64)
    return v[..., _TENSOR_TO_VTK] if f.kind == "tensor" else v


def bezier_frame(model, mesh, t: int) -> MeshFrame:
    """The Bézier cells of model frame ``t`` (``mesh``: the model's BezierMesh)."""
    cp = [f for f in model.fields.values() if f.location == "control_points"]
    gp = [f for f in model.fields.values() if f.location == "gauss_points"]
    cols = [_columns(f, f.frame(t)) for f in cp]
    widths = [c.shape[1] for c in cols]
    fr = mesh.extract(model.control_points(t), np.hstack(cols) if cols else None)
    skipped = []
    gauss_vals = {f.name: _columns(f, f.frame(t)) for f in gp}
    pts, wts, degs, patch, elem = [], [], [], [], []
    pdata: dict[str, list] = {f.name: [] for f in cp + gp}
    for b, blk in enumerate(mesh.blocks):
        H = fr.elements[b]                                  # (E, p1, q1, r1, 4 + C)
        E, n_b = blk.n_elements, int(np.prod(blk.net_shape))
        src = _vtk_order(blk.degrees)
        flat = H.reshape(E, n_b, H.shape[-1])[:, src]        # VTK order inside each cell
        w = flat[..., 3]
        pts.append((flat[..., :3] / w[..., None]).reshape(-1, 3))
        wts.append(w.reshape(-1))
        degs.append(np.tile(np.asarray(blk.degrees, np.int64), (E, 1)))
        patch.append(blk.patch)
        elem.append(blk.elements)
        col = 4
        for f, k in zip(cp, widths):
            pdata[f.name].append((flat[..., col:col + k] / w[..., None]).reshape(-1, k))
            col += k
        rational = not np.allclose(w, w.reshape(E, -1)[:, :1], rtol=0, atol=0)
        for f in gp:
            if f.name in {s.split(":")[0] for s in skipped}:
                continue
            why = None
            if rational:
                why = "rational elements"
            elif any(len(g) > d + 1 for g, d in zip(f.gauss_points, blk.degrees)):
                why = "more Gauss points than the element degree allows"
            if why:
                skipped.append(f"{f.name}: {why}")
                continue
            M = [lagrange_to_bezier(g, d) for g, d in zip(f.gauss_points, blk.degrees)]
            g = [len(x) for x in f.gauss_points]
            v = gauss_vals[f.name][blk.elements].reshape(E, *g, -1)
            c = linalg.tensor_apply(M, v, (1, 2, 3))
            pdata[f.name].append(c.reshape(E, n_b, -1)[:, src].reshape(-1, c.shape[-1]))
    names = {f.name for s in skipped for f in gp if s.startswith(f.name + ":")}
    sizes = np.concatenate([np.full(blk.n_elements, int(np.prod(blk.net_shape)))
                            for blk in mesh.blocks])
    comp = {f.name: (_VTK_TENSOR_NAMES if f.kind == "tensor" else
                     tuple(c.upper() for c in f.component_names) if f.kind == "vector" else ())
            for f in cp + gp}
    return MeshFrame(points=np.concatenate(pts), weights=np.concatenate(wts),
                     offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                     degrees=np.concatenate(degs), patch=np.concatenate(patch).astype(np.int64),
                     element=np.concatenate(elem).astype(np.int64),
                     point_data={n: np.concatenate(v) for n, v in pdata.items()
                                 if n not in names},
                     component_names=comp, skipped=tuple(skipped))


def to_vtk(mf: MeshFrame, *, time: float | None = None, units: dict | None = None):
    """A ``vtkUnstructuredGrid`` of Bézier hexahedra from a :class:`MeshFrame`."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints, vtkStringArray
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkUnstructuredGrid
    ug = vtkUnstructuredGrid()
    p = vtkPoints()
    p.SetData(numpy_to_vtk(np.ascontiguousarray(mf.points), deep=True))
    ug.SetPoints(p)
    cells = vtkCellArray()
    conn = numpy_to_vtkIdTypeArray(np.arange(len(mf.points), dtype=np.int64), deep=True)
    offs = numpy_to_vtkIdTypeArray(mf.offsets.astype(np.int64), deep=True)
    cells.SetData(offs, conn)
    ug.SetCells(numpy_to_vtk(np.full(mf.n_cells, VTK_BEZIER_HEXAHEDRON, np.uint8), deep=True),
                cells)
    pd, cd = ug.GetPointData(), ug.GetCellData()
    w = numpy_to_vtk(mf.weights, deep=True)
    w.SetName("RationalWeights")
    pd.SetRationalWeights(w)
    d = numpy_to_vtk(mf.degrees, deep=True)
    d.SetName("HigherOrderDegrees")
    cd.SetHigherOrderDegrees(d)
    for name, arr in (("PatchId", mf.patch), ("ElementId", mf.element)):
        a = numpy_to_vtk(arr, deep=True)
        a.SetName(name)
        cd.AddArray(a)
    for name, vals in mf.point_data.items():
        a = numpy_to_vtk(np.ascontiguousarray(vals if vals.shape[1] > 1 else vals[:, 0]),
                         deep=True)
        a.SetName(name)
        for k, c in enumerate(mf.component_names.get(name, ())):
            a.SetComponentName(k, c)
        pd.AddArray(a)
    fd = ug.GetFieldData()
    if time is not None:
        t = vtkDoubleArray()
        t.SetName("TimeValue")
        t.InsertNextValue(float(time))
        fd.AddArray(t)
    if units:
        s = vtkStringArray()
        s.SetName("Units")
        for k, v in units.items():
            s.InsertNextValue(f"{k}={v}")
        fd.AddArray(s)
    return ug
