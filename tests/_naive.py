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


def _newton_batch(patch, grid_points, u, target, lo, hi, tol, max_iter):
    """Newton from many starts ``u`` (N, 3) towards ``target`` (N, 3), each on its own.

    Steps may leave the domain ``[lo, hi]`` by a fifth of its size; returns
    (N,) bool: converged (``|x - target|_inf <= tol``) inside the domain.
    """
    from igavox.spline.evaluate import evaluate_volume
    done = np.zeros(len(u), bool)
    for _ in range(max_iter):
        act = np.flatnonzero(~done)
        if not len(act):
            break
        X, J = evaluate_volume(patch.knots, patch.degrees, grid_points, u[act],
                               weights=patch.weights, derivatives=True)
        f = X - target[act]
        conv = np.abs(f).max(axis=1) <= tol
        done[act[conv]] = True
        act, f, J = act[~conv], f[~conv], J[~conv]
        ok = np.abs(np.linalg.det(J)) > 1e-300
        du = np.zeros_like(f)
        du[ok] = np.linalg.solve(J[ok], -f[ok][..., None])[..., 0]
        u[act] = np.clip(u[act] + du, lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo))
    return done & np.all(u >= lo - 1e-12, axis=1) & np.all(u <= hi + 1e-12, axis=1)


def invert_points(patch, grid_points, x, *, seeds=3, tol=1e-10, max_iter=40):
    """Vectorized :func:`invert_point` for many points: (M, 3) parameters or NaN rows.

    Every point starts Newton from every seed of a ``seeds^3`` lattice at once
    (plain NumPy over all point-seed pairs); a point is inside when some seed
    converges to a parameter inside the domain.
    """
    lo = np.array([k[p] for k, p in zip(patch.knots, patch.degrees)])
    hi = np.array([k[-p - 1] for k, p in zip(patch.knots, patch.degrees)])
    size = np.ptp(grid_points.reshape(-1, 3), axis=0).max()
    s = (np.arange(seeds) + 0.5) / seeds
    S = np.stack(np.meshgrid(s, s, s, indexing="ij"), -1).reshape(-1, 3)
    M = len(x)
    u = np.repeat(lo + S[None] * (hi - lo), M, axis=0).reshape(len(S), M, 3)
    u = u.transpose(1, 0, 2).reshape(-1, 3).copy()
    target = np.repeat(x, len(S), axis=0)
    inside = _newton_batch(patch, grid_points, u, target, lo, hi, tol * size, max_iter)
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


# --------------------------------------------------------------------------------------
# Nearest boundary point (for the accuracy tests): exact to rounding, not just sampled.
# --------------------------------------------------------------------------------------

def _domain(p):
    lo = np.array([k[q] for k, q in zip(p.knots, p.degrees)], dtype=np.float64)
    hi = np.array([k[-q - 1] for k, q in zip(p.knots, p.degrees)], dtype=np.float64)
    return lo, hi


