"""Aortic root and arch demo: 27 quadratic NURBS patches with exact circular sections.

The lumen is 9 segments along the vessel (sinus root, 2 ascending, 3 arch, 3
descending) times 3 solid 120-degree sectors.  In every patch ``u`` runs
radially from the centre line (the ``u = 0`` face collapses onto it) to the
wall, ``v`` around one exact rational quadratic 120-degree arc, and ``w``
along the centre line.  Every patch has the tensor structure

    P_ijk = c_k + sigma_k(t) a_i (Cx_j M1_k + Cy_j M2_k),   weights w_j Omega_k

(``a_i``: the linear radial coordinate, ``(Cx_j, Cy_j), w_j``: the unit arc,
``c_k, M1_k, M2_k, Omega_k``: centre line, scaled cross-section axes and
weights of row ``k``).  Straight segments (``Omega = 1``) are
``X = c(w) + u r(w) (cos phi n1 + sin phi n2)``; the root's radius ``r(w)``
bulges (sinus of Valsalva) and the others taper.  The arch is a torus section
(tensor product of two rational arcs).  Both keep every ``w = const`` cross
section an exact circle.

Frames: the wall pulsates by scaling each control row about its centre by
``sigma_k = 1 + a sin(2 pi (t / P - s_k / lambda))``, a wave travelling along
the vessel (``s_k``: arc length of the row's Greville point, ``lambda = c P``).
On straight segments that is exact for any ``sigma_k``.  On a torus segment a
tube radius varying along ``w`` cannot keep exact circles at degree 2 (the
rational arc's numerator would have to stay quadratic), so the wave
coordinate is held at its arch-entry value across the arch: the arch pulsates
in phase.  Fields (control points, exact in the NURBS basis): ``velocity``
(m/s) Poiseuille ``U(w, t) (1 - u^2) T(w)`` along the centre-line tangent
``T`` (``u = rho / r`` exactly) and ``pressure`` (mmHg), both travelling
with the same wave.  Lengths are in mm.
"""

from __future__ import annotations

import math

import numpy as np

from .. import linalg
from ..errors import ModelError
from ..model import Field, Model, Patch
from ..spline.basis import basis_functions, gauss_legendre
from ..spline.refine import refinement_matrix, subdivision_knots

__all__ = ["build", "segments", "centreline", "exact_radius", "exact_volume",
           "exact_velocity", "exact_pressure", "wave", "DEFAULTS", "SEGMENTS"]

#: Default options of :func:`build`.
DEFAULTS = dict(elements=(14, 14, 172), n_frames=161, period=1.0, pulsation=0.03,
                wave_speed=2000.0, peak_velocity=1.2, pressure=(80.0, 120.0))

_RC = 32.0                                  # arch centre-line radius, mm
_E_N2 = np.array([0.0, -1.0, 0.0])           # second cross-section axis everywhere

#: (name, kind, length or sweep (deg), radius control values (3,) of a Bézier in w)
SEGMENTS = (("root", "straight", 24.0, (12.5, 20.0, 14.0)),
            ("ascending-1", "straight", 26.0, (14.0, 13.75, 13.5)),
            ("ascending-2", "straight", 26.0, (13.5, 13.25, 13.0)),
            ("arch-1", "torus", 60.0, (13.0, 13.0, 13.0)),
            ("arch-2", "torus", 60.0, (13.0, 13.0, 13.0)),
            ("arch-3", "torus", 60.0, (13.0, 13.0, 13.0)),
            ("descending-1", "straight", 40.0, (13.0, 12.5, 12.0)),
            ("descending-2", "straight", 40.0, (12.0, 11.5, 11.0)),
            ("descending-3", "straight", 40.0, (11.0, 10.5, 10.0)))


def _options(options: dict) -> dict:
    bad = set(options) - set(DEFAULTS)
    if bad:
        raise ModelError(f"aorta: unknown option(s) {', '.join(sorted(bad))}; "
                         f"choose from {', '.join(DEFAULTS)}")
    o = {**DEFAULTS, **options}
    el = tuple(int(e) for e in o["elements"])
    if len(el) != 3 or min(el[:2]) < 1 or el[2] < len(SEGMENTS):
        raise ModelError(f"aorta: elements={o['elements']!r}: expected (eu >= 1, ev >= 1, "
                         f"ew_total >= {len(SEGMENTS)})")
    o["elements"] = el
    if int(o["n_frames"]) != o["n_frames"] or o["n_frames"] < 1:
        raise ModelError(f"aorta: n_frames={o['n_frames']!r}: expected an integer >= 1")
    return o


