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

from .. import linalg
from ._kernels import element_checks, element_summary, face_flux, tensor_jacobians
from .basis import bernstein, gauss_legendre

__all__ = ["face_signed_volumes", "jacobian_samples", "patch_jacobian_ranges",
           "volume_by_jacobian", "model_volume", "folded_patches", "FOLD_TOLERANCE"]

#: Dimensionless det J samples (see :func:`jacobian_samples`) with
#: ``|det J| <= FOLD_TOLERANCE`` count as zero (collapsed edges of degenerate
#: elements), not as a sign.
FOLD_TOLERANCE = 1e-10
_CHUNK = 4096


def _base_order(degrees) -> int:
    # x . (x_s x x_t) has degree 3p - 1 per direction: exact with ceil(3p/2) points
    return (3 * max(degrees) + 1) // 2


def _block_flux(H, degrees, q):
    g, wg = gauss_legendre(q)
    Bs = bernstein(degrees[0], g, derivatives=1)
    Bt = bernstein(degrees[1], g, derivatives=1)
    flux = np.empty(H.shape[0])
    face_flux(np.ascontiguousarray(H), Bs[0], Bs[1], Bt[0], Bt[1], np.outer(wg, wg), flux)
    return flux


def face_quadrature_orders(mesh, faces, *, rtol: float = 1e-13, max_extra: int = 12
                           ) -> list[tuple[int, int, np.ndarray]]:
    """Gauss orders per face block that converge the boundary flux of ``faces``.

    Polynomial faces (all weights of the face equal) get the exact order.
    Rational faces start there and get points added until two successive
    orders agree to ``rtol`` (relative to the block's total absolute flux).
    The weights are fixed over time, so the orders found on the first frame
    serve every frame.

    Returns
    -------
    plan : list of (q_polynomial, q_rational, rational_mask (F_k,) bool)
        One entry per face block.
    """
    plan = []
    for fb, H in zip(mesh.face_blocks, faces):
        q = _base_order(fb.degrees)
        w = H[..., 3].reshape(H.shape[0], -1)
        rational = (w.max(axis=1) - w.min(axis=1)) > 1e-15 * w.max(axis=1)
        q_rat = q
        if rational.any():
            Hr = H[rational]
            prev = _block_flux(Hr, fb.degrees, q)
            for extra in range(1, max_extra + 1):
                cur = _block_flux(Hr, fb.degrees, q + extra)
                if np.abs(cur - prev).max() <= rtol * (np.abs(cur).sum() or 1.0):
                    break
                prev = cur
            q_rat = q + extra
        plan.append((q, q_rat, rational))
    return plan


def face_signed_volumes(mesh, faces, n_patches: int, *, plan=None) -> np.ndarray:
    """Signed volume ``int det J`` of every patch from its boundary faces.

    Parameters
    ----------
    mesh : BezierMesh
    faces : list of (F_k, a+1, b+1, 4) float64
        Homogeneous face nets per face block (``BezierFrame.faces``).
    n_patches : int
    plan : list, optional
        From :func:`face_quadrature_orders` (computed from ``faces`` when omitted).

    Returns
    -------
    volumes : (n_patches,) float64
    """
    if plan is None:
        plan = face_quadrature_orders(mesh, faces)
    vol = np.zeros(n_patches)
    for fb, H, (q, q_rat, rational) in zip(mesh.face_blocks, faces, plan):
        flux = np.empty(H.shape[0])
        if rational.all() or not rational.any():
            flux[:] = _block_flux(H, fb.degrees, q_rat if rational.any() else q)
        else:
            flux[rational] = _block_flux(H[rational], fb.degrees, q_rat)
            flux[~rational] = _block_flux(H[~rational], fb.degrees, q)
        vol += np.bincount(fb.patch, weights=flux * fb.sign / 3.0, minlength=n_patches)
    return vol


def _gauss_jacobians(nets, points):
    """det J ``(E, G)`` at the tensor grid ``points`` (three 1-D arrays) of one block."""
    E, p1, q1, r1, _ = nets.shape
    tabs = [bernstein(d - 1, pts, derivatives=1) for d, pts in zip((p1, q1, r1), points)]
    out = np.empty((E, int(np.prod([len(p) for p in points]))))
    tensor_jacobians(np.ascontiguousarray(nets), tabs[0][0], tabs[0][1], tabs[1][0],
                     tabs[1][1], tabs[2][0], tabs[2][1], out)
    return out


def jacobian_samples(mesh, frame, *, gauss_order: int | None = 1) -> list:
    """Dimensionless det J samples of every element, per element block.

    Parameters
    ----------
    mesh : BezierMesh
    frame : BezierFrame
    gauss_order : int or None
        Besides the 8 element corners (always: exact, cheap, and every
        knot-line intersection of the patch), sample a tensor grid of
        ``gauss_order`` Gauss-Legendre points per direction; 1 is the element
        centre, ``p + 1`` a thorough interior check, ``None`` or 0 none.

    Returns
    -------
    list of (E_b, S) float64
        det J in element-local coordinates divided by the cube of the
        diagonal of the box of the element's 8 corners, so that values near 0
        (collapsed edges) compare with :data:`FOLD_TOLERANCE` whatever the
        model units.
        Columns 0-7 are the corners ``cu + 2 cv + 4 cw``.
    """
    out = []
    for blk, nets in zip(mesh.blocks, frame.elements):
        nets = np.ascontiguousarray(nets)
        corners = np.empty((blk.n_elements, 8))
        boxes = np.empty((blk.n_elements, 2, 3))
        element_checks(nets, corners, boxes)
        if gauss_order:
            pts = [gauss_legendre(int(gauss_order))[0]] * 3
            c = nets[:, [0, -1]][:, :, [0, -1]][:, :, :, [0, -1]].reshape(len(nets), 8, -1)
            c = c[..., :3] / c[..., 3:4]
            diag = np.linalg.norm(c.max(axis=1) - c.min(axis=1), axis=1)
            diag[diag == 0] = 1.0
            inner = _gauss_jacobians(nets, pts) / diag[:, None] ** 3
            corners = np.concatenate([corners, inner], axis=1)
        out.append(corners)
    return out


