"""Cardiac-like demo: a beating left-ventricle shell of tricubic-Hermite elements.

The reference myocardium is a truncated prolate-spheroidal shell

    X0(theta, mu, lam) = (d sinh(lam) sin(mu) cos(theta),
                          d sinh(lam) sin(mu) sin(theta),
                         -d cosh(lam) cos(mu))

with ``theta`` circumferential, ``mu`` from the apex (0) to the base
(``mu_base``) and ``lam`` transmural (endocardium to epicardium).  The
default mesh has 9 x 6 x 3 = 162 elements (circumferential x longitudinal x
transmural); the 27 elements at the apex are collapsed: their two apex-side
nodes coincide, so the element face ``xi2 = 0`` degenerates to a line.

Frames are an analytic heartbeat ``X_t = (rho_t cos(theta + psi_t),
rho_t sin(theta + psi_t), z_t)`` (radial contraction with wall thickening,
long-axis shortening towards a fixed epicardial apex, and a twist growing
from base to apex), or an affine test motion ``X_t = A_t X0``.  Node values
and all derivatives (d1, d2, d12, d3, d13, d23, d123) are the exact partial
derivatives of the deformed map, written out by the chain rule in
:func:`exact_map`; nodal derivatives are taken with respect to arc-length-
like node parameters and the element scale factors (EX convention: element
parameters = node values x scale factors) restore the element derivatives.

Fields: ``strain`` (Green-Lagrange, reference frame 0, 3x3x3 Gauss points,
computed from the Bézier model itself), ``transmural`` and ``fiber_angle``
(scalars at the Hermite nodes, exactly linear through the wall).
"""

from __future__ import annotations

import math

import numpy as np

from .. import linalg
from ..builder import from_hermite
from ..errors import ModelError
from ..model import Field
from ..spline.basis import bernstein, gauss_legendre
from ..spline.hermite import hermite_to_bezier

__all__ = ["build", "hermite_data", "exact_map", "node_parameters", "exact_volume",
           "affine_matrices", "affine_strain", "heartbeat_profile", "collapsed_elements",
           "DEFAULTS"]

#: Default options of :func:`build` (lengths in mm, angles in degrees, time in s).
DEFAULTS = dict(elements=(9, 6, 3), n_frames=200, period=1.0, focus=35.0,
                lambda_endo=0.65, lambda_epi=0.95, mu_base=120.0,
                motion="heartbeat", contraction=0.25, thickening=0.6, shortening=0.12,
                torsion=15.0, endo_twist=0.5, systole=0.6,
                affine=((1.10, 0.05, 0.00), (0.00, 0.95, 0.04), (0.02, 0.00, 0.90)),
                fiber_endo=60.0, fiber_epi=-60.0)


def _options(options: dict) -> dict:
    bad = set(options) - set(DEFAULTS)
    if bad:
        raise ModelError(f"heart: unknown option(s) {', '.join(sorted(bad))}; "
                         f"choose from {', '.join(DEFAULTS)}")
    o = {**DEFAULTS, **options}
    el = tuple(int(e) for e in o["elements"])
    if len(el) != 3 or el[0] < 3 or el[1] < 1 or el[2] < 1:
        raise ModelError(f"heart: elements={o['elements']!r}: expected (>=3, >=1, >=1)")
    o["elements"] = el
    if int(o["n_frames"]) != o["n_frames"] or o["n_frames"] < 1:
        raise ModelError(f"heart: n_frames={o['n_frames']!r}: expected an integer >= 1")
    if not 0 < o["lambda_endo"] < o["lambda_epi"]:
        raise ModelError("heart: need 0 < lambda_endo < lambda_epi")
    if not 0 < o["mu_base"] < 180:
        raise ModelError("heart: mu_base must be in (0, 180) degrees")
    if o["motion"] not in ("heartbeat", "affine", "static"):
        raise ModelError(f"heart: motion={o['motion']!r}: choose heartbeat, affine or static")
    return o


def heartbeat_profile(t, *, period: float = 1.0, systole: float = 0.6) -> np.ndarray:
    """Activation ``h(t)`` in [0, 1]: ``sin^2(pi t / (systole period))``, 0 after.

    ``t`` is time in seconds (mod ``period``); ``h(0) = 0`` is end-diastole.
    """
    tau = np.mod(np.asarray(t, dtype=np.float64), period) / (systole * period)
    return np.where(tau < 1.0, np.sin(np.pi * np.minimum(tau, 1.0)) ** 2, 0.0)


