"""The model at one material point: point inversion, position and exact field values.

A probe (:mod:`igavox.view.probe`) asks the model, not the voxels, where a
world point lies in parameter space (``patch``, ``xi``), where that material
point is in another frame, and what the model's fields are there.  These are
single points, so everything is NumPy on the spline definition itself
(:func:`igavox.spline.evaluate.evaluate_volume`, the Gauss-point Lagrange
interpolant of the voxelizer's exact mode), not the voxel kernels: nothing to
compile, and an evaluation independent of the voxelizer's own code path.
"""

from __future__ import annotations

import math

import numpy as np

from ..derived import derive
from ..errors import IgavoxError
from .. import linalg
from ..spline.evaluate import evaluate_volume

__all__ = ["ModelPoint", "check_model"]

_LATTICE = 7           # parameters per direction of the starting lattice of a patch
_STARTS = 4            # Newton starts tried from the lattice (the nearest points)
_MAX_ITER = 60
_DOMAIN_TOL = 1e-9     # relative: a solution this far outside the domain is still inside


def check_model(model, store) -> None:
    """Refuse a model that is not the store's input (the store's ``input_checksum``).

    Raises
    ------
    IgavoxError
        The checksums differ, or the model has fewer frames than the store uses.
    """
    from ..model import model_checksum
    want = store.spec.input_checksum
    if want and model_checksum(model) != want:
        raise IgavoxError(f"{model.source}: is not the model {store.path} was voxelized from "
                          "(its input checksum differs)")
    top = max(store.spec.frame_indices)
    if top >= model.n_frames:
        raise IgavoxError(f"{model.source}: has {model.n_frames} frames; {store.path} uses "
                          f"model frame {top}")