def _times(o) -> np.ndarray:
    return np.arange(int(o["n_frames"])) * (o["period"] / int(o["n_frames"]))


def _d(theta):
    """Arch radial direction ``D(theta) = (-cos, 0, sin)`` (theta 0: ascending top)."""
    return np.stack([-np.cos(theta), np.zeros_like(theta), np.sin(theta)], axis=-1)


def segments(**options) -> list[dict]:
    """Layout of the 9 segments (geometry of the reference frame).

    Returns
    -------
    list of dict
        Per segment: ``name``, ``kind`` ("straight"/"torus"), ``patches``
        (3 patch indices), ``s0`` and ``length`` (arc length along the
        centre line, mm), ``ew`` (elements along ``w``), ``knots_w``, and for
        straight segments ``start``, ``tangent``, ``n1``, ``radius_ctrl``; for
        torus segments ``centre``, ``theta0``, ``sweep`` (rad), ``radius``.
    """
    o = _options(options)
    lengths = np.array([L if k == "straight" else _RC * math.radians(L)
                        for _, k, L, _ in SEGMENTS])
    ew_total = o["elements"][2]
    ideal = ew_total * lengths / lengths.sum()
    ew = np.maximum(1, np.floor(ideal)).astype(int)
    for i in np.argsort(-(ideal - ew))[: max(0, ew_total - ew.sum())]:
        ew[i] += 1
    out, s0, z = [], 0.0, 0.0
    theta = 0.0
    h_top = sum(L for _, k, L, _ in SEGMENTS[:3])
    for n, ((name, kind, L, rc), length, e) in enumerate(zip(SEGMENTS, lengths, ew)):
        seg = dict(name=name, kind=kind, patches=[3 * n, 3 * n + 1, 3 * n + 2], s0=s0,
                   length=float(length), ew=int(e),
                   knots_w=np.r_[np.zeros(3), subdivision_knots(np.r_[np.zeros(3), np.ones(3)],
                                                              2, int(e)), np.ones(3)])
        if kind == "straight":
            if theta == 0.0:    # ascending: up the z axis from the annulus at z = 0
                seg.update(start=np.array([0.0, 0.0, z]), tangent=np.array([0.0, 0.0, 1.0]),
                           n1=np.array([-1.0, 0.0, 0.0]))
                z += L
            else:               # descending: down at x = 2 Rc from the arch's end
                seg.update(start=np.array([2 * _RC, 0.0, z]),
                           tangent=np.array([0.0, 0.0, -1.0]), n1=np.array([1.0, 0.0, 0.0]))
                z -= L
            seg["radius_ctrl"] = np.array(rc, dtype=np.float64)
        else:
            sweep = math.radians(L)
            seg.update(centre=np.array([_RC, 0.0, h_top]), theta0=theta, sweep=sweep,
                       radius=float(rc[0]))
            theta += sweep
        out.append(seg)
        s0 += float(length)
    return out


def _greville2(knots: np.ndarray) -> np.ndarray:
    return 0.5 * (knots[1:-2] + knots[2:-1])


def _wave_coordinate(segs, seg, xi) -> np.ndarray:
    """Arc length used by the travelling wave: frozen over the arch."""
    arch = [s for s in segs if s["kind"] == "torus"]
    a0 = arch[0]["s0"]
    a_len = sum(s["length"] for s in arch)
    s = seg["s0"] + seg["length"] * np.asarray(xi, dtype=np.float64)
    if seg["kind"] == "torus":
        return np.full_like(s, a0)
    return np.where(s <= a0, s, s - a_len)