class Boundary:
    """Every patch side of one frame cut into its smooth pieces (knot-span cells).

    A piece is one knot-span cell ``[a0, a1] x [b0, b1]`` of one side ``(axis, end)``
    of one patch: the side's map is polynomial (rational) there, so its normal and
    curvature are smooth inside and a C0 knot line or a patch edge is a piece edge.
    Every piece is sampled on a ``samples x samples`` lattice (corners included)
    once; :meth:`nearest` refines from those samples. Sides are evaluated with
    :func:`igavox.spline.evaluate.evaluate_volume` on the patch itself (not the
    voxelizer's Bézier extraction).
    """

    def __init__(self, model, frame=0, *, samples=6):
        from igavox.spline.evaluate import evaluate_volume
        self._ev = evaluate_volume
        self.model = model
        X = model.control_points(frame)
        self.grids = [model.patch_points(X, pid) for pid in range(model.n_patches)]
        allpts = X.reshape(-1, 3)
        self.size = float(np.linalg.norm(allpts.max(0) - allpts.min(0)))
        t = np.linspace(0.0, 1.0, samples)
        S, T = np.meshgrid(t, t, indexing="ij")
        S, T = S.ravel(), T.ravel()
        rows = []          # (patch, axis, end, a0, a1, b0, b1)
        pts = []
        self.orient = np.empty(model.n_patches)
        for pid, p in enumerate(model.patches):
            lo, hi = _domain(p)
            g = self.grids[pid]
            # handedness: sign of the integral of det J over a 4^3 interior lattice
            c = (np.arange(4) + 0.5) / 4
            C = np.stack(np.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
            _, J = evaluate_volume(p.knots, p.degrees, g, lo + C * (hi - lo),
                                   weights=p.weights, derivatives=True)
            self.orient[pid] = 1.0 if np.linalg.det(J).sum() >= 0 else -1.0
            brk = [np.unique(np.clip(k, l, h)) for k, l, h in zip(p.knots, lo, hi)]
            for axis in range(3):
                oa, ob = [d for d in range(3) if d != axis]
                A, B = brk[oa], brk[ob]
                for end in (0, 1):
                    fixed = hi[axis] if end else lo[axis]
                    cells = [(a0, a1, b0, b1) for a0, a1 in zip(A[:-1], A[1:])
                             for b0, b1 in zip(B[:-1], B[1:])]
                    cells = np.array(cells, dtype=np.float64).reshape(-1, 4)
                    u = np.empty((len(cells), len(S), 3))
                    u[..., axis] = fixed
                    a0, a1, b0, b1 = (cells[:, None, j] for j in range(4))
                    u[..., oa] = a0 + S[None] * (a1 - a0)
                    u[..., ob] = b0 + T[None] * (b1 - b0)
                    x = evaluate_volume(p.knots, p.degrees, g, u.reshape(-1, 3),
                                        weights=p.weights)
                    pts.append(x.reshape(len(cells), len(S), 3))
                    rows += [(pid, axis, end, *cl) for cl in cells]
        self.rows = np.array(rows, dtype=np.float64)
        self.patch = self.rows[:, 0].astype(np.int64)
        self.axis = self.rows[:, 1].astype(np.int64)
        self.end = self.rows[:, 2].astype(np.int64)
        self.rect = self.rows[:, 3:].reshape(-1, 2, 2)      # [[a0, a1], [b0, b1]]
        self.free = np.array([[d for d in range(3) if d != a] for a in self.axis],
                             np.int64).reshape(-1, 2)
        dom = [_domain(p) for p in model.patches]
        self.fixed = np.array([dom[p][1][a] if e else dom[p][0][a]
                               for p, a, e in zip(self.patch, self.axis, self.end)])
        self.extent = np.array([(dom[p][1] - dom[p][0])[a]
                                for p, a in zip(self.patch, self.axis)])
        self.samples = np.concatenate(pts)                    # (K, S, 3)
        # cover radius: every point of a piece lies within this of one of its samples
        # (the largest diagonal of its sample lattice's cells, times 1.5 for the bulge
        # of a curved cell beyond its corners)
        L = self.samples.reshape(len(self.samples), samples, samples, 3)
        d1 = np.linalg.norm(L[:, 1:, 1:] - L[:, :-1, :-1], axis=3)
        d2 = np.linalg.norm(L[:, 1:, :-1] - L[:, :-1, 1:], axis=3)
        self.cover = 1.5 * np.maximum(d1, d2).reshape(len(L), -1).max(1)

    # -- evaluation of one piece set at face parameters st (K, 2) --------------------
    def _params(self, idx, st):
        u = np.empty((len(idx), 3))
        k = np.arange(len(idx))
        u[k, self.axis[idx]] = self.fixed[idx]
        u[k, self.free[idx, 0]] = st[:, 0]
        u[k, self.free[idx, 1]] = st[:, 1]
        return u

    def _eval(self, idx, st, derivatives=False, nudge=0.0):
        """Positions (and 3x3 volume Jacobians) at face parameters of pieces ``idx``.

        ``nudge`` moves the evaluation point that fraction of the cell size into the
        cell (and into the patch along the side's axis) so that one-sided derivatives
        of this piece are taken on a C0 knot line or at the patch's end knots.
        """
        idx = np.asarray(idx)
        st = np.asarray(st, dtype=np.float64)
        if nudge:
            r = self.rect[idx]
            st = np.clip(st, r[:, :, 0] + nudge * (r[:, :, 1] - r[:, :, 0]),
                         r[:, :, 1] - nudge * (r[:, :, 1] - r[:, :, 0]))
        u = self._params(idx, st)
        if nudge:
            k = np.arange(len(idx))
            ax = self.axis[idx]
            u[k, ax] += np.where(self.end[idx] == 1, -nudge, nudge) * self.extent[idx]
        X = np.empty((len(idx), 3))
        J = np.empty((len(idx), 3, 3)) if derivatives else None
        pat = self.patch[idx]
        for pid in np.unique(pat):
            sel = np.flatnonzero(pat == pid)
            p = self.model.patches[pid]
            out = self._ev(p.knots, p.degrees, self.grids[pid], u[sel], weights=p.weights,
                           derivatives=derivatives)
            if derivatives:
                X[sel], J[sel] = out
            else:
                X[sel] = out
        return (X, J) if derivatives else X

    def _tangents(self, idx, J):
        """Face tangents ``(K, 3, 2)`` (derivatives along the two free parameters)."""
        f = self.free[np.asarray(idx)]
        return np.take_along_axis(J, np.repeat(f[:, None, :], 3, axis=1), axis=2)

    def _refine(self, idx, st, x, iters=60):
        """Projected Gauss-Newton on |S(s, t) - x|^2 over each piece's cell."""
        idx = np.asarray(idx)
        r = self.rect[idx]
        lo, hi = r[:, :, 0], r[:, :, 1]
        span = hi - lo
        st = np.array(st, dtype=np.float64)
        X = self._eval(idx, st)
        f = ((X - x) ** 2).sum(1)
        alphas = np.array([1.0, 0.5, 0.25, 0.1, 0.03, 0.01])
        act = np.arange(len(idx))
        for _ in range(iters):
            if not len(act):
                break
            ia = idx[act]
            X, J = self._eval(ia, st[act], derivatives=True)
            T = self._tangents(ia, J)
            g = np.einsum("kia,ki->ka", T, X - x)
            H = np.einsum("kia,kib->kab", T, T)
            s, l, u, sp = st[act], lo[act], hi[act], span[act]
            free = ~(((s <= l + 1e-15 * sp) & (g > 0)) | ((s >= u - 1e-15 * sp) & (g < 0)))
            # reduced Newton step: both free (2x2), one free (1x1), none
            det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] * H[:, 1, 0]
            both = free.all(1) & (np.abs(det) > 1e-30 * (H[:, 0, 0] * H[:, 1, 1] + 1e-300))
            step = np.zeros_like(s)
            step[:, 0] = np.where(both, (-g[:, 0] * H[:, 1, 1] + g[:, 1] * H[:, 0, 1])
                                  / np.where(both, det, 1.0), 0.0)
            step[:, 1] = np.where(both, (-g[:, 1] * H[:, 0, 0] + g[:, 0] * H[:, 1, 0])
                                  / np.where(both, det, 1.0), 0.0)
            for j in range(2):
                one = ~both & free[:, j] & ((~free[:, 1 - j]) | (j == 0))
                step[:, j] = np.where(one, -g[:, j] / np.maximum(H[:, j, j], 1e-300),
                                      step[:, j])
            moving = np.any(np.abs(step) > 1e-15 * sp, axis=1)
            act, s, l, u, step = act[moving], s[moving], l[moving], u[moving], step[moving]
            if not len(act):
                break
            # line search over a fixed set of step lengths (vectorized)
            cand = np.clip(s[:, None] + alphas[None, :, None] * step[:, None],
                           l[:, None], u[:, None])
            Xc = self._eval(np.repeat(idx[act], len(alphas)), cand.reshape(-1, 2))
            fc = ((Xc - x) ** 2).sum(1).reshape(len(act), len(alphas))
            best = fc.argmin(1)
            fb = fc[np.arange(len(act)), best]
            better = fb < f[act]
            st[act[better]] = cand[better, best[better]]
            f[act[better]] = fb[better]
            act = act[better]
        return st, np.sqrt(f)

    def nearest(self, x, *, neighbourhood=0.0):
        """Nearest boundary point of ``x`` and the pieces near it.

        Returns a dict: ``distance``, ``point``, ``piece``, and ``near``: a list of
        ``(piece, patch, distance, point, outward unit normal, max |curvature|)`` for
        every piece whose own nearest point lies within ``distance + neighbourhood`` of
        ``x`` (the nearest piece first). Normal and curvature are the piece's own
        (one-sided at its edges); NaN where the side is collapsed there.
        """
        x = np.asarray(x, dtype=np.float64)
        d = np.linalg.norm(self.samples - x, axis=2)          # (K, S)
        dmin = d.min(1)
        D = dmin.min()
        # the true nearest point lies within its piece's cover radius of a sample
        cand = np.flatnonzero(dmin <= D + self.cover + neighbourhood)
        ns = int(round(np.sqrt(self.samples.shape[1])))
        t = np.linspace(0.0, 1.0, ns)
        S, T = np.meshgrid(t, t, indexing="ij")
        lat = np.stack([S.ravel(), T.ravel()], 1)
        j = d[cand].argmin(1)
        r = self.rect[cand]
        st0 = r[:, :, 0] + lat[j] * (r[:, :, 1] - r[:, :, 0])
        st, dist = self._refine(cand, st0, x)
        order = np.argsort(dist)
        cand, st, dist = cand[order], st[order], dist[order]
        keep = dist <= dist[0] + neighbourhood
        cand, st, dist = cand[keep], st[keep], dist[keep]
        P = self._eval(cand, st)
        n, kap = self.normal_curvature(cand, st)
        near = [(int(c), int(self.patch[c]), float(dd), P[k], n[k], float(kap[k]))
                for k, (c, dd) in enumerate(zip(cand, dist))]
        return {"distance": float(dist[0]), "point": P[0], "piece": int(cand[0]),
                "near": near}

    def normal_curvature(self, idx, st):
        """Outward unit normals and max |principal curvature| of pieces at ``st``."""
        idx = np.asarray(idx)
        r = self.rect[idx]
        span = r[:, :, 1] - r[:, :, 0]
        # derivatives inside the piece: nudge 1e-9 of the cell into it
        _, J = self._eval(idx, st, derivatives=True, nudge=1e-9)
        n = np.empty((len(idx), 3))
        for k, i in enumerate(idx):
            a = self.axis[i]
            # outward normal of side (axis, end): (x_{a+1} x x_{a+2}) times the side's
            # sign and the patch's handedness (a left-handed patch flips it)
            c = np.cross(J[k, :, (a + 1) % 3], J[k, :, (a + 2) % 3])
            c *= (1.0 if self.end[i] else -1.0) * self.orient[self.patch[i]]
            nc = np.linalg.norm(c)
            scale = np.linalg.norm(J[k, :, (a + 1) % 3]) * np.linalg.norm(J[k, :, (a + 2) % 3])
            n[k] = c / nc if nc > 1e-12 * max(scale, 1e-300) else np.nan
        # second derivatives by central differences of the tangents, inside the cell
        eta = 1e-4
        c0 = np.clip(st, r[:, :, 0] + 2 * eta * span, r[:, :, 1] - 2 * eta * span)
        T0 = self._tangents(idx, self._eval(idx, c0, derivatives=True)[1])
        D2 = np.empty((len(idx), 3, 2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = 1.0
            Tp = self._tangents(idx, self._eval(idx, c0 + eta * span * e, derivatives=True)[1])
            Tm = self._tangents(idx, self._eval(idx, c0 - eta * span * e, derivatives=True)[1])
            D2[:, :, :, j] = (Tp - Tm) / (2 * eta * span[:, j, None, None])
        kap = np.empty(len(idx))
        for k in range(len(idx)):
            I1 = T0[k].T @ T0[k]
            nn = np.cross(T0[k][:, 0], T0[k][:, 1])
            if np.linalg.norm(nn) <= 1e-12 * np.sqrt(max(np.trace(I1), 1e-300)) ** 2:
                kap[k] = np.nan
                continue
            nn /= np.linalg.norm(nn)
            II = np.einsum("i,iab->ab", nn, D2[k])
            II = 0.5 * (II + II.T)
            try:
                ev = np.linalg.eigvals(np.linalg.solve(I1, II))
                kap[k] = float(np.abs(ev).max())
            except np.linalg.LinAlgError:
                kap[k] = np.nan
        return n, kap


def classify_dense(model, frame, points, *, per_span=3, nearest=6, tol=1e-10, max_iter=60):
    """:func:`classify` with Newton seeded from the nearest points of a dense lattice.

    Each patch is sampled at ``per_span + 1`` parameters per knot span and direction
    (every knot included); each point starts Newton from its ``nearest`` closest
    lattice samples of every patch whose net box holds it (all point-seed pairs at
    once, plain NumPy). A converged root inside the parameter domain proves the point
    inside; a patch with many spans (a coil spring, a long tube) defeats the fixed
    ``seeds^3`` lattice of :func:`invert_points`, not this one. Returns owner patch + 1,
    or 0.
    """
    from igavox.spline.evaluate import evaluate_volume
    X = model.control_points(frame)
    points = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(points), np.int64)
    for pid, p in enumerate(model.patches):
        g = model.patch_points(X, pid)
        lo, hi = _domain(p)
        size = np.ptp(g.reshape(-1, 3), axis=0).max()
        blo, bhi = g.reshape(-1, 3).min(0), g.reshape(-1, 3).max(0)
        cand = np.flatnonzero((out == 0) & np.all(points >= blo - 1e-9, axis=1)
                              & np.all(points <= bhi + 1e-9, axis=1))
        if not len(cand):
            continue
        axes = []
        for d in range(3):
            br = np.unique(np.clip(p.knots[d], lo[d], hi[d]))
            f = np.arange(per_span) / per_span
            axes.append(np.r_[(br[:-1, None] + f[None] * np.diff(br)[:, None]).ravel(), br[-1]])
        U = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        S = evaluate_volume(p.knots, p.degrees, g, U, weights=p.weights)
        k = min(nearest, len(U))
        d2 = ((points[cand, None, :] - S[None]) ** 2).sum(2)          # (C, L)
        near = np.argpartition(d2, k - 1, axis=1)[:, :k]               # (C, k)
        u = U[near].reshape(-1, 3).copy()
        target = np.repeat(points[cand], k, axis=0)
        inside = _newton_batch(p, g, u, target, lo, hi, tol * size, max_iter)
        hit = inside.reshape(len(cand), k).any(axis=1)
        out[cand[hit]] = pid + 1
    return out