def _times(o) -> np.ndarray:
    return np.arange(int(o["n_frames"])) * (o["period"] / int(o["n_frames"]))


def affine_matrices(**options) -> np.ndarray:
    """``A_t = I + s (A - I)``, ``s = t / (T - 1)``, of ``motion="affine"``: ``(T, 3, 3)``."""
    o = _options(options)
    T = int(o["n_frames"])
    s = np.arange(T) / max(T - 1, 1)
    A = np.asarray(o["affine"], dtype=np.float64)
    return np.eye(3)[None] + s[:, None, None] * (A - np.eye(3))[None]


def affine_strain(A) -> np.ndarray:
    """Green-Lagrange strain ``(A^T A - I) / 2`` in Voigt order xx,yy,zz,yz,xz,xy.

    Parameters
    ----------
    A : (..., 3, 3) float64

    Returns
    -------
    E : (..., 6) float64
    """
    A = np.asarray(A, dtype=np.float64)
    E = 0.5 * (linalg.matmul(np.swapaxes(A, -1, -2), A) - np.eye(3))
    return _voigt(E)


def _voigt(E: np.ndarray) -> np.ndarray:
    return np.stack([E[..., 0, 0], E[..., 1, 1], E[..., 2, 2], E[..., 1, 2],
                     E[..., 0, 2], E[..., 0, 1]], axis=-1)


def _jets(mu, lam, t, o):
    """Partials (f, f_mu, f_lam, f_mu_lam) of rho, psi, z at frame time ``t``."""
    d = o["focus"]
    sl, cl, sm, cm = np.sinh(lam), np.cosh(lam), np.sin(mu), np.cos(mu)
    rho0 = np.stack([d * sl * sm, d * sl * cm, d * cl * sm, d * cl * cm])
    z0 = np.stack([-d * cl * cm, d * cl * sm, -d * sl * cm, d * sl * sm])
    zero = np.zeros((4,) + np.shape(rho0[0]))
    if o["motion"] != "heartbeat":
        return rho0, zero, z0
    h = float(heartbeat_profile(t, period=o["period"], systole=o["systole"]))
    dlam = o["lambda_epi"] - o["lambda_endo"]
    ell = (lam - o["lambda_endo"]) / dlam
    # radial contraction, stronger at the endocardium: rho = rho0 * m(lam)
    m = 1.0 - o["contraction"] * h * (1.0 - o["thickening"] * ell)
    m_l = o["contraction"] * h * o["thickening"] / dlam
    rho = np.stack([rho0[0] * m, rho0[1] * m, rho0[2] * m + rho0[0] * m_l,
                    rho0[3] * m + rho0[1] * m_l])
    # long-axis shortening towards the fixed epicardial apex
    s = 1.0 - o["shortening"] * h
    z_apex = -d * math.cosh(o["lambda_epi"])
    z = np.stack([z_apex + (z0[0] - z_apex) * s, z0[1] * s, z0[2] * s, z0[3] * s])
    # twist psi = tau h q(mu) p(lam): q = 1 - mu/mu_base, p = 1 + k (1 - ell)
    tau = math.radians(o["torsion"]) * h
    mub = math.radians(o["mu_base"])
    q, q_m = 1.0 - mu / mub, -1.0 / mub
    p, p_l = 1.0 + o["endo_twist"] * (1.0 - ell), -o["endo_twist"] / dlam
    psi = np.stack([tau * q * p, tau * q_m * p + 0 * lam, tau * q * p_l + 0 * mu,
                    tau * q_m * p_l + 0 * (mu + lam)])
    return rho, psi, z


