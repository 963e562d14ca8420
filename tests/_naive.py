"""Slow, obviously-correct NumPy references used by several tests."""

import numpy as np

from igavox.spline.basis import bernstein


def bezier_eval(net_h, xi, weight_index=3):
    """Evaluate one homogeneous Bézier net ``(p+1, q+1, r+1, K)`` at ``xi (M, 3)``.

    Direct triple sum over Bernstein products (no sum factorization).
    Returns Euclidean values ``(M, K-1)`` and Jacobians ``(M, K-1, 3)``.
    """
    p1, q1, r1, K = net_h.shape
    Bu = bernstein(p1 - 1, xi[:, 0], derivatives=1)
    Bv = bernstein(q1 - 1, xi[:, 1], derivatives=1)
    Bw = bernstein(r1 - 1, xi[:, 2], derivatives=1)
    M = xi.shape[0]
    h = np.zeros((M, K))
    dh = np.zeros((M, K, 3))
    for a in range(p1):
        for b in range(q1):
            for c in range(r1):
                P = net_h[a, b, c]
                h += (Bu[0][:, a] * Bv[0][:, b] * Bw[0][:, c])[:, None] * P
                dh[:, :, 0] += (Bu[1][:, a] * Bv[0][:, b] * Bw[0][:, c])[:, None] * P
                dh[:, :, 1] += (Bu[0][:, a] * Bv[1][:, b] * Bw[0][:, c])[:, None] * P
                dh[:, :, 2] += (Bu[0][:, a] * Bv[0][:, b] * Bw[1][:, c])[:, None] * P
    w = h[:, weight_index]
    keep = [i for i in range(K) if i != weight_index]
    x = h[:, keep] / w[:, None]
    dx = (dh[:, keep] - x[:, :, None] * dh[:, weight_index][:, None, :]) / w[:, None, None]
    return x, dx