def patch_jacobian_ranges(mesh, dets: list, n_patches: int) -> np.ndarray:
    """Minimum and maximum sampled det J per patch: ``(n_patches, 2)`` float64.

    ``dets`` is a list per element block of ``(E_b, S)`` samples (from
    :func:`jacobian_samples`) or of ``(E_b, 2)`` per-element (min, max).
    """
    rng = np.empty((n_patches, 2))
    rng[:, 0], rng[:, 1] = np.inf, -np.inf
    for blk, d in zip(mesh.blocks, dets):
        # elements of a patch are contiguous in a block: reduce over runs
        starts = blk.patch_starts
        pids = blk.patch[starts]
        lo = d.min(axis=1) if d.shape[1] > 2 else d[:, 0]
        hi = d.max(axis=1) if d.shape[1] > 2 else d[:, 1]
        rng[pids, 0] = np.minimum(rng[pids, 0], np.minimum.reduceat(lo, starts))
        rng[pids, 1] = np.maximum(rng[pids, 1], np.maximum.reduceat(hi, starts))
    return rng


def _summary_tables(degrees, gauss_order):
    """Corner rows / difference factors and Gauss-point weights for element_summary."""
    p, q, r = degrees
    net = np.arange((p + 1) * (q + 1) * (r + 1)).reshape(p + 1, q + 1, r + 1)
    rows = np.empty((8, 4), np.int64)
    scale = np.empty((8, 3))
    for corner in range(8):
        c = [(corner >> k) & 1 for k in range(3)]
        i, j, k = c[0] * p, c[1] * q, c[2] * r
        rows[corner] = [net[i, j, k], net[i - 1 if c[0] else i + 1, j, k],
                        net[i, j - 1 if c[1] else j + 1, k],
                        net[i, j, k - 1 if c[2] else k + 1]]
        scale[corner] = [-p if c[0] else p, -q if c[1] else q, -r if c[2] else r]
    n = int(gauss_order or 0)
    if n == 0:
        return rows, scale, np.zeros((0, 4, net.size))
    g = gauss_legendre(n)[0]
    Bu, Bv, Bw = (bernstein(d, g, derivatives=1) for d in degrees)
    W = np.empty((n, n, n, 4, p + 1, q + 1, r + 1))
    for a in range(n):
        for b in range(n):
            for c in range(n):
                W[a, b, c, 0] = np.einsum("i,j,k->ijk", Bu[0][a], Bv[0][b], Bw[0][c])
                W[a, b, c, 1] = np.einsum("i,j,k->ijk", Bu[1][a], Bv[0][b], Bw[0][c])
                W[a, b, c, 2] = np.einsum("i,j,k->ijk", Bu[0][a], Bv[1][b], Bw[0][c])
                W[a, b, c, 3] = np.einsum("i,j,k->ijk", Bu[0][a], Bv[0][b], Bw[1][c])
    return rows, scale, W.reshape(n ** 3, 4, net.size)


def element_jacobian_summary(mesh, frame, *, gauss_order: int | None = 1):
    """Per block: ``(E_b, 2)`` min/max of :func:`jacobian_samples` and degenerate flags.

    The fused, allocation-free form of :func:`jacobian_samples` used per frame
    by ``igavox info``; elements are degenerate when a corner sample is within
    :data:`FOLD_TOLERANCE` of zero.

    Returns
    -------
    ranges : list of (E_b, 2) float64
    degenerate : list of (E_b,) bool
    """
    ranges, degenerate = [], []
    for blk, nets in zip(mesh.blocks, frame.elements):
        E = blk.n_elements
        rows, scale, weights = _summary_tables(blk.degrees, gauss_order)
        flat = np.ascontiguousarray(nets).reshape(E, -1, nets.shape[-1])
        lo, hi = np.empty(E), np.empty(E)
        deg = np.empty(E, bool)
        element_summary(flat, rows, scale, weights, FOLD_TOLERANCE, lo, hi, deg)
        ranges.append(np.stack([lo, hi], axis=1))
        degenerate.append(deg)
    return ranges, degenerate


def folded_patches(ranges: np.ndarray, tolerance: float = FOLD_TOLERANCE) -> np.ndarray:
    """Patch ids whose sampled det J takes both signs beyond ``tolerance``.

    Parameters
    ----------
    ranges : (n_patches, 2) float64
        From :func:`patch_jacobian_ranges` (dimensionless samples).
    """
    return np.flatnonzero((ranges[:, 0] < -tolerance) & (ranges[:, 1] > tolerance))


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
        np.add.at(absolute, blk.patch, linalg.matvec(np.abs(d), W))
        np.add.at(signed, blk.patch, linalg.matvec(d, W))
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