def exact_map(theta, mu, lam, *, frame: int = 0, **options) -> np.ndarray:
    """The analytic map of one frame and its Hermite derivatives.

    Parameters
    ----------
    theta, mu, lam : (M,) float64
        Prolate-spheroidal parameters (radians).
    frame : int
    **options
        As for :func:`build`.

    Returns
    -------
    X : (M, 8, 3) float64
        ``X[:, D]`` is the derivative ``d1 + 2 d2 + 4 d3`` (EX order: value,
        d/dtheta, d/dmu, d2/dtheta dmu, d/dlam, d2/dtheta dlam, d2/dmu dlam,
        d3/dtheta dmu dlam), derived by the chain rule.
    """
    o = _options(options)
    theta, mu, lam = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64)
                                           for a in (theta, mu, lam)))
    t = _times(o)[frame]
    (r, r_m, r_l, r_ml), (s, s_m, s_l, s_ml), (z, z_m, z_l, z_ml) = _jets(mu, lam, t, o)
    E = np.exp(1j * (theta + s))
    g = np.empty((8,) + theta.shape, dtype=np.complex128)
    g[0] = r * E
    g[2] = (r_m + 1j * r * s_m) * E
    g[4] = (r_l + 1j * r * s_l) * E
    g[6] = (r_ml - r * s_m * s_l + 1j * (r_l * s_m + r * s_ml + r_m * s_l)) * E
    g[1::2] = 1j * g[0::2]                     # d/dtheta multiplies by i
    zz = np.zeros((8,) + theta.shape)
    zz[0], zz[2], zz[4], zz[6] = z, z_m, z_l, z_ml
    X = np.stack([g.real, g.imag, zz], axis=-1)     # (8, M, 3)
    X = np.moveaxis(X, 0, -2)
    if o["motion"] == "affine":
        X = linalg.matmul(X, affine_matrices(**options)[frame].T)
    return X


def _grid(o):
    n1, n2, n3 = o["elements"]
    th = 2 * np.pi * np.arange(n1) / n1
    mu = math.radians(o["mu_base"]) * np.arange(n2 + 1) / n2
    lam = o["lambda_endo"] + (o["lambda_epi"] - o["lambda_endo"]) * np.arange(n3 + 1) / n3
    return th, mu, lam


def _element_nodes(o):
    """Per element and local node the node grid index ``(a, b, c)``: (E, 8, 3)."""
    n1, n2, n3 = o["elements"]
    c, b, a = np.meshgrid(np.arange(n3), np.arange(n2), np.arange(n1), indexing="ij")
    a, b, c = a.reshape(-1), b.reshape(-1), c.reshape(-1)
    loc = np.array([(i, j, k) for k in range(2) for j in range(2) for i in range(2)])
    idx = np.stack([(a[:, None] + loc[None, :, 0]) % n1, b[:, None] + loc[None, :, 1],
                    c[:, None] + loc[None, :, 2]], axis=-1)
    return idx


def node_parameters(**options) -> np.ndarray:
    """``(theta, mu, lam)`` of every element's 8 local nodes: ``(E, 8, 3)``.

    Elements are numbered circumferential fastest, then longitudinal (apex
    first), then transmural; local nodes ``i + 2 j + 4 k`` (xi1 = theta,
    xi2 = mu, xi3 = lam).  Element ``e`` spans ``theta`` from node 0 to node 1
    (the last circumferential element ends at ``2 pi``, stored as 0).
    """
    o = _options(options)
    th, mu, lam = _grid(o)
    idx = _element_nodes(o)
    return np.stack([th[idx[..., 0]], mu[idx[..., 1]], lam[idx[..., 2]]], axis=-1)


def collapsed_elements(**options) -> np.ndarray:
    """Indices of the collapsed apex elements (their ``xi2 = 0`` face is a line)."""
    o = _options(options)
    n1, n2, n3 = o["elements"]
    e = np.arange(n1 * n2 * n3).reshape(n3, n2, n1)
    return e[:, 0, :].reshape(-1)


def exact_volume(*, frame: int = 0, **options) -> float:
    """Volume of the analytic map at ``frame`` (mm^3).

    Frame 0 (and every frame of ``motion="static"``) is the closed form of the
    truncated prolate-spheroidal shell,
    ``2 pi d^3 [(1 - cos mu_b)(C(l1) - C(l0)) + (2/3 - cos mu_b + cos^3 mu_b / 3)
    (cosh l1 - cosh l0)]`` with ``C(l) = cosh^3 l / 3 - cosh l``; affine frames
    multiply it by ``det A_t``.  Heartbeat frames integrate
    ``2 pi rho |rho_mu z_lam - rho_lam z_mu|`` (the twist does not change the
    volume) with a 48 x 48 Gauss-Legendre rule, converged to ~1e-14.
    """
    o = _options(options)
    d, l0, l1 = o["focus"], o["lambda_endo"], o["lambda_epi"]
    cb = math.cos(math.radians(o["mu_base"]))
    C3 = lambda x: math.cosh(x) ** 3 / 3 - math.cosh(x)  # noqa: E731
    v0 = 2 * math.pi * d ** 3 * ((1 - cb) * (C3(l1) - C3(l0))
                                 + (2 / 3 - cb + cb ** 3 / 3) * (math.cosh(l1) - math.cosh(l0)))
    if frame == 0 or o["motion"] == "static":
        return v0
    if o["motion"] == "affine":
        return v0 * abs(float(linalg.det3(affine_matrices(**options)[frame])))
    g, w = gauss_legendre(48)
    mub = math.radians(o["mu_base"])
    mu, lam = np.meshgrid(g * mub, l0 + g * (l1 - l0), indexing="ij")
    (r, r_m, r_l, _), _, (_, z_m, z_l, _) = _jets(mu, lam, _times(o)[frame], o)
    f = r * np.abs(r_m * z_l - r_l * z_m)
    return float(2 * np.pi * mub * (l1 - l0) * np.einsum("i,j,ij->", w, w, f))