def wave(s, frame: int = 0, **options):
    """Pulsation factor, centre-line velocity and pressure at wave coordinate ``s``.

    Parameters
    ----------
    s : (M,) float64
        Wave coordinate (arc length, frozen across the arch), mm.
    frame : int or (T,) int
        With an array of frames the results are ``(T, M)``.

    Returns
    -------
    sigma : (M,) float64
        ``1 + a sin(phase)``, ``phase = 2 pi (t/P - s / (c P))``.
    velocity : (M,) float64
        Peak (centre-line) axial velocity, m/s: a systolic ``sin^2`` pulse
        over 35 % of the cycle, a small backflow, then rest.
    pressure : (M,) float64
        ``mean + half-range * sin(phase)``, mmHg.
    """
    o = _options(options)
    t = _times(o)[np.asarray(frame)]
    if np.ndim(t):
        t = t[:, None]
    tau = np.mod(t / o["period"] - np.asarray(s, dtype=np.float64)
                 / (o["wave_speed"] * o["period"]), 1.0)
    phase = 2 * np.pi * tau
    sigma = 1.0 + o["pulsation"] * np.sin(phase)
    sys = np.where(tau < 0.35, np.sin(np.pi * np.minimum(tau, 0.35) / 0.35) ** 2, 0.0)
    back = np.where((tau >= 0.35) & (tau < 0.5),
                    -0.1 * np.sin(np.pi * (np.clip(tau, 0.35, 0.5) - 0.35) / 0.15), 0.0)
    pd, ps = o["pressure"]
    pressure = 0.5 * (pd + ps) + 0.5 * (ps - pd) * np.sin(phase)
    return sigma, o["peak_velocity"] * (sys + back), pressure


def _rows(seg, R):
    """Refined row data of one segment: c, M1, M2, T (nw, 3), Omega, r (nw,)."""
    if seg["kind"] == "straight":
        rc = seg["radius_ctrl"]
        L, t0 = seg["length"], seg["tangent"]
        c = seg["start"][None] + np.array([0.0, 0.5, 1.0])[:, None] * L * t0[None]
        om = np.ones(3)
        M1 = rc[:, None] * seg["n1"][None]
        M2 = rc[:, None] * _E_N2[None]
        T = np.repeat(t0[None], 3, axis=0)
    else:
        th = seg["theta0"] + seg["sweep"] * np.array([0.0, 0.5, 1.0])
        half = seg["sweep"] / 2
        D = _d(th) * np.array([1.0, 1.0 / math.cos(half), 1.0])[:, None]
        om = np.array([1.0, math.cos(half), 1.0])
        c = seg["centre"][None] + _RC * D
        M1 = seg["radius"] * D
        M2 = seg["radius"] * np.repeat(_E_N2[None], 3, axis=0)
        T = np.stack([D[:, 2], np.zeros(3), -D[:, 0]], axis=-1)    # D rotated by 90 deg
    h = np.concatenate([om[:, None] * np.concatenate([c, M1, M2, T], axis=1), om[:, None]], 1)
    h = linalg.matmul(R, h)
    om = h[:, -1]
    c, M1, M2, T = np.split(h[:, :-1] / om[:, None], 4, axis=1)
    if seg["kind"] == "straight":
        r = np.linalg.norm(M1, axis=1)
    else:
        r = np.full(len(om), seg["radius"])
    return c, M1, M2, T, om, r


def _refine1(n: int):
    k = np.r_[np.zeros(3), np.ones(3)]
    return refinement_matrix(k, 2, subdivision_knots(k, 2, n))


