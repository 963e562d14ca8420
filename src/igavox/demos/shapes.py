"""Small single-patch demo shapes with exact volumes.

Every builder returns an :class:`igavox.Model` with one patch, ``n_frames``
frames of an affine motion (frame 0 is the reference; see :func:`motion`) and
two control-point fields that the spline basis reproduces exactly:

* ``position`` (vector, ``m``): the control points themselves, so the field
  equals the geometric point everywhere (affine functions of the control
  points are reproduced by B-splines and NURBS alike);
* ``height`` (scalar, ``m``): the reference ``z`` coordinate of each control
  point, so the field equals the reference height of the material point.

``refine`` splits every knot span into that many equal parts (knot insertion,
:mod:`igavox.spline.refine`); it changes the control net, never the map, so
the exact volumes do not depend on it.  Exact volumes per frame come from
:func:`exact_volume` (or the per-shape functions), for the same options.
"""

from __future__ import annotations

import math

import numpy as np

from .. import linalg
from ..errors import ModelError
from ..model import Field, Model, Patch
from ..spline.basis import basis_functions, gauss_legendre
from ..spline.refine import refine_patch

__all__ = ["cube", "cylinder_shell", "torus_section", "twisted_bar", "motion",
           "exact_volume", "cube_volume", "cylinder_shell_volume",
           "torus_section_volume", "twisted_bar_volume", "circle_arcs",
           "twist_functions"]