def hermite_data(**options) -> dict:
    """The Hermite description that :func:`build` converts, e.g. for writing EX files.

    Node derivatives are taken with respect to arc-length-like node
    parameters: at frame 0 the first derivatives are unit vectors (``g_k =
    |dX0/dparam_k|`` divides them), and the element scale factor of
    derivative ``D`` is ``prod_{k in D} h_k g_k`` (``h_k``: the element's
    parameter extent), so node values x scale factors = element derivatives.
    At the apex, where ``dX0/dtheta = 0``, ``g_1`` is the first ring's
    ``d sinh(lam) dmu`` (any positive value keeps the map exact).

    Returns
    -------
    dict
        ``element_values`` (T, E, 8, 8, 3), ``scale_factors`` (E, 8, 8),
        ``scalars`` {name: (E, 8, 8)} (``transmural``, ``fiber_angle``, same
        scale factors), ``times`` (T,).
    """
    o = _options(options)
    n1, n2, n3 = o["elements"]
    T = int(o["n_frames"])
    th, mu, lam = _grid(o)
    TH, MU, LA = np.meshgrid(th, mu, lam, indexing="ij")          # node grid
    TH, MU, LA = TH.reshape(-1), MU.reshape(-1), LA.reshape(-1)
    idx = _element_nodes(o)
    flat = (idx[..., 0] * (n2 + 1) + idx[..., 1]) * (n3 + 1) + idx[..., 2]   # (E, 8)
    X0 = exact_map(TH, MU, LA, **{**options, "motion": "static"})
    g = np.linalg.norm(X0[:, [1, 2, 4], :], axis=-1)                       # (Nn, 3)
    apex = MU == 0.0
    g[apex, 0] = o["focus"] * np.sinh(LA[apex]) * mu[1]
    h = np.array([2 * np.pi / n1, mu[1] - mu[0], lam[1] - lam[0]])
    D = np.arange(8)
    bits = np.stack([(D >> k) & 1 for k in range(3)], axis=-1)              # (8, 3)
    node_div = np.prod(np.where(bits[None], g[:, None, :], 1.0), axis=-1)   # (Nn, 8)
    sf = np.prod(np.where(bits[None, None], (h * g[flat])[:, :, None, :], 1.0), axis=-1)
    vals = np.empty((T, len(TH), 8, 3))
    for t in range(T):
        Xt = X0 if (o["motion"] == "static" or t == 0) else exact_map(TH, MU, LA, frame=t,
                                                                      **options)
        vals[t] = Xt / node_div[..., None]
    # scalar fields, linear through the wall: value and d/dlam only
    ell = (LA - o["lambda_endo"]) / (o["lambda_epi"] - o["lambda_endo"])
    dl = 1.0 / (o["lambda_epi"] - o["lambda_endo"])
    a0, a1 = o["fiber_endo"], o["fiber_epi"]
    scal = {}
    for name, v0, dv in (("transmural", ell, dl), ("fiber_angle", a0 + (a1 - a0) * ell,
                                                   (a1 - a0) * dl)):
        nv = np.zeros((len(TH), 8))
        nv[:, 0], nv[:, 4] = v0, dv / g[:, 2]
        scal[name] = nv[flat]
    return {"element_values": vals[:, flat], "scale_factors": sf, "scalars": scal,
            "times": _times(o)}


