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


def invert_point(patch, grid_points, x, *, seeds=4, tol=1e-10, max_iter=60):
    """Slow Newton inversion of one patch at one point from a lattice of seeds.

    Parameters
    ----------
    patch : Patch
    grid_points : (nu, nv, nw, 3) float64
    x : (3,) float64

    Returns
    -------
    u : (3,) float64 or None
        Parameters inside the patch domain whose image is ``x`` (``None`` when no
        seed converges inside the domain).
    """
    from igavox.spline.evaluate import evaluate_volume
    lo = np.array([k[p] for k, p in zip(patch.knots, patch.degrees)])
    hi = np.array([k[-p - 1] for k, p in zip(patch.knots, patch.degrees)])
    size = np.ptp(grid_points.reshape(-1, 3), axis=0).max()
    s = (np.arange(seeds) + 0.5) / seeds
    for a in s:
        for b in s:
            for c in s:
                u = lo + np.array([a, b, c]) * (hi - lo)
                for _ in range(max_iter):
                    X, J = evaluate_volume(patch.knots, patch.degrees, grid_points, u[None],
                                           weights=patch.weights, derivatives=True)
                    f = X[0] - x
                    if np.abs(f).max() <= tol * size:
                        if np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12):
                            return u
                        break
                    try:
                        du = np.linalg.solve(J[0], -f)
                    except np.linalg.LinAlgError:
                        break
                    u = np.clip(u + du, lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo))
    return None


def invert_points(patch, grid_points, x, *, seeds=3, tol=1e-10, max_iter=40):
    """Vectorized :func:`invert_point` for many points: (M, 3) parameters or NaN rows.

    Every point starts Newton from every seed of a ``seeds^3`` lattice at once
    (plain NumPy over all point-seed pairs); a point is inside when some seed
    converges to a parameter inside the domain.
    """
    from igavox.spline.evaluate import evaluate_volume
    lo = np.array([k[p] for k, p in zip(patch.knots, patch.degrees)])
    hi = np.array([k[-p - 1] for k, p in zip(patch.knots, patch.degrees)])
    size = np.ptp(grid_points.reshape(-1, 3), axis=0).max()
    s = (np.arange(seeds) + 0.5) / seeds
    S = np.stack(np.meshgrid(s, s, s, indexing="ij"), -1).reshape(-1, 3)
    M = len(x)
    u = np.repeat(lo + S[None] * (hi - lo), M, axis=0).reshape(len(S), M, 3)
    u = u.transpose(1, 0, 2).reshape(-1, 3).copy()
    target = np.repeat(x, len(S), axis=0)
    done = np.zeros(len(u), bool)
    for _ in range(max_iter):
        act = np.flatnonzero(~done)
        if not len(act):
            break
        X, J = evaluate_volume(patch.knots, patch.degrees, grid_points, u[act],
                               weights=patch.weights, derivatives=True)
        f = X - target[act]
        conv = np.abs(f).max(axis=1) <= tol * size
        done[act[conv]] = True
        act, f, J = act[~conv], f[~conv], J[~conv]
        ok = np.abs(np.linalg.det(J)) > 1e-300
        du = np.zeros_like(f)
        du[ok] = np.linalg.solve(J[ok], -f[ok][..., None])[..., 0]
        u[act] = np.clip(u[act] + du, lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo))
    inside = done & np.all(u >= lo - 1e-12, axis=1) & np.all(u <= hi + 1e-12, axis=1)
    inside = inside.reshape(M, len(S))
    out = np.full((M, 3), np.nan)
    uu = u.reshape(M, len(S), 3)
    for m in np.flatnonzero(inside.any(axis=1)):
        out[m] = uu[m, np.argmax(inside[m])]
    return out


def classify(model, frame, points, **kw):
    """Owner patch (+1) of each point by naive inversion, 0 outside: (M,) int."""
    X = model.control_points(frame)
    out = np.zeros(len(points), np.int64)
    for pid, p in enumerate(model.patches):
        g = model.patch_points(X, pid)
        lo, hi = g.reshape(-1, 3).min(0), g.reshape(-1, 3).max(0)
        # convex hull property: points outside the net's box cannot be inside
        cand = np.flatnonzero((out == 0) & np.all(points >= lo - 1e-9, axis=1)
                              & np.all(points <= hi + 1e-9, axis=1))
        if len(cand):
            u = invert_points(p, g, points[cand], **kw)
            out[cand[np.isfinite(u[:, 0])]] = pid + 1
    return out


def distance_to_boundary(model, frame, x, *, n=24):
    """Distance from ``x`` to the union of all patch boundary sides (dense sampling)."""
    from igavox.spline.evaluate import evaluate_volume
    X = model.control_points(frame)
    best = np.inf
    t = np.linspace(0, 1, n)
    for pid, p in enumerate(model.patches):
        g = model.patch_points(X, pid)
        lo = np.array([k[q] for k, q in zip(p.knots, p.degrees)])
        hi = np.array([k[-q - 1] for k, q in zip(p.knots, p.degrees)])
        for axis in range(3):
            for end in (0, 1):
                others = [d for d in range(3) if d != axis]
                S, T = np.meshgrid(t, t, indexing="ij")
                u = np.empty((S.size, 3))
                u[:, others[0]] = lo[others[0]] + S.ravel() * (hi - lo)[others[0]]
                u[:, others[1]] = lo[others[1]] + T.ravel() * (hi - lo)[others[1]]
                u[:, axis] = hi[axis] if end else lo[axis]
                pts = evaluate_volume(p.knots, p.degrees, g, u, weights=p.weights)
                best = min(best, np.linalg.norm(pts - x, axis=1).min())
    return best
