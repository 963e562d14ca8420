"""nutils spline discretisations to a Model: exact per-patch B-spline control points.

A nutils ``topology.basis('spline', degree=p)`` on a structured topology (one
patch) or a multipatch topology (one per ``topology['patch<i>']``) is, on every
patch, a tensor-product B-spline basis whose knots are the patch's element
boundaries in index space (``knotvalues``, ``0 .. n`` by default) repeated by
``knotmultiplicities`` (``p + 1`` at the ends, ``1`` inside by default).  A
function in that space (``basis @ coeffs``, or any nutils function such as
the ``geom`` of a uniform mesh) has unique control points on the patch.

The adapter does not decode nutils' internal polynomial storage.  Per patch it
evaluates the nutils function (or basis) at ``(p + 2)`` Gauss points per
direction of every element and solves, element by element, for the
``(p + 1)^3`` B-spline coefficients that reproduce those values (an
overdetermined, well-conditioned system).  The result is accepted only when it
is exact: the per-element residual and the disagreement between neighbouring
elements on the control points they share must both be below
``1e-9 * max|value|``; otherwise the function is not in the patch's spline
space (wrong ``degree``/``knotvalues``/``knotmultiplicities``, a hierarchical or
non-spline basis, a kinked geometry) and a ModelError says so.  The tests
compare igavox's evaluation with nutils' own at random points to 1e-10.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ... import linalg
from ...errors import ModelError, where
from ...model import Patch, _validate_patch
from ...spline.basis import basis_functions, find_spans
from ._common import assemble, field_specs, require

__all__ = ["from_nutils"]

#: relative tolerance of the exactness checks (residual, inter-element agreement)
EXACT_RTOL = 1e-9


def _per_dim(value, n: int, what: str, loc: str) -> list:
    if value is None or np.isscalar(value):
        return [value] * n
    value = list(value)
    if len(value) != n:
        raise ModelError(f"{loc}: {what} has {len(value)} entries for {n} directions")
    return value


def _patch_topologies(topo, nut, loc: str) -> list:
    """The structured 3-D topologies of the patches, in nutils element order."""
    T = nut.topology
    base = topo
    while isinstance(base, T.WithGroupsTopology):
        base = base.basetopo
    if base.ndims != 3:
        raise ModelError(f"{loc}: a {base.ndims}-D nutils topology; igavox needs "
                         "trivariate volumes (3-D topologies)")
    if isinstance(base, T.StructuredTopology):
        if any(base.periodic):
            raise ModelError(f"{loc}: periodic directions {tuple(base.periodic)}; a "
                             "periodic spline basis has no open knot vector and cannot "
                             "be represented exactly")
        return [base]
    if isinstance(base, T.MultipatchTopology):
        out, n = [], 0
        while n < len(base):
            try:
                p = topo[f"patch{len(out)}"]
            except (KeyError, ValueError):
                break
            while isinstance(p, T.WithGroupsTopology):
                p = p.basetopo
            if not isinstance(p, T.StructuredTopology):
                break
            out.append(p)
            n += len(p)
        if n == len(base) and out:
            return out
        raise ModelError(f"{loc}: cannot split the multipatch topology into structured "
                         "patches (topology['patch0'], ...)")
    what = type(base).__name__
    hint = ("hierarchically refined (THB/HB) bases are not tensor-product splines"
            if "Hierarchical" in what else "only structured (mesh.rectilinear) and "
            "multipatch (mesh.multipatch) topologies have tensor-product spline bases")
    raise ModelError(f"{loc}: a nutils {what}; {hint}, so igavox cannot represent it "
                     "exactly")



def _least_squares_operators(B: np.ndarray) -> np.ndarray:
    """``(B^T B)^-1 B^T`` of each element's basis values ``B`` (E, G, L): (E, L, G).

    The normal equations through :mod:`igavox.linalg` (no LAPACK, so that no
    thread count changes a bit of the control points a worker rebuilds), once per
    distinct matrix: the elements of a uniform mesh share a handful.  The fit's
    residual is checked by the caller, so ill-conditioning cannot pass unseen.
    """
    E = B.shape[0]
    flat = B.reshape(E, -1)
    uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    ops = np.empty((len(uniq), B.shape[2], B.shape[1]))
    for k, row in enumerate(uniq):
        b = row.reshape(B.shape[1:])
        bt = np.ascontiguousarray(b.T)
        try:
            ops[k] = linalg.matmul(linalg.inv(linalg.matmul(bt, b)), bt)
        except ValueError:
            raise ModelError("the spline basis is singular on an element's sample "
                             "points (too few points for its degree)") from None
    return ops[inverse.reshape(-1)]

class _PatchPlan:
    """One patch: its Patch, a Gauss sample and the per-element solve."""

    def __init__(self, ptopo, degrees, knotvalues, mults, loc: str):
        shape = tuple(int(n) for n in ptopo.shape)
        knots, self.breaks = [], []
        for d in range(3):
            p, n = degrees[d], shape[d]
            kv = np.arange(n + 1, dtype=np.float64) if knotvalues[d] is None else \
                np.asarray(knotvalues[d], dtype=np.float64).reshape(-1)
            if kv.size != n + 1:
                raise ModelError(f"{loc}: {kv.size} knot values in direction {d} for "
                                 f"{n} elements (expected {n + 1})")
            m = [p + 1] + [1] * (n - 1) + [p + 1] if mults[d] is None else \
                [int(k) for k in mults[d]]
            if len(m) != n + 1:
                raise ModelError(f"{loc}: {len(m)} knot multiplicities in direction {d} "
                                 f"for {n} elements (expected {n + 1})")
            knots.append(np.repeat(kv, m))
            self.breaks.append(kv)
        self.patch = Patch(degrees=tuple(degrees), knots=tuple(knots))
        _validate_patch(self.patch, loc)
        self.loc = loc
        q = max(degrees) + 2
        self.sample = ptopo.sample("gauss", 2 * q - 1)       # q points per direction
        E = len(ptopo)
        idx = np.array(np.unravel_index(np.arange(E), shape)).T   # (E, 3), C order
        rows, prm = [], []
        for e in range(E):
            xi = np.asarray(self.sample.points[e].coords, dtype=np.float64)
            a = idx[e]
            lo = np.array([self.breaks[d][a[d]] for d in range(3)])
            hi = np.array([self.breaks[d][a[d] + 1] for d in range(3)])
            prm.append(lo + xi * (hi - lo))
            rows.append(np.asarray(self.sample.getindex(e)))
        npts = {len(r) for r in rows}
        if len(npts) != 1:
            raise ModelError(f"{loc}: elements carry different sample points")
        self.rows = np.stack(rows)                             # (E, G)
        prm = np.stack(prm)                                    # (E, G, 3)
        G = self.rows.shape[1]
        local, first = [], []
        for d in range(3):
            p = degrees[d]
            mid = np.array([(self.breaks[d][a] + self.breaks[d][a + 1]) / 2
                            for a in idx[:, d]])
            span = find_spans(knots[d], p, mid)                # (E,)
            _, N = basis_functions(knots[d], p, prm[:, :, d].reshape(-1),
                                   np.repeat(span, G))
            local.append(N[0].reshape(E, G, p + 1))
            first.append(span - p)
        nu, nv, nw = (d + 1 for d in degrees)
        B = np.einsum("egi,egj,egk->egijk", *local).reshape(E, G, nu * nv * nw)
        self.B = B
        self.pinv = _least_squares_operators(B)                # (E, L, G)
        ii, jj, kk = np.meshgrid(np.arange(nu), np.arange(nv), np.arange(nw), indexing="ij")
        gu = first[0][:, None] + ii.reshape(-1)[None]
        gv = first[1][:, None] + jj.reshape(-1)[None]
        gw = first[2][:, None] + kk.reshape(-1)[None]
        self.cp = np.ravel_multi_index((gu, gv, gw), self.patch.shape)   # (E, L)
        self.V = None

    def basis_values(self, nut, basis):
        """Sparse values of ``basis`` at the sample: (values, rows, cols)."""
        if self.V is None:
            F = nut.function
            self.V = F.eval(F.as_coo(self.sample.bind(basis)))
        return self.V

    def control(self, values: np.ndarray, what: str) -> np.ndarray:
        """Values ``(n_points, C)`` at the sample to the exact control grid (nu, nv, nw, C)."""
        Fv = values[self.rows]                                 # (E, G, C)
        P = linalg.matmul(self.pinv, Fv)                       # (E, L, C)
        scale = max(float(np.abs(Fv).max()), 1e-300)
        res = float(np.abs(linalg.matmul(self.B, P) - Fv).max())
        n = self.patch.n_control_points
        C = Fv.shape[-1]
        acc = np.zeros((n, C))
        cnt = np.zeros(n)
        np.add.at(acc, self.cp.reshape(-1), P.reshape(-1, C))
        np.add.at(cnt, self.cp.reshape(-1), 1.0)
        mean = acc / cnt[:, None]
        gap = float(np.abs(P - mean[self.cp]).max())
        if res > EXACT_RTOL * scale or gap > EXACT_RTOL * scale:
            raise ModelError(f"{self.loc}: {what} is not in the patch's B-spline space of "
                             f"degrees {self.patch.degrees} (relative residual "
                             f"{max(res, gap) / scale:.1e}); pass the degree, knotvalues "
                             "and knotmultiplicities given to topology.basis('spline', "
                             "...), and a spline basis (not hierarchical, Lagrange or "
                             "discontinuous)")
        return mean.reshape(*self.patch.shape, C)


def _components(a: np.ndarray, loc: str) -> np.ndarray:
    """(n_points, ...) values to (n_points, C); a (3, 3) tensor becomes Voigt 6."""
    if a.ndim == 1:
        return a[:, None]
    if a.ndim == 3 and a.shape[1:] == (3, 3):
        if not np.allclose(a, a.transpose(0, 2, 1), rtol=0,
                           atol=EXACT_RTOL * max(np.abs(a).max(), 1e-300)):
            raise ModelError(f"{loc}: a (3, 3) tensor that is not symmetric; igavox "
                             "tensors are symmetric (six Voigt components)")
        return a[:, [0, 1, 2, 1, 0, 0], [0, 1, 2, 2, 2, 1]]
    if a.ndim != 2:
        raise ModelError(f"{loc}: values of shape {a.shape[1:]} per point; expected a "
                         "scalar, a 3-vector, 6 Voigt components or a (3, 3) tensor")
    return a


def _field_frames(values, ndofs: int, nut) -> list:
    """A field's frames: one function or coefficient array, or one per frame.

    Arrays: ``(ndofs,)`` and ``(ndofs, C)`` are one frame, ``(T, ndofs)`` and
    ``(T, ndofs, C)`` are ``T``.
    """
    if isinstance(values, nut.function.Array):
        return [values]
    if isinstance(values, np.ndarray):
        if values.ndim == 1 or (values.ndim == 2 and values.shape[0] == ndofs
                                and values.shape[1] != ndofs):
            return [values]
        return list(values)
    return list(values)


def from_nutils(topology, geometry, *, degree, knotvalues=None, knotmultiplicities=None,
                basis=None, fields: Mapping[str, Any] | None = None, times=None,
                time_unit: str = "", length_unit: str = "", source: str = "nutils"):
    """Build a Model from a nutils spline discretisation.

    Parameters
    ----------
    topology : nutils topology
        3-D structured (``mesh.rectilinear``) or multipatch (``mesh.multipatch``)
        topology.
    geometry : (ndofs, 3) float64, nutils function, or list of them
        Coefficients of the geometry on ``basis`` (``geom = basis @ coeffs``),
        or the geometry function itself (``(3,)`` shaped, e.g. ``basis @
        coeffs`` or a uniform mesh's ``geom``); a list is one per frame (a moving
        domain).
    degree : int or sequence of 3 ints
        The ``degree`` given to ``topology.basis('spline', degree=...)``.
    knotvalues, knotmultiplicities : per-direction sequences, optional
        As given to ``topology.basis('spline', ...)`` on a structured topology
        (element boundaries and their multiplicities; defaults ``0 .. n`` and
        open, maximally smooth).  Not supported on multipatch topologies.
    basis : nutils basis, optional
        The basis that coefficient arrays refer to; by default
        ``topology.basis('spline', degree=degree, knotvalues=...,
        knotmultiplicities=...)``.
    fields : dict of name -> values or {"values", "units", "kind"}, optional
        Per time step, the solution: coefficient vectors on ``basis``
        (``(T, ndofs)`` or ``(T, ndofs, C)``, or a list of ``(ndofs,)`` /
        ``(ndofs, C)`` arrays, e.g. the ``args['u']`` of every step) or nutils
        functions (scalar, ``(3,)``, ``(6,)`` Voigt or symmetric ``(3, 3)``).
    times : (T,) float64, optional
    time_unit, length_unit : str
    source : str

    Returns
    -------
    Model
        One patch per nutils patch, ``T`` frames (the geometry repeats when one
        is given for several field frames).

    Raises
    ------
    ModelError
        Not 3-D, hierarchical, periodic, non-spline or non-structured bases,
        functions not in the spline space, frame counts that differ.
    """
    nut = require("nutils", "nutils", "igavox.from_nutils")
    for sub in ("function", "topology", "sample"):
        require(f"nutils.{sub}", "nutils", "igavox.from_nutils")
    pts = _patch_topologies(topology, nut, source)
    degrees = [int(p) for p in _per_dim(degree, 3, "degree", source)]
    multi = len(pts) > 1 or isinstance(topology, nut.topology.MultipatchTopology)
    if multi and (knotvalues is not None or knotmultiplicities is not None):
        raise ModelError(f"{source}: knotvalues and knotmultiplicities are supported on "
                         "structured topologies only; a multipatch spline basis here must "
                         "be uniform")
    kvals = _per_dim(knotvalues, 3, "knotvalues", source)
    kmult = _per_dim(knotmultiplicities, 3, "knotmultiplicities", source)
    plans = [_PatchPlan(pt, degrees, kvals, kmult,
                        where(source, patch=i) if len(pts) > 1 else source)
             for i, pt in enumerate(pts)]
    if basis is None:
        opts = {} if multi else {"knotvalues": knotvalues,
                                 "knotmultiplicities": knotmultiplicities}
        basis = topology.basis("spline", degree=degree, **opts)

    def to_grids(value, what: str, frame: int) -> list[np.ndarray]:
        out = []
        for i, plan in enumerate(plans):
            loc = where(source, frame=frame, patch=i if len(plans) > 1 else None)
            if isinstance(value, nut.function.Array):
                a = np.asarray(plan.sample.eval(value), dtype=np.float64)
            else:
                c = np.asarray(value, dtype=np.float64)
                if c.ndim not in (1, 2) or c.shape[0] != basis.shape[0]:
                    raise ModelError(f"{loc}: {what}: coefficients of shape {c.shape}, "
                                     f"the basis has {basis.shape[0]} functions")
                c = c.reshape(c.shape[0], -1)
                v, r, col = plan.basis_values(nut, basis)
                a = np.zeros((plan.sample.npoints, c.shape[1]))
                np.add.at(a, r, v[:, None] * c[col])
            a = _components(a, f"{loc}: {what}")
            plan.loc = loc
            out.append(plan.control(a, what))
        return out

    if isinstance(geometry, nut.function.Array):
        geo = [geometry]
    elif isinstance(geometry, np.ndarray) and geometry.ndim < 3:
        geo = [geometry]
    else:
        geo = list(geometry)              # (T, ndofs, 3) or a list of frames
    specs = field_specs(fields)
    ndofs = int(basis.shape[0])
    fvals = {name: _field_frames(spec["values"], ndofs, nut) for name, spec in specs.items()}
    n_frames = max([len(geo)] + [len(v) for v in fvals.values()])
    if len(geo) not in (1, n_frames):
        raise ModelError(f"{source}: {len(geo)} geometry frames for {n_frames} field "
                         "frames (give one geometry, or one per frame)")
    grids = []
    for t, g in enumerate(geo):
        grid = to_grids(g, "geometry", t if len(geo) > 1 else None)
        for i, a in enumerate(grid):
            if a.shape[-1] != 3:
                raise ModelError(f"{where(source, patch=i)}: the geometry has "
                                 f"{a.shape[-1]} components; igavox needs volumes in "
                                 "3-D space")
        grids.append(grid)
    if len(grids) == 1 and n_frames > 1:
        grids = grids * n_frames
    for name, spec in specs.items():
        fv = fvals[name]
        if len(fv) != n_frames:
            raise ModelError(f"{where(source, field=name)}: {len(fv)} frames of values "
                             f"for {n_frames} frames")
        spec["frames"] = [to_grids(v, f"field {name!r}", t) for t, v in enumerate(fv)]
    for plan in plans:
        plan.V = None
    return assemble(patches=[p.patch for p in plans], frames=grids, fields=specs,
                    times=times, time_unit=time_unit, length_unit=length_unit,
                    source=source, metadata={"format": "nutils"})