def build(**options):
    """Build the beating-heart demo.

    Parameters
    ----------
    elements : (3,) int
        Elements circumferentially, longitudinally, transmurally; (9, 6, 3)
        gives the paper's 162.
    n_frames : int
        Frames over one ``period`` (200).
    motion : {"heartbeat", "affine", "static"}
        ``affine`` applies ``A_t = I + s (affine - I)`` (test motion with exact
        strain :func:`affine_strain`).
    focus, lambda_endo, lambda_epi, mu_base, contraction, thickening,
    shortening, torsion, endo_twist, systole, fiber_endo, fiber_epi, period
        Geometry and motion parameters; see :data:`DEFAULTS`.

    Returns
    -------
    Model
        ``E`` tricubic Bézier patches (from :func:`igavox.builder.from_hermite`
        applied to :func:`hermite_data`), fields ``strain`` (tensor, Gauss
        points 3x3x3, units "1"), ``transmural`` (scalar, "1") and
        ``fiber_angle`` (scalar, "deg").
    """
    o = _options(options)
    T = int(o["n_frames"])
    hd = hermite_data(**options)
    sf = hd["scale_factors"]
    gp, _ = gauss_legendre(3)
    model = from_hermite(element_values=hd["element_values"], scale_factors=sf,
                         times=hd["times"], source="demo:heart",
                         metadata={"demo": "heart", "options": o, "length_unit": "mm",
                                   "time_unit": "s",
                                   "collapsed_elements": collapsed_elements(**options)
                                   .tolist()})
    E = model.n_patches
    strain = _strain(np.asarray(model.frames).reshape(T, E, 64, 3), gp)
    fields = [Field(name="strain", kind="tensor", location="gauss_points", values=strain,
                    units="1", gauss_points=(gp, gp, gp))]
    for name, units in (("transmural", "1"), ("fiber_angle", "deg")):
        bez = hermite_to_bezier(hd["scalars"][name][..., None], sf).reshape(1, E * 64, 1)
        fields.append(Field(name=name, kind="scalar", location="control_points",
                            values=np.broadcast_to(bez, (T, E * 64, 1)), units=units))
    return model.with_fields(fields)


def _strain(ctrl: np.ndarray, gp: np.ndarray) -> np.ndarray:
    """Green-Lagrange strain of Bézier frames at tensor Gauss points.

    Parameters
    ----------
    ctrl : (T, E, 64, 3) float64
        Tricubic Bézier control points (C order of the 4x4x4 grid).
    gp : (G1,) float64
        Element-local Gauss positions per direction.

    Returns
    -------
    strain : (T, E, G1^3, 6) float64
        ``E = (F^T F - I) / 2``, ``F = J_t J_0^{-1}``, Voigt xx,yy,zz,yz,xz,xy.
    """
    T, E = ctrl.shape[:2]
    B = bernstein(3, gp, derivatives=1)                         # (2, G1, 4)
    G = len(gp) ** 3
    X = np.asarray(ctrl, np.float64).reshape(T, E, 4, 4, 4, 3)
    # d x_c / d xi_d by sum factorization, one direction at a time, in fixed-order
    # sums (a BLAS product's order changes with its thread count)
    J = np.stack([linalg.tensor_apply([B[1 if d == k else 0] for k in range(3)], X,
                                      (2, 3, 4)).reshape(T, E, G, 3)
                  for d in range(3)])                            # (d, T, E, G, c)
    # the entries J[c, d] as contiguous (T, E, G) arrays: the 3x3 products below are
    # elementwise over all Gauss points at once
    J = np.ascontiguousarray(J.transpose(4, 0, 1, 2, 3))        # (c, d, T, E, G)
    J0 = J[:, :, 0].transpose(2, 3, 0, 1)                        # (E, G, c, d)
    det0 = linalg.det3(J0)
    if not np.all(det0 > 0):
        e = int(np.argmin(det0.min(axis=1)))
        raise ModelError(f"demo:heart: element {e}: reference Jacobian is singular or "
                         f"inverted at a Gauss point (det {det0.min():.3g})")
    Ji = linalg.inv3(J0).transpose(2, 3, 0, 1)                 # (d, k, E, G)
    F = [[J[c, 0] * Ji[0, k] + J[c, 1] * Ji[1, k] + J[c, 2] * Ji[2, k] for k in range(3)]
         for c in range(3)]
    out = np.empty((T, E, G, 6))
    for v, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))):
        C = F[0][a] * F[0][b] + F[1][a] * F[1][b] + F[2][a] * F[2][b]
        out[..., v] = 0.5 * (C - 1.0) if a == b else 0.5 * C
    return out