def build(**options) -> Model:
    """Build the aorta demo.

    Parameters
    ----------
    elements : (3,) int
        ``(eu, ev, ew_total)``: elements per patch radially and around each
        120-degree sector, and along the whole vessel (split over the 9
        segments by length).  ``(14, 14, 172)`` gives 145,920 control points
        and 39,480 boundary Bézier faces.
    n_frames : int
        Frames over one ``period`` (161; times ``k P / n_frames``).
    period : float
        Cardiac cycle, s.
    pulsation : float
        Relative wall pulsation amplitude ``a``.
    wave_speed : float
        Speed of the travelling wave, mm/s.
    peak_velocity : float
        Peak centre-line velocity, m/s.
    pressure : (2,) float
        Diastolic and systolic pressure, mmHg.

    Returns
    -------
    Model
        27 quadratic NURBS patches, fields ``velocity`` (vector, m/s) and
        ``pressure`` (scalar, mmHg) at the control points.
    """
    o = _options(options)
    eu, ev, _ = o["elements"]
    T = int(o["n_frames"])
    segs = segments(**options)
    ku, Ru = _refine1(eu)
    kv, Rv = _refine1(ev)
    a = linalg.matvec(Ru, [0.0, 0.5, 1.0])                    # linear radial coordinate
    b = linalg.matvec(Ru, [1.0, 1.0, 0.0])                    # 1 - u^2 (blossom values)
    patches, blocks = [], []
    for n, seg in enumerate(segs):
        kw, Rw = _refine1(seg["ew"])
        c, M1, M2, Tg, om, _ = _rows(seg, Rw)
        if n:   # the joint row is one analytic point: make both sides bit-identical
            c[0], M1[0], M2[0], Tg[0] = last
        last = (c[-1], M1[-1], M2[-1], Tg[-1])
        sw = _wave_coordinate(segs, seg, _greville2(kw))
        for sector in range(3):
            phi = np.radians(np.mod(120.0 * sector + np.array([0.0, 60.0, 120.0]), 360.0))
            wv0 = np.array([1.0, 0.5, 1.0])
            rad = np.array([1.0, 2.0, 1.0])
            hv = linalg.matmul(Rv, np.stack([wv0 * rad * np.cos(phi),
                                             wv0 * rad * np.sin(phi), wv0], -1))
            wv = hv[:, 2]
            Cx, Cy = hv[:, 0] / wv, hv[:, 1] / wv
            off = (a[:, None, None, None] * (Cx[None, :, None, None] * M1[None, None]
                                             + Cy[None, :, None, None] * M2[None, None]))
            W = np.broadcast_to(wv[None, :, None] * om[None, None, :],
                                (len(a), len(wv), len(om))).copy()
            patches.append(Patch(degrees=(2, 2, 2), knots=(ku, kv, kw), weights=W,
                                 name=f"{seg['name']}/sector-{sector}"))
            blocks.append((c, off.reshape(-1, len(om), 3), Tg, sw))
    N = sum(p.n_control_points for p in patches)
    waves = [wave(sw, np.arange(T), **options) for (_, _, _, sw) in blocks[::3]]
    series = _AortaSeries(blocks, waves, b, N, T)
    frames, vel, pres = (_SeriesView(series, k) for k in ("points", "velocity", "pressure"))
    fields = [Field(name="velocity", kind="vector", location="control_points", values=vel,
                    units="m/s"),
              Field(name="pressure", kind="scalar", location="control_points", values=pres,
                    units="mmHg")]
    return Model(patches=patches, control_points=frames, times=_times(o), fields=fields,
                 source="demo:aorta",
                 metadata={"demo": "aorta", "options": o, "length_unit": "mm", "time_unit": "s",
                           "segments": [s["name"] for s in segs]})