class ModelPoint:
    """Point inversion and evaluation of a model's patches (one object per model).

    Parameters
    ----------
    model : Model
    """

    def __init__(self, model):
        self.model = model
        self._domain = []
        for p in model.patches:
            self._domain.append(np.array([(k[d], k[-d - 1]) for k, d in
                                          zip(p.knots, p.degrees)], np.float64))
        self._breaks = [[np.unique(k[d:len(k) - d]) for k, d in zip(p.knots, p.degrees)]
                        for p in model.patches]
        self._cps: dict[int, np.ndarray] = {}

    # -- geometry
    def _points(self, t: int) -> np.ndarray:
        if t not in self._cps:
            if len(self._cps) > 4:
                self._cps.clear()
            self._cps[t] = self.model.control_points(t)
        return self._cps[t]

    def _eval(self, p: int, t: int, params, derivatives=False):
        patch = self.model.patches[p]
        net = self.model.patch_points(self._points(t), p)
        return evaluate_volume(patch.knots, patch.degrees, net, params, weights=patch.weights,
                               derivatives=derivatives)

    def position(self, patch: int, xi, t: int) -> np.ndarray:
        """World position of the material point ``(patch, xi)`` in model frame ``t``: (3,)."""
        return self._eval(patch, t, np.asarray(xi, np.float64)[None])[0]

    def invert(self, point, t: int, patches, start=None):
        """The parameters of a world point, trying ``patches`` in order.

        Parameters
        ----------
        point : (3,) float64
        t : int
            Model frame.
        patches : sequence of int
            Candidate patches (e.g. the labels around the point).
        start : (patch, (3,) float64), optional
            A first guess (the store's ``xi`` of the voxel).

        Returns
        -------
        (int, (3,) float64) or None
            The patch and parameters with ``x(xi) = point`` (to rounding), or
            None when no candidate patch contains the point.
        """
        x = np.asarray(point, np.float64)
        for p in dict.fromkeys(int(q) for q in patches):
            if not 0 <= p < self.model.n_patches:
                continue
            starts = []
            if start is not None and int(start[0]) == p and np.all(np.isfinite(start[1])):
                starts.append(np.asarray(start[1], np.float64))
            starts += self._lattice_starts(p, t, x)
            for u0 in starts:
                u = self._newton(p, t, x, u0)
                if u is not None:
                    return p, u
        return None

    def _lattice_starts(self, p: int, t: int, x) -> list[np.ndarray]:
        dom = self._domain[p]
        s = (np.arange(_LATTICE) + 0.5) / _LATTICE
        axes = [lo + s * (hi - lo) for lo, hi in dom]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        pts = self._eval(p, t, grid)
        d = np.einsum("ij,ij->i", pts - x, pts - x)
        return [grid[i] for i in np.argsort(d, kind="stable")[:_STARTS]]

    def _newton(self, p: int, t: int, x, u0):
        dom = self._domain[p]
        width = dom[:, 1] - dom[:, 0]
        u = np.clip(np.asarray(u0, np.float64), dom[:, 0], dom[:, 1])
        scale = None
        for _ in range(_MAX_ITER):
            f, J = self._eval(p, t, u[None], derivatives=True)
            r = f[0] - x
            if scale is None:
                scale = max(float(np.max(linalg.matvec(np.abs(J[0]), width))), 1e-300)
            if float(np.sqrt(linalg.dot(r, r))) <= 1e-13 * scale:
                break
            # 3x3 by the adjugate (no LAPACK: results that no thread count changes)
            if not abs(float(linalg.det3(J[0]))) > 0:
                return None
            du = -linalg.matvec(linalg.inv3(J[0]), r)
            if not np.all(np.isfinite(du)):
                return None
            u_new = np.clip(u + du, dom[:, 0] - 0.05 * width, dom[:, 1] + 0.05 * width)
            if np.all(np.abs(u_new - u) <= 1e-15 * width):
                u = u_new
                break
            u = u_new
        f = self._eval(p, t, np.clip(u, dom[:, 0], dom[:, 1])[None])[0]
        r = f - x
        ok = float(np.sqrt(linalg.dot(r, r))) <= 1e-9 * (scale or 1.0)
        inside = np.all(u >= dom[:, 0] - _DOMAIN_TOL * width) and \
            np.all(u <= dom[:, 1] + _DOMAIN_TOL * width)
        return np.clip(u, dom[:, 0], dom[:, 1]) if ok and inside else None

    # -- fields
    def fields(self, patch: int, xi, t: int, specs) -> dict[str, float | None]:
        """The model's value of each stored field at ``(patch, xi)`` in model frame ``t``.

        Parameters
        ----------
        specs : sequence of FieldSpec
            The store's fields (``source_field``, ``quantity``).

        Returns
        -------
        dict
            Field name -> value (None for a field the model does not have).
        """
        out: dict[str, float | None] = {}
        raw: dict[str, np.ndarray] = {}
        xi = np.asarray(xi, np.float64)
        for fs in specs:
            f = self.model.fields.get(fs.source_field)
            if f is None:
                out[fs.name] = None
                continue
            if f.name not in raw:
                raw[f.name] = (self._cp_value(f, patch, xi, t) if f.location == "control_points"
                               else self._gauss_value(f, patch, xi, t))
            v = float(derive(raw[f.name][None], f.kind, fs.quantity)[0])
            out[fs.name] = v if math.isfinite(v) else None
        return out

    def _cp_value(self, f, p: int, xi, t: int) -> np.ndarray:
        patch = self.model.patches[p]
        a, b = self.model.cp_offsets[p], self.model.cp_offsets[p + 1]
        vals = f.frame(t)[a:b].reshape(*patch.shape, -1)
        return evaluate_volume(patch.knots, patch.degrees, vals, xi[None],
                               weights=patch.weights)[0]

    def _gauss_value(self, f, p: int, xi, t: int) -> np.ndarray:
        e, basis = 0, []
        for d in range(3):
            br = self._breaks[p][d]
            n = len(br) - 1
            k = int(np.clip(np.searchsorted(br, xi[d], side="right") - 1, 0, n - 1))
            loc = (xi[d] - br[k]) / (br[k + 1] - br[k])
            g = np.asarray(f.gauss_points[d], np.float64)
            basis.append(np.array([np.prod([(loc - g[b]) / (g[a] - g[b])
                                            for b in range(len(g)) if b != a])
                                   for a in range(len(g))]))
            e = e * n + k
        e += int(self.model.element_offsets[p])
        vals = f.frame(t)[e].reshape(len(basis[0]), len(basis[1]), len(basis[2]), -1)
        return np.einsum("a,b,c,abcx->x", *basis, vals)
