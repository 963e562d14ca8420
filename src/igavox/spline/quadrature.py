"""Volumes and Jacobian checks on extracted Bézier data.

* Volume per patch by the divergence theorem on the patch's boundary faces,
  ``V = 1/3 sum_faces sign * int x . (x_s x x_t) ds dt`` with Gauss-Legendre
  quadrature per Bézier face.  It equals ``int det J`` over the patch, so its
  absolute value is the patch volume whenever the patch is not folded (left-
  handed patches give a negative signed volume, which is legal).  Cost is
  proportional to the number of boundary faces, not of elements.
* ``int |det J|`` by tensor Gauss quadrature over the elements, the definition
  G+Smo uses; slower, used for folded patches and as the independent check.
* det J samples per element (at the 8 element corners, or at Gauss points)
  to detect folded patches: det J changes sign inside the patch.
"""

from __future__ import annotations

import numpy as np

from ._kernels import corner_jacobians, face_flux, tensor_jacobians
from .basis import bernstein, gauss_legendre

__all__ = ["face_signed_volumes", "jacobian_samples", "patch_jacobian_ranges",
           "volume_by_jacobian", "model_volume", "folded_patches", "FOLD_TOLERANCE"]

#: det J values with ``|det J| <= FOLD_TOLERANCE * max |det J|`` of their patch count
#: as zero (collapsed edges of degenerate elements), not as a sign.
FOLD_TOLERANCE = 1e-9
_CHUNK = 4096


def _base_order(degrees) -> int:
    # x . (x_s x x_t) has degree 3p - 1 per direction: exact with ceil(3p/2) points
    return (3 * max(degrees)) // 2 + 1


def _block_flux(H, degrees, q):
    g, wg = gauss_legendre(q)
    Bs = bernstein(degrees[0], g, derivatives=1)
    Bt = bernstein(degrees[1], g, derivatives=1)
    flux = np.empty(H.shape[0])
    face_flux(np.ascontiguousarray(H), Bs[0], Bs[1], Bt[0], Bt[1], np.outer(wg, wg), flux)
    return flux


def face_quadrature_orders(mesh, faces, *, rtol: float = 1e-13, max_extra: int = 12
                           ) -> list[int]:
    """Gauss orders per face block that converge the boundary flux of ``faces``.

    Polynomial faces get the exact order.  Rational faces start there and add
    points until two successive orders agree to ``rtol`` (relative to the
    block's total absolute flux).  The weights are fixed over time, so the
    orders found on the first frame serve every frame.

    Returns
    -------
    orders : list of int, one per face block
    """
    orders = []
    for fb, H in zip(mesh.face_blocks, faces):
        q = _base_order(fb.degrees)
        w = H[..., 3]
        if H.shape[0] == 0 or np.ptp(w / w.max(axis=(1, 2), keepdims=True)) == 0:
            orders.append(q)
            continue
        prev = _block_flux(H, fb.degrees, q)
        for extra in range(1, max_extra + 1):
            cur = _block_flux(H, fb.degrees, q + extra)
            scale = np.abs(cur).sum() or 1.0
            if np.abs(cur - prev).max() <= rtol * scale:
                break
            prev = cur
        orders.append(q + extra)
    return orders


def face_signed_volumes(mesh, faces, n_patches: int, *, orders: list[int] | None = None
                        ) -> np.ndarray:
    """Signed volume ``int det J`` of every patch from its boundary faces.

    Parameters
    ----------
    mesh : BezierMesh
    faces : list of (F_k, a+1, b+1, 4) float64
        Homogeneous face nets per face block (``BezierFrame.faces``).
    n_patches : int
    orders : list of int, optional
        Gauss points per direction per face block, from
        :func:`face_quadrature_orders` (computed from ``faces`` when omitted).

    Returns
    -------
    volumes : (n_patches,) float64
    """
    if orders is None:
        orders = face_quadrature_orders(mesh, faces)
    vol = np.zeros(n_patches)
    for fb, H, q in zip(mesh.face_blocks, faces, orders):
        np.add.at(vol, fb.patch, _block_flux(H, fb.degrees, q) * fb.sign / 3.0)
    return vol