# --------------------------------------------------------------------- helpers
def _positive(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise ModelError(f"demo option {name}={value!r}: expected a positive number")
    return v


def _frames_count(n_frames) -> int:
    if int(n_frames) != n_frames or n_frames < 1:
        raise ModelError(f"demo option n_frames={n_frames!r}: expected an integer >= 1")
    return int(n_frames)


def motion(n_frames: int = 8, *, amplitude: float = 1.0):
    """The affine motion ``x_t = A_t X + b_t`` shared by the shapes.

    ``s = t / (T - 1)`` runs from 0 to 1; ``A_t = R_z(30 deg * a s) (I + a s M)``
    with ``M`` upper triangular (stretch, shear, squeeze), so
    ``det A_t = (1 + 0.3 a s)(1 - 0.2 a s)``.

    Parameters
    ----------
    n_frames : int
    amplitude : float
        ``a``; 0 gives a static model.

    Returns
    -------
    A : (T, 3, 3) float64
    b : (T, 3) float64
    """
    T = _frames_count(n_frames)
    s = np.arange(T) / max(T - 1, 1) * float(amplitude)
    M = np.array([[0.3, 0.2, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, -0.2]])
    ang = np.deg2rad(30.0) * s
    c, sn = np.cos(ang), np.sin(ang)
    R = np.zeros((T, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -sn, sn, c, 1.0
    A = linalg.matmul(R, np.eye(3)[None] + s[:, None, None] * M[None])
    b = s[:, None] * np.array([0.5, 0.25, 0.1])[None]
    return A, b


def _det_motion(n_frames: int, amplitude: float) -> np.ndarray:
    A, _ = motion(n_frames, amplitude=amplitude)
    return np.abs(linalg.det3(A))


def circle_arcs(angle_deg: float):
    """Control net of a unit circular arc from angle 0 as quadratic NURBS.

    The arc is split into ``k = ceil(angle / 90)`` equal rational quadratic
    pieces joined by double knots (the classical exact circle).

    Parameters
    ----------
    angle_deg : float
        In (0, 360].

    Returns
    -------
    knots : (2k + 4,) float64
    points : (2k + 1, 2) float64
        Euclidean control points (middle points lie at ``1 / cos(delta / 2)``).
    weights : (2k + 1,) float64
    """
    a = float(angle_deg)
    if not 0 < a <= 360:
        raise ModelError(f"demo option angle={angle_deg!r}: expected a value in (0, 360]")
    k = max(1, math.ceil(a / 90.0 - 1e-9))
    delta = math.radians(a) / k
    j = np.arange(2 * k + 1)
    theta = np.mod(j * delta / 2, 2 * np.pi)   # a full circle closes exactly
    rad = np.where(j % 2 == 1, 1.0 / math.cos(delta / 2), 1.0)
    w = np.where(j % 2 == 1, math.cos(delta / 2), 1.0)
    pts = np.stack([rad * np.cos(theta), rad * np.sin(theta)], axis=-1)
    inner = np.repeat(np.arange(1, k) / k, 2)
    knots = np.r_[np.zeros(3), inner, np.ones(3)]
    return knots, pts, w


def _line3(a: float, b: float) -> np.ndarray:
    """Quadratic Bézier coefficients of the linear map 0 -> a, 1 -> b."""
    return np.array([a, 0.5 * (a + b), b])


def _build(name: str, patch: Patch, points: np.ndarray, *, n_frames: int,
           refine, amplitude: float, options: dict) -> Model:
    T = _frames_count(n_frames)
    ref = np.asarray(refine, dtype=np.int64)
    if ref.shape not in ((), (3,)) or np.any(ref < 1):
        raise ModelError(f"demo option refine={refine!r}: expected an integer >= 1 "
                         "or three of them")
    patch, pts = refine_patch(patch, points, subdivide=ref)
    X = pts.reshape(-1, 3)
    A, b = motion(T, amplitude=amplitude)
    frames = np.einsum("tij,nj->tni", A, X) + b[:, None, :]
    height = np.repeat(X[None, :, 2:3], T, axis=0)
    fields = [Field(name="position", kind="vector", location="control_points",
                    values=frames, units="m"),
              Field(name="height", kind="scalar", location="control_points",
                    values=height, units="m")]
    return Model(patches=[patch], control_points=frames,
                 times=np.linspace(0.0, 1.0, T) if T > 1 else np.zeros(1),
                 fields=fields, source=f"demo:{name}",
                 metadata={"demo": name, "options": dict(options), "length_unit": "m",
                           "time_unit": "s"})


# ---------------------------------------------------------------------- shapes
def cube(*, n_frames: int = 8, refine=1, amplitude: float = 1.0) -> Model:
    """Unit cube ``[0, 1]^3``, trilinear, under the affine :func:`motion`.

    Parameters
    ----------
    n_frames : int
    refine : int or (3,) int
        Subdivisions of each knot span per direction.
    amplitude : float
        Motion amplitude (0: static).

    Returns
    -------
    Model
        One patch of degrees (1, 1, 1); exact volume :func:`cube_volume`.
    """
    k = np.array([0.0, 0.0, 1.0, 1.0])
    g = np.stack(np.meshgrid([0.0, 1.0], [0.0, 1.0], [0.0, 1.0], indexing="ij"), -1)
    patch = Patch(degrees=(1, 1, 1), knots=(k, k, k), name="cube")
    return _build("cube", patch, g, n_frames=n_frames, refine=refine,
                  amplitude=amplitude, options=dict(n_frames=n_frames, refine=refine,
                                                    amplitude=amplitude))


def cube_volume(*, n_frames: int = 8, amplitude: float = 1.0, **_ignored) -> np.ndarray:
    """Exact volume per frame of :func:`cube`: ``|det A_t|``, shape ``(T,)``."""
    return _det_motion(n_frames, amplitude)


def cylinder_shell(*, inner_radius: float = 0.5, outer_radius: float = 1.0,
                   height: float = 1.0, angle: float = 90.0, n_frames: int = 8,
                   refine=1, amplitude: float = 1.0) -> Model:
    """Thick cylindrical shell with exact circles, quadratic NURBS.

    ``u`` runs radially from ``inner_radius`` to ``outer_radius``, ``v``
    around the axis from angle 0 to ``angle`` degrees (exact rational arcs,
    ``ceil(angle/90)`` pieces), ``w`` along ``z`` from 0 to ``height``.

    Parameters
    ----------
    inner_radius, outer_radius, height : float
    angle : float
        Sweep in degrees, (0, 360].
    n_frames, refine, amplitude
        As in :func:`cube`.

    Returns
    -------
    Model
        One rational patch of degrees (2, 2, 2).
    """
    r = _positive("inner_radius", inner_radius)
    R = _positive("outer_radius", outer_radius)
    h = _positive("height", height)
    if r >= R:
        raise ModelError(f"cylinder_shell: inner_radius {r:g} must be below outer_radius {R:g}")
    kv, C, wv = circle_arcs(angle)
    k2 = np.r_[np.zeros(3), np.ones(3)]
    rho, z = _line3(r, R), _line3(0.0, h)
    P = np.empty((3, len(wv), 3, 3))
    P[..., 0] = rho[:, None, None] * C[None, :, 0, None]
    P[..., 1] = rho[:, None, None] * C[None, :, 1, None]
    P[..., 2] = z[None, None, :]
    W = np.broadcast_to(wv[None, :, None], P.shape[:3]).copy()
    patch = Patch(degrees=(2, 2, 2), knots=(k2, kv, k2), weights=W, name="cylinder_shell")
    opts = dict(inner_radius=r, outer_radius=R, height=h, angle=angle, n_frames=n_frames,
                refine=refine, amplitude=amplitude)
    return _build("cylinder_shell", patch, P, n_frames=n_frames, refine=refine,
                  amplitude=amplitude, options=opts)


def cylinder_shell_volume(*, inner_radius: float = 0.5, outer_radius: float = 1.0,
                          height: float = 1.0, angle: float = 90.0, n_frames: int = 8,
                          amplitude: float = 1.0, **_ignored) -> np.ndarray:
    """Exact volume per frame: ``pi (R^2 - r^2) h angle/360 |det A_t|``, ``(T,)``."""
    v0 = math.pi * (outer_radius ** 2 - inner_radius ** 2) * height * angle / 360.0
    return v0 * _det_motion(n_frames, amplitude)


def torus_section(*, major_radius: float = 2.0, minor_radius: float = 0.5,
                  inner_radius: float = 0.0, angle: float = 90.0, n_frames: int = 8,
                  refine=1, amplitude: float = 1.0) -> Model:
    """Section of a solid (or hollow) torus, rational in ``v`` and ``w``.

    The tube cross-section is a full disk of radius ``minor_radius`` (an
    annulus when ``inner_radius > 0``): ``u`` radial from the tube centre line
    (the ``u = 0`` face collapses onto that circle for a solid torus), ``v``
    around the tube (four exact 90-degree arcs), ``w`` around the ``z`` axis
    from angle 0 to ``angle`` degrees.

    Parameters
    ----------
    major_radius : float
        Radius of the tube's centre circle (in the ``z = 0`` plane).
    minor_radius : float
        Tube radius.
    inner_radius : float
        Radius of the tube's hole, ``0 <= inner_radius < minor_radius``.
    angle : float
        Sweep about ``z`` in degrees, (0, 360].
    n_frames, refine, amplitude
        As in :func:`cube`.

    Returns
    -------
    Model
        One rational patch of degrees (2, 2, 2).
    """
    Rc = _positive("major_radius", major_radius)
    a = _positive("minor_radius", minor_radius)
    a0 = float(inner_radius)
    if not 0 <= a0 < a or a >= Rc:
        raise ModelError("torus_section: need 0 <= inner_radius < minor_radius < "
                         f"major_radius, got {a0:g}, {a:g}, {Rc:g}")
    kv, C, wv = circle_arcs(360.0)           # the tube's cross-section circle
    kw, D, ww = circle_arcs(angle)           # the sweep about z
    k2 = np.r_[np.zeros(3), np.ones(3)]
    ai = _line3(a0, a)
    rho = Rc + ai[:, None] * C[None, :, 0]       # (3, nv) distance from the z axis
    zeta = -ai[:, None] * C[None, :, 1]          # minus: right-handed (u, v, w)
    P = np.empty((3, len(wv), len(ww), 3))
    P[..., 0] = rho[:, :, None] * D[None, None, :, 0]
    P[..., 1] = rho[:, :, None] * D[None, None, :, 1]
    P[..., 2] = zeta[:, :, None]
    W = np.broadcast_to(wv[None, :, None] * ww[None, None, :], P.shape[:3]).copy()
    patch = Patch(degrees=(2, 2, 2), knots=(k2, kv, kw), weights=W, name="torus_section")
    opts = dict(major_radius=Rc, minor_radius=a, inner_radius=a0, angle=angle,
                n_frames=n_frames, refine=refine, amplitude=amplitude)
    return _build("torus_section", patch, P, n_frames=n_frames, refine=refine,
                  amplitude=amplitude, options=opts)


def torus_section_volume(*, major_radius: float = 2.0, minor_radius: float = 0.5,
                         inner_radius: float = 0.0, angle: float = 90.0,
                         n_frames: int = 8, amplitude: float = 1.0,
                         **_ignored) -> np.ndarray:
    """Exact volume per frame by Pappus: ``pi (a^2 - a0^2) R angle |det A_t|``."""
    v0 = (math.pi * (minor_radius ** 2 - inner_radius ** 2) * major_radius
          * math.radians(angle))
    return v0 * _det_motion(n_frames, amplitude)


def twist_functions(*, twist: float = 90.0, segments: int = 4):
    """Cubic B-spline stand-ins ``c(w), s(w)`` for ``cos, sin`` of the twist angle.

    Schoenberg's variation-diminishing approximation: the coefficients are
    ``cos`` and ``sin`` of ``twist * xi_k`` at the Greville abscissae
    ``xi_k`` of a clamped uniform cubic knot vector with ``segments`` spans.

    Returns
    -------
    knots : (segments + 7,) float64
    greville : (segments + 3,) float64
    cs : (segments + 3, 2) float64
        Coefficients of ``c`` and ``s``.
    """
    n = int(segments)
    if n != segments or n < 1:
        raise ModelError(f"twisted_bar: segments={segments!r}: expected an integer >= 1")
    knots = np.r_[np.zeros(4), np.arange(1, n) / n, np.ones(4)]
    grev = (knots[1:-3] + knots[2:-2] + knots[3:-1]) / 3.0
    th = math.radians(float(twist)) * grev
    return knots, grev, np.stack([np.cos(th), np.sin(th)], axis=-1)


def twisted_bar(*, width: float = 1.0, length: float = 4.0, twist: float = 90.0,
                segments: int = 4, n_frames: int = 8, refine=1,
                amplitude: float = 1.0) -> Model:
    """Square bar along ``z`` twisted about its axis, cubic B-spline.

    The map is ``x = X c(w) - Y s(w)``, ``y = X s(w) + Y c(w)``, ``z = L w``
    with ``X, Y`` in ``[-width/2, width/2]`` and ``c, s`` the cubic splines of
    :func:`twist_functions` (polynomial stand-ins for ``cos, sin``).  Its
    Jacobian determinant is ``width^2 L (c^2 + s^2)``, so the exact volume is
    ``width^2 L int_0^1 (c^2 + s^2) dw`` (:func:`twisted_bar_volume`), not
    quite ``width^2 L`` since ``c^2 + s^2 != 1``.

    Parameters
    ----------
    width, length : float
    twist : float
        Total twist from ``z = 0`` to ``z = length``, degrees.
    segments : int
        Cubic spans along the bar before ``refine``.
    n_frames, refine, amplitude
        As in :func:`cube`.

    Returns
    -------
    Model
        One polynomial patch of degrees (3, 3, 3).
    """
    b = _positive("width", width)
    L = _positive("length", length)
    kw, grev, cs = twist_functions(twist=twist, segments=segments)
    k3 = np.r_[np.zeros(4), np.ones(4)]
    xi = b * (np.arange(4) / 3.0 - 0.5)
    X, Y = xi[:, None, None], xi[None, :, None]
    c, s = cs[None, None, :, 0], cs[None, None, :, 1]
    P = np.empty((4, 4, len(grev), 3))
    P[..., 0] = X * c - Y * s
    P[..., 1] = X * s + Y * c
    P[..., 2] = np.broadcast_to(L * grev[None, None, :], P.shape[:3])
    patch = Patch(degrees=(3, 3, 3), knots=(k3, k3, kw), name="twisted_bar")
    opts = dict(width=b, length=L, twist=twist, segments=segments, n_frames=n_frames,
                refine=refine, amplitude=amplitude)
    return _build("twisted_bar", patch, P, n_frames=n_frames, refine=refine,
                  amplitude=amplitude, options=opts)


def twisted_bar_volume(*, width: float = 1.0, length: float = 4.0, twist: float = 90.0,
                       segments: int = 4, n_frames: int = 8, amplitude: float = 1.0,
                       **_ignored) -> np.ndarray:
    """Exact volume per frame of :func:`twisted_bar`, ``(T,)``.

    ``width^2 L int_0^1 (c^2 + s^2) dw |det A_t|``; the integrand is a
    piecewise polynomial of degree 6, integrated exactly by a 4-point
    Gauss-Legendre rule on each cubic span.
    """
    kw, _, cs = twist_functions(twist=twist, segments=segments)
    g, gw = gauss_legendre(4)
    brk = np.unique(kw)
    u = (brk[:-1, None] + np.diff(brk)[:, None] * g[None]).reshape(-1)
    wq = (np.diff(brk)[:, None] * gw[None]).reshape(-1)
    spans, N = basis_functions(kw, 3, u)
    idx = spans[:, None] - 3 + np.arange(4)
    vals = np.einsum("ma,mac->mc", N[0], cs[idx])
    integral = float(np.sum(wq * np.sum(vals ** 2, axis=1)))
    return width ** 2 * length * integral * _det_motion(n_frames, amplitude)


_VOLUMES = {"cube": cube_volume, "cylinder_shell": cylinder_shell_volume,
            "torus_section": torus_section_volume, "twisted_bar": twisted_bar_volume}


def exact_volume(name: str, **options) -> np.ndarray:
    """Exact volume per frame of shape ``name`` built with ``options``: ``(T,)``."""
    if name not in _VOLUMES:
        raise ModelError(f"unknown shape {name!r}; choose one of {', '.join(_VOLUMES)}")
    return _VOLUMES[name](**options)