class _AortaSeries:
    """Computes one frame of the aorta on demand (the pulsation is analytic).

    Keeping all 161 frames of points, velocity and pressure in memory would take
    1.3 GB; one frame of each takes 8 MB and about a millisecond.
    """

    def __init__(self, blocks, waves, b, N, T):
        self.blocks, self.waves, self.b, self.N, self.T = blocks, waves, b, N, T
        self._cache = (None, None)

    def frame(self, t: int):
        if not -self.T <= t < self.T:
            raise IndexError(f"aorta: frame {t} out of range ({self.T} frames)")
        t = t % self.T
        if self._cache[0] == t:
            return self._cache[1]
        N = self.N
        pts, vel, pres = np.empty((N, 3)), np.empty((N, 3)), np.empty((N, 1))
        start = 0
        for pi, (c, off, Tg, sw) in enumerate(self.blocks):
            nij, nw = off.shape[:2]
            sl = slice(start, start + nij * nw)
            sig, U, p = (x[t] for x in self.waves[pi // 3])          # (nw,) each
            pts[sl] = (sig[None, :, None] * off + c[None]).reshape(-1, 3)
            bi = np.repeat(self.b, nij // len(self.b))               # radial index of (i, j)
            vel[sl] = ((U[:, None] * Tg)[None] * bi[:, None, None]).reshape(-1, 3)
            pres[sl, 0] = np.broadcast_to(p[None, :], (nij, nw)).reshape(-1)
            start += nij * nw
        out = {"points": pts, "velocity": vel, "pressure": pres}
        for v in out.values():
            v.setflags(write=False)
        self._cache = (t, out)
        return out


class _SeriesView:
    """Frame source over one quantity of an :class:`_AortaSeries`."""

    def __init__(self, series: _AortaSeries, key: str):
        self.series, self.key = series, key

    def __len__(self) -> int:
        return self.series.T

    def __getitem__(self, t):
        if isinstance(t, slice):
            return np.stack([self[i] for i in range(*t.indices(len(self)))])
        return self.series.frame(int(t))[self.key]

    def __array__(self, dtype=None, copy=None):
        a = self[:]
        return a if dtype is None else a.astype(dtype)


def _segment(seg, options):
    segs = segments(**options)
    if isinstance(seg, str):
        names = [s["name"] for s in segs]
        if seg not in names:
            raise ModelError(f"aorta: unknown segment {seg!r}; choose one of {names}")
        seg = names.index(seg)
    return segs, segs[int(seg)]


def centreline(segment, w, **options):
    """Centre-line point and unit tangent of a segment at parameters ``w``.

    Parameters
    ----------
    segment : int or str
        Index (0..8) or name from :data:`SEGMENTS`.
    w : (M,) float64

    Returns
    -------
    points : (M, 3) float64
    tangents : (M, 3) float64
        The arch uses the rational arc's angle ``theta(w) = theta0 + S/2 +
        2 atan(tan(S/4) (2w - 1))`` (knot insertion keeps the parametrization).
    """
    _, s = _segment(segment, options)
    w = np.atleast_1d(np.asarray(w, dtype=np.float64))
    if s["kind"] == "straight":
        return (s["start"][None] + s["length"] * w[:, None] * s["tangent"][None],
                np.repeat(s["tangent"][None], len(w), axis=0))
    th = s["theta0"] + s["sweep"] / 2 + 2 * np.arctan(np.tan(s["sweep"] / 4) * (2 * w - 1))
    D = _d(th)
    return s["centre"][None] + _RC * D, np.stack([D[:, 2], 0 * th, -D[:, 0]], axis=-1)


def _row_spline(seg, segs, w, frame, options, what):
    """Evaluate a per-row quantity ``sum_k N_k(w) q_k`` on the refined w basis."""
    kw, Rw = _refine1(seg["ew"])
    _, _, _, _, _, r = _rows(seg, Rw)
    sigma, U, p = wave(_wave_coordinate(segs, seg, _greville2(kw)), frame, **options)
    q = {"radius": sigma * r, "velocity": U, "pressure": p}[what]
    spans, N = basis_functions(kw, 2, np.atleast_1d(np.asarray(w, dtype=np.float64)))
    return np.einsum("ma,ma->m", N[0], q[spans[:, None] - 2 + np.arange(3)])


def exact_radius(segment, w, frame: int = 0, **options) -> np.ndarray:
    """Wall radius of the cross-section ``w`` at ``frame``: ``(M,)``, mm.

    ``r_t(w) = sum_k N_k(w) sigma_k(t) r_k`` on the refined ``w`` basis
    (constant across the arch); every cross-section is an exact circle of this
    radius about :func:`centreline`.
    """
    segs, s = _segment(segment, options)
    return _row_spline(s, segs, w, frame, options, "radius")


def exact_velocity(segment, u, w, frame: int = 0, **options) -> np.ndarray:
    """Velocity field at parameters ``(u, *, w)``: ``U(w) (1 - u^2) T(w)``, ``(M, 3)``.

    ``u = rho / r_t(w)`` is the relative distance from the centre line (the
    map is linear in ``u``), so this is Poiseuille flow with centre-line
    velocity ``U(w) = sum_k N_k(w) U_k(t)`` (m/s) along the tangent.
    """
    segs, s = _segment(segment, options)
    u = np.atleast_1d(np.asarray(u, dtype=np.float64))
    _, tan = centreline(segment, w, **options)
    U = _row_spline(s, segs, w, frame, options, "velocity")
    return (U * (1.0 - u ** 2))[:, None] * tan


def exact_pressure(segment, w, frame: int = 0, **options) -> np.ndarray:
    """Pressure at cross-section ``w`` (uniform over it): ``(M,)``, mmHg."""
    segs, s = _segment(segment, options)
    return _row_spline(s, segs, w, frame, options, "pressure")


def exact_volume(frame: int = 0, **options) -> float:
    """Lumen volume at ``frame``, mm^3.

    Straight segments: ``pi L int_0^1 r_t(w)^2 dw`` (a piecewise quartic,
    integrated exactly by 3-point Gauss-Legendre per span); arch segments:
    Pappus, ``pi r_t^2 Rc sweep``.
    """
    segs = segments(**options)
    g, gw = gauss_legendre(3)
    total = 0.0
    for n, s in enumerate(segs):
        if s["kind"] == "torus":
            r = float(exact_radius(n, [0.5], frame, **options)[0])
            total += math.pi * r * r * _RC * s["sweep"]
            continue
        brk = np.unique(s["knots_w"])
        h = np.diff(brk)
        w = (brk[:-1, None] + h[:, None] * g[None]).reshape(-1)
        r = exact_radius(n, w, frame, **options)
        total += math.pi * s["length"] * float(np.sum((h[:, None] * gw[None]).reshape(-1) * r * r))
    return total
