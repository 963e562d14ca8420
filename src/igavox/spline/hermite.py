"""Exact conversion of tricubic-Hermite elements to 4x4x4 Bézier volumes.

The paper's Eq. 6, extended to volumes with all cross derivatives.  In 1D a
cubic Hermite segment with end values ``x0, x1`` and end derivatives
``x0', x1'`` (with respect to the element coordinate, i.e. after scaling by
the element scale factors) has Bézier points
``P0 = x0, P1 = x0 + x0'/3, P2 = x1 - x1'/3, P3 = x1``.
The tensor product of three such maps is a fixed 64x64 operator.

Node and derivative order follow CMISS EX files: the 8 nodes of an element
are numbered ``n = i + 2 j + 4 k`` (xi1 fastest) and the 8 values per node
are ``value, d/ds1, d/ds2, d2/ds1ds2, d/ds3, d2/ds1ds3, d2/ds2ds3,
d3/ds1ds2ds3`` (index ``d1 + 2 d2 + 4 d3``).  Collapsed apex elements simply
repeat a node; the conversion needs no special case.
"""

from __future__ import annotations

import numpy as np

from .. import linalg

__all__ = ["HERMITE_TO_BEZIER", "hermite_to_bezier", "hermite_basis",
           "evaluate_hermite"]


def _operator_1d() -> np.ndarray:
    # rows: Bézier point a = 0..3; columns: (node, derivative) = 2 * node + der
    H = np.zeros((4, 4))
    H[0, 0] = 1.0
    H[1, 0], H[1, 1] = 1.0, 1.0 / 3.0
    H[2, 2], H[2, 3] = 1.0, -1.0 / 3.0
    H[3, 2] = 1.0
    return H


def _operator_3d() -> np.ndarray:
    H = _operator_1d()
    M = np.zeros((64, 64))
    for a in range(4):
        for b in range(4):
            for c in range(4):
                row = a * 16 + b * 4 + c
                for i in range(2):
                    for j in range(2):
                        for k in range(2):
                            node = i + 2 * j + 4 * k
                            for d1 in range(2):
                                for d2 in range(2):
                                    for d3 in range(2):
                                        v = (H[a, 2 * i + d1] * H[b, 2 * j + d2]
                                             * H[c, 2 * k + d3])
                                        if v:
                                            M[row, node * 8 + d1 + 2 * d2 + 4 * d3] = v
    return M


#: ``(64, 64)``: Bézier point ``a*16 + b*4 + c`` from Hermite value ``node*8 + der``.
HERMITE_TO_BEZIER = _operator_3d()
HERMITE_TO_BEZIER.setflags(write=False)
_H1 = _operator_1d()


def hermite_to_bezier(node_values: np.ndarray, scale_factors: np.ndarray | None = None
                      ) -> np.ndarray:
    """Bézier control values of tricubic-Hermite elements.

    Parameters
    ----------
    node_values : (E, 8, 8, C) float64
        Per element, per local node (``i + 2j + 4k``), per derivative (EX order),
        the ``C`` components.  Missing cross derivatives are zeros.
    scale_factors : (E, 8, 8) float64, optional
        Element scale factors multiplying each node value (EX files); the
        derivative then refers to the element coordinate.  ``None`` means 1.

    Returns
    -------
    control : (E, 4, 4, 4, C) float64
        Bézier control values; axis 1 is xi1 (u), axis 2 xi2 (v), axis 3 xi3 (w).
    """
    x = np.asarray(node_values, dtype=np.float64)
    single = x.ndim == 3
    if single:
        x = x[None]
    E, n_nodes, n_der, C = x.shape
    if (n_nodes, n_der) != (8, 8):
        raise ValueError(f"node_values must be (E, 8, 8, C), got {x.shape}")
    if scale_factors is not None:
        s = np.asarray(scale_factors, dtype=np.float64).reshape(-1, 8, 8)
        x = x * s[..., None]
    # HERMITE_TO_BEZIER is the tensor product of the 1D map: apply it one direction
    # at a time (16x fewer operations than the 64x64 product), in fixed-order sums.
    # Axes of x: (E, k, j, i, d3, d2, d1, C) for node i + 2j + 4k, value d1 + 2 d2 + 4 d3;
    # direction 1 pairs (i, d1) as the 1D map's column 2 i + d1.
    y = x.reshape(E, 2, 2, 2, 2, 2, 2, C).transpose(0, 3, 6, 2, 5, 1, 4, 7)
    out = linalg.tensor_apply([_H1] * 3, y.reshape(E, 4, 4, 4, C), (1, 2, 3))
    return out[0] if single else out


def hermite_basis(t: np.ndarray) -> np.ndarray:
    """Cubic Hermite basis on [0, 1]: ``(M, 4)`` columns ``(h00, h10, h01, h11)``.

    The order matches ``2 * node + derivative``: value at 0, derivative at 0,
    value at 1, derivative at 1.
    """
    t = np.asarray(t, dtype=np.float64)
    t2, t3 = t * t, t * t * t
    return np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2,
                     t3 - t2], axis=-1)


def evaluate_hermite(node_values: np.ndarray, xi: np.ndarray,
                     scale_factors: np.ndarray | None = None) -> np.ndarray:
    """Evaluate one tricubic-Hermite element directly from its Hermite basis.

    Parameters
    ----------
    node_values : (8, 8, C) float64
    xi : (M, 3) float64 element coordinates in [0, 1]^3
    scale_factors : (8, 8) float64, optional

    Returns
    -------
    values : (M, C) float64
    """
    x = np.asarray(node_values, dtype=np.float64)
    if scale_factors is not None:
        x = x * np.asarray(scale_factors, dtype=np.float64)[..., None]
    xi = np.atleast_2d(xi)
    h = [hermite_basis(xi[:, d]) for d in range(3)]  # (M, 4) each
    out = np.zeros((xi.shape[0], x.shape[-1]))
    for i in range(2):
        for j in range(2):
            for k in range(2):
                node = i + 2 * j + 4 * k
                for d1 in range(2):
                    for d2 in range(2):
                        for d3 in range(2):
                            w = h[0][:, 2 * i + d1] * h[1][:, 2 * j + d2] * h[2][:, 2 * k + d3]
                            out += w[:, None] * x[node, d1 + 2 * d2 + 4 * d3][None, :]
    return out