def _gauss_jacobians(nets, points):
    """det J ``(E, G)`` at the tensor grid ``points`` (three 1-D arrays) of one block."""
    E, p1, q1, r1, _ = nets.shape
    tabs = [bernstein(d - 1, pts, derivatives=1) for d, pts in zip((p1, q1, r1), points)]
    out = np.empty((E, int(np.prod([len(p) for p in points]))))
    tensor_jacobians(np.ascontiguousarray(nets), tabs[0][0], tabs[0][1], tabs[1][0],
                     tabs[1][1], tabs[2][0], tabs[2][1], out)
    return out


def jacobian_samples(mesh, frame, *, samples: str = "corners", order: int | None = None
                     ) -> list:
    """det J samples of every element, per element block.

    Parameters
    ----------
    mesh : BezierMesh
    frame : BezierFrame
    samples : {"corners", "gauss"}
        ``corners``: the 8 element corners (exact, cheapest: every knot-line
        intersection of the patch).  ``gauss``: ``order`` Gauss-Legendre points
        per direction (default ``p + 1``).
    order : int, optional

    Returns
    -------
    list of (E_b, S) float64
        det J in element-local coordinates (same sign as in patch coordinates).
    """
    out = []
    for blk, nets in zip(mesh.blocks, frame.elements):
        if samples == "corners":
            d = np.empty((blk.n_elements, 8))
            corner_jacobians(np.ascontiguousarray(nets), d)
        elif samples == "gauss":
            pts = [gauss_legendre(order or (p + 1))[0] for p in blk.degrees]
            d = _gauss_jacobians(nets, pts)
        else:
            raise ValueError(f"samples must be 'corners' or 'gauss', not {samples!r}")
        out.append(d)
    return out


def patch_jacobian_ranges(mesh, dets: list, n_patches: int) -> np.ndarray:
    """Minimum and maximum sampled det J per patch: ``(n_patches, 2)`` float64."""
    rng = np.empty((n_patches, 2))
    rng[:, 0], rng[:, 1] = np.inf, -np.inf
    for blk, d in zip(mesh.blocks, dets):
        np.minimum.at(rng[:, 0], blk.patch, d.min(axis=1))
        np.maximum.at(rng[:, 1], blk.patch, d.max(axis=1))
    return rng


def folded_patches(ranges: np.ndarray, tolerance: float = FOLD_TOLERANCE) -> np.ndarray:
    """Patch ids whose sampled det J takes both signs beyond ``tolerance``.

    Parameters
    ----------
    ranges : (n_patches, 2) float64
        From :func:`patch_jacobian_ranges`.
    """
    scale = np.maximum(np.abs(ranges[:, 0]), np.abs(ranges[:, 1]))
    eps = tolerance * scale
    return np.flatnonzero((ranges[:, 0] < -eps) & (ranges[:, 1] > eps))


def volume_by_jacobian(model, mesh, frame, *, order: int | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``int |det J|`` and ``int det J`` per patch by tensor Gauss quadrature.

    Parameters
    ----------
    model : Model
    mesh : BezierMesh
    frame : BezierFrame
    order : int, optional
        Gauss points per direction per element; default ``p + 4``
        (``+ 6`` for rational patches).

    Returns
    -------
    absolute, signed : (n_patches,) float64
    """
    absolute = np.zeros(model.n_patches)
    signed = np.zeros(model.n_patches)
    for blk, nets in zip(mesh.blocks, frame.elements):
        rat = bool(np.ptp(nets[..., 3]) > 0)
        pts, wts = [], []
        for p in blk.degrees:
            g, w = gauss_legendre(order or (p + (6 if rat else 4)))
            pts.append(g)
            wts.append(w)
        W = np.einsum("i,j,k->ijk", *wts).reshape(-1)
        d = _gauss_jacobians(nets, pts)
        # det J is taken w.r.t. element-local coordinates: no rescaling needed
        np.add.at(absolute, blk.patch, np.abs(d) @ W)
        np.add.at(signed, blk.patch, d @ W)
    return absolute, signed


def model_volume(model, frame: int = 0) -> float:
    """Volume of one frame: sum over patches of ``|int det J|`` (boundary faces).

    Exact for polynomial patches and converged for rational ones; for folded
    patches it is the signed integral, see :func:`volume_by_jacobian`.
    """
    from .extraction import BezierMesh
    mesh = BezierMesh(model)
    faces = mesh.extract_faces(model.control_points(frame))
    return float(np.abs(face_signed_volumes(mesh, faces, model.n_patches)).sum())
