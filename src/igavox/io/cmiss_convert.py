"""Element-to-Bézier conversion kernels for the CMISS EX reader (no Zinc needed).

Everything here works on arrays of lattice samples, so it does not depend on
how the samples were obtained (Zinc evaluation in :mod:`igavox.io.cmiss`).

* :func:`interpolate` — interpolation of samples on a tensor lattice by a
  (multi-span, C0) Bézier volume; the Bernstein collocation ("Vandermonde")
  matrix is inverted per direction.  Elements whose basis is polynomial of
  degree at most ``p`` per direction are reproduced exactly (to rounding)
  from ``(p + 1)^3`` samples.
* :func:`collapse_xi` — maps the unit cube onto wedge and tetrahedron
  element coordinates (Duffy collapse), so simplex elements become
  hexahedral Bézier volumes with a collapsed face or edge; a simplex
  polynomial of total degree ``d`` becomes degree ``d`` per direction.
* :func:`to_cartesian` — the CMISS curvilinear coordinate systems.
* :func:`fit_curvilinear` — Bézier approximation of degree >= 3 of a
  polynomial curvilinear map composed with :func:`to_cartesian`, raising the
  degree or splitting elements until the deviation measured on a dense
  lattice meets a tolerance relative to the element size.

Sample nodes are the Chebyshev–Lobatto points of each span: they include the
span ends and are symmetric, so two elements sharing a face (in either
orientation) interpolate the same face samples and stay watertight.
"""

from __future__ import annotations

from dataclasses import dataclass
import re
from functools import lru_cache

import numpy as np

from .. import linalg
from ..spline.basis import basis_functions, bernstein

__all__ = ["NATIVE_DEGREE", "COORDINATE_SYSTEMS", "SHAPES", "lobatto_nodes", "span_knots",
           "sample_params", "collocation", "bernstein_matrix", "interpolate", "evaluate_grid",
           "resample", "dense_params", "collapse_xi", "to_cartesian", "element_size",
           "collapsed_edges", "natural_key", "series_times", "field_specs", "Approximation",
           "fit_curvilinear"]

#: Degree per direction of the lattice the EX element bases are sampled on:
#: every Zinc basis (cubic Hermite, Hermite serendipity, Lagrange up to cubic,
#: simplex up to quadratic after collapse) is polynomial of degree <= 3.
NATIVE_DEGREE = 3

#: Coordinate systems :func:`to_cartesian` knows (CMISS / Zinc names).
COORDINATE_SYSTEMS = ("rectangular cartesian", "cylindrical polar", "spherical polar",
                      "prolate spheroidal", "oblate spheroidal")

#: Element shapes (Zinc names) :func:`collapse_xi` maps onto the unit cube.
SHAPES = ("cube", "wedge12", "wedge13", "wedge23", "tetrahedron")


def lobatto_nodes(p: int) -> np.ndarray:
    """Chebyshev–Lobatto nodes of degree ``p`` on [0, 1], exactly symmetric.

    Returns
    -------
    t : (p + 1,) float64
        ``t[0] = 0``, ``t[p] = 1`` and ``t[p - k] = 1 - t[k]``.
    """
    t = 0.5 * (1.0 - np.cos(np.pi * np.arange(p + 1) / p))
    half = (p + 1) // 2
    t[p + 1 - half:] = 1.0 - t[:half][::-1]
    t[0], t[p] = 0.0, 1.0
    if p % 2 == 0:
        t[p // 2] = 0.5
    return t


def span_knots(p: int, s: int) -> np.ndarray:
    """Open knot vector of ``s`` uniform C0 Bézier spans of degree ``p`` on [0, 1]."""
    inner = np.repeat(np.arange(1, s) / s, p)
    return np.r_[np.zeros(p + 1), inner, np.ones(p + 1)]


def sample_params(p: int, s: int) -> np.ndarray:
    """The ``s * p + 1`` interpolation parameters: Lobatto nodes of each span.

    Span ends are shared (computed once), so adjacent spans use identical
    boundary samples.
    """
    t = lobatto_nodes(p)
    out = [0.0]
    for k in range(s):
        a, b = k / s, (k + 1) / s
        out.extend(a * (1.0 - t[1:]) + b * t[1:])
    out[-1] = 1.0
    return np.asarray(out)


@lru_cache(maxsize=256)
def _collocation(p: int, s: int, params: tuple) -> np.ndarray:
    u = np.asarray(params, dtype=np.float64)
    if s == 1:
        return bernstein(p, u)[0]
    knots = span_knots(p, s)
    spans, ders = basis_functions(knots, p, u)
    A = np.zeros((u.size, s * p + 1))
    for a in range(p + 1):
        A[np.arange(u.size), spans - p + a] = ders[0, :, a]
    return A


def collocation(p: int, s: int, params) -> np.ndarray:
    """Basis matrix ``(M, s p + 1)`` of the ``s``-span degree-``p`` basis at ``params``."""
    a = _collocation(p, s, tuple(np.asarray(params, dtype=np.float64).tolist()))
    return a


@lru_cache(maxsize=64)
def _interpolation_inverse(p: int, s: int) -> np.ndarray:
    return linalg.inv(collocation(p, s, sample_params(p, s)))


def _tensor_apply(mats, x: np.ndarray) -> np.ndarray:
    """Apply one matrix per lattice axis (-4, -3, -2) of ``(..., n, n, n, C)`` values."""
    return linalg.tensor_apply(mats, x, (-4, -3, -2))


def interpolate(samples: np.ndarray, p: int, s: int = 1) -> np.ndarray:
    """Control values of the Bézier volume interpolating lattice samples.

    Parameters
    ----------
    samples : (..., n, n, n, C) float64
        Values at ``sample_params(p, s)`` in each direction, ``n = s p + 1``
        (axis -4 is u, -3 v, -2 w).
    p, s : int
        Degree and number of spans per direction.

    Returns
    -------
    control : (..., n, n, n, C) float64
        Control values of the patch with knots :func:`span_knots` ``(p, s)``
        in every direction.  The per-element mean is subtracted before the
        solve (and added back) so rounding scales with the element size, not
        with the distance from the origin.
    """
    x = np.asarray(samples, dtype=np.float64)
    Ai = _interpolation_inverse(p, s)
    c = x.mean(axis=(-4, -3, -2), keepdims=True)
    return _tensor_apply((Ai, Ai, Ai), x - c) + c


def evaluate_grid(control: np.ndarray, p: int, s: int, params) -> np.ndarray:
    """Evaluate ``s``-span degree-``p`` volumes on a tensor lattice.

    Parameters
    ----------
    control : (..., n, n, n, C) float64
    p, s : int
    params : (m,) float64, or three such arrays (u, v, w)

    Returns
    -------
    values : (..., mu, mv, mw, C) float64
    """
    if isinstance(params, (tuple, list)) and len(params) == 3 and np.ndim(params[0]) == 1:
        pu, pv, pw = params
    else:
        pu = pv = pw = np.asarray(params, dtype=np.float64)
    return _tensor_apply([collocation(p, s, q) for q in (pu, pv, pw)], control)


def bernstein_matrix(t, p: int = NATIVE_DEGREE) -> np.ndarray:
    """Bernstein basis of degree ``p`` at ``t``: ``(M, p + 1)``."""
    return bernstein(p, np.asarray(t, dtype=np.float64))[0]


def resample(native: np.ndarray, p: int, s: int = 1) -> np.ndarray:
    """Exact re-representation of native cubic Bézier volumes at degree ``p >= 3``, ``s`` spans."""
    if (p, s) == (NATIVE_DEGREE, 1):
        return np.array(native, dtype=np.float64)
    return interpolate(evaluate_grid(native, NATIVE_DEGREE, 1, sample_params(p, s)), p, s)


def collapse_xi(shape: str, uvw: np.ndarray) -> np.ndarray:
    """Element coordinates of a (possibly simplex) element at unit-cube parameters.

    Parameters
    ----------
    shape : {"cube", "wedge12", "wedge13", "wedge23", "tetrahedron"}
        ``wedgeAB``: xi_A and xi_B form a triangle (``xi_A + xi_B <= 1``).
    uvw : (M, 3) float64 in [0, 1]^3

    Returns
    -------
    xi : (M, 3) float64
        For a triangle in directions (a, b): ``xi_a = u_a (1 - u_b)``,
        ``xi_b = u_b``; for the tetrahedron ``xi1 = u (1 - v)(1 - w)``,
        ``xi2 = v (1 - w)``, ``xi3 = w``.  The Jacobian determinant of the
        map is >= 0, so orientation and volume are preserved.
    """
    uvw = np.atleast_2d(np.asarray(uvw, dtype=np.float64))
    xi = uvw.copy()
    if shape == "cube":
        return xi
    if shape == "tetrahedron":
        u, v, w = uvw.T
        return np.stack([u * (1 - v) * (1 - w), v * (1 - w), w], axis=1)
    if shape not in SHAPES:
        raise ValueError(f"unknown element shape {shape!r}")
    a, b = int(shape[-2]) - 1, int(shape[-1]) - 1
    xi[:, a] = uvw[:, a] * (1.0 - uvw[:, b])
    return xi


def to_cartesian(system: str, q: np.ndarray, focus: float = 1.0) -> np.ndarray:
    """Convert CMISS curvilinear coordinates ``(..., 3)`` to rectangular Cartesian.

    Conventions (Zinc / CMISS): cylindrical polar ``(r, theta, z)``;
    spherical polar ``(r, theta, phi)`` with ``phi`` the elevation; prolate
    spheroidal ``(lambda, mu, theta)``: ``x = f cosh(l) cos(mu)``,
    ``y = f sinh(l) sin(mu) cos(theta)``, ``z = f sinh(l) sin(mu) sin(theta)``;
    oblate spheroidal ``x = f cosh(l) cos(mu) sin(theta)``,
    ``y = f sinh(l) sin(mu)``, ``z = f cosh(l) cos(mu) cos(theta)`` (cmgui's
    ``oblate_spheroidal_to_cartesian``; Zinc itself cannot convert oblate).
    """
    q = np.asarray(q, dtype=np.float64)
    a, b, c = q[..., 0], q[..., 1], q[..., 2]
    if system == "rectangular cartesian":
        return q.copy()
    if system == "cylindrical polar":
        return np.stack([a * np.cos(b), a * np.sin(b), c], axis=-1)
    if system == "spherical polar":
        return np.stack([a * np.cos(b) * np.cos(c), a * np.sin(b) * np.cos(c),
                         a * np.sin(c)], axis=-1)
    if system == "prolate spheroidal":
        sh = focus * np.sinh(a) * np.sin(b)
        return np.stack([focus * np.cosh(a) * np.cos(b), sh * np.cos(c), sh * np.sin(c)],
                        axis=-1)
    if system == "oblate spheroidal":
        ch = focus * np.cosh(a) * np.cos(b)
        return np.stack([ch * np.sin(c), focus * np.sinh(a) * np.sin(b), ch * np.cos(c)],
                        axis=-1)
    raise ValueError(f"unknown coordinate system {system!r}; known: {COORDINATE_SYSTEMS}")


def element_size(points: np.ndarray) -> np.ndarray:
    """Diagonal of the axis-aligned bounding box of ``(..., n, n, n, 3)`` samples: ``(...)``."""
    pts = np.asarray(points).reshape(*points.shape[:-4], -1, points.shape[-1])
    return np.linalg.norm(pts.max(axis=-2) - pts.min(axis=-2), axis=-1)


def collapsed_edges(control: np.ndarray, size: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Which Bézier volumes have an edge collapsed to a point.

    Parameters
    ----------
    control : (E, n, n, n, 3) float64
    size : (E,) float64
        Element sizes (:func:`element_size`).

    Returns
    -------
    collapsed : (E,) bool
        True where one of the 12 edge control polygons lies within
        ``rtol * size`` of its first point.
    """
    c = np.asarray(control)
    edges = []
    for i in (0, -1):
        for j in (0, -1):
            edges += [c[:, :, i, j], c[:, i, :, j], c[:, i, j, :]]
    out = np.zeros(c.shape[0], dtype=bool)
    for e in edges:
        spread = np.linalg.norm(e - e[:, :1], axis=-1).max(axis=1)
        out |= spread <= rtol * size
    return out


def natural_key(s: str):
    """Sort key putting ``a_2`` before ``a_10``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def series_times(names, times=None) -> tuple[list[int], list[float]]:
    """Order and times of the frames of a file series.

    Parameters
    ----------
    names : list of str
        File names, one per frame.
    times : sequence of float, optional
        Given times (the files keep their order).

    Returns
    -------
    order : list of int
        Indices into ``names`` in frame order.
    times : list of float
        When not given: the one number that varies between the names
        (``SCD0000101_13.model.exnode`` -> 13), frames sorted by it; else
        ``0, 1, ...`` in the given order.
    """
    if times is not None:
        t = [float(x) for x in np.asarray(times, dtype=np.float64).reshape(-1)]
        if len(t) != len(names):
            raise ValueError(f"{len(t)} times for {len(names)} node files")
        return list(range(len(names))), t
    groups = [re.findall(r"\d+(?:\.\d+)?", n) for n in names]
    if len({len(g) for g in groups}) == 1 and groups[0]:
        varying = [i for i in range(len(groups[0])) if len({g[i] for g in groups}) > 1]
        if len(varying) == 1:
            t = [float(g[varying[0]]) for g in groups]
            if len(set(t)) == len(t):
                order = [int(i) for i in np.argsort(t, kind="stable")]
                return order, [t[i] for i in order]
    return list(range(len(names))), [float(i) for i in range(len(names))]


def field_specs(name: str, values: np.ndarray, component_names, *, whole: bool = True,
                cartesian: bool = True) -> dict:
    """Model field specs for ``values`` ``(T, N, C)`` of a converted EX field.

    A whole field of one component: a scalar ``name``; of three rectangular
    Cartesian components: a vector ``name``; otherwise (part of a field,
    fibre angles, other counts) one scalar ``name.component`` per component.
    """
    C = values.shape[-1]
    if C == 1 and whole:
        return {name: {"values": values, "kind": "scalar"}}
    if C == 3 and whole and cartesian:
        return {name: {"values": values, "kind": "vector"}}
    return {f"{name}.{cn}": {"values": values[..., c:c + 1], "kind": "scalar"}
            for c, cn in enumerate(component_names)}


@dataclass(frozen=True)
class Approximation:
    """Result of :func:`fit_curvilinear`.

    Attributes
    ----------
    degree, splits : int
        Degree and spans per direction of every element's patch.
    control : (T, E, n, n, n, 3) float64
        Cartesian control points, ``n = splits * degree + 1``.
    max_deviation : float
        Largest distance between the Bézier volume and the exact map over the
        dense lattice, all elements and frames (model length units).
    max_relative_deviation : float
        Largest ratio deviation / element size (per element and frame).
    dense_points : int
        Lattice points per direction the deviation was measured on.
    """

    degree: int
    splits: int
    control: np.ndarray
    max_deviation: float
    max_relative_deviation: float
    dense_points: int


def dense_params(nodes: np.ndarray, dense: int = 21, limit: int = 41) -> np.ndarray:
    """A lattice refining the interpolation ``nodes``: ``r >= 4`` points per interval.

    The deviation vanishes at the nodes and peaks between them, so the dense
    lattice is aligned with them; ``r`` is raised until the lattice has at
    least ``dense`` points (at most ``limit``).
    """
    m = len(nodes) - 1
    r = max(4, -(-(dense - 1) // m))
    r = max(1, min(r, (limit - 1) // m))
    t = np.linspace(0.0, 1.0, r + 1)[:-1]
    out = (nodes[:-1, None] * (1.0 - t) + nodes[1:, None] * t).reshape(-1)
    return np.r_[out, 1.0]


def _refine_max(d, dpar, native, ctrl, p, s, system, focus, top=4, n=9):
    """Per-element maximum of ``d`` (E, m, m, m), refined around its largest values.

    Around each of the ``top`` largest lattice values of an element a local
    ``n^3`` lattice spanning the neighbouring lattice points is evaluated, so
    the reported maximum is close to the continuous one.
    """
    E, m = d.shape[0], d.shape[1]
    out = d.reshape(E, -1).max(axis=1)
    for e in range(E):
        flat = d[e].reshape(-1)
        for idx in np.argpartition(flat, -min(top, flat.size))[-top:]:
            ijk = np.unravel_index(idx, d[e].shape)
            loc = [np.linspace(dpar[max(i - 1, 0)], dpar[min(i + 1, m - 1)], n) for i in ijk]
            ex = to_cartesian(system, evaluate_grid(native[e], NATIVE_DEGREE, 1, loc), focus)
            fit = evaluate_grid(ctrl[e], p, s, loc)
            out[e] = max(out[e], float(np.linalg.norm(fit - ex, axis=-1).max()))
    return out


def _candidates(degree: int, max_degree: int, max_splits: int):
    c = [(p, s) for p in range(degree, max_degree + 1) for s in range(1, max_splits + 1)]
    return sorted(c, key=lambda ps: (ps[1] * ps[0] + 1, -ps[0]))


def fit_curvilinear(native: np.ndarray, systems, *, degree: int = 3,
                    tolerance: float = 0.01, max_degree: int | None = None,
                    max_splits: int = 8, dense: int = 21) -> Approximation:
    """Approximate curvilinear elements by Cartesian Bézier volumes of degree >= 3.

    Parameters
    ----------
    native : (T, E, 4, 4, 4, 3) float64
        Exact cubic Bézier form of the elements in their own coordinates
        (e.g. prolate ``lambda, mu, theta``), per frame.
    systems : sequence of (str, float)
        Per frame, the coordinate system (one of :data:`COORDINATE_SYSTEMS`)
        and the focus of the spheroidal systems.
    degree : int
        Lowest degree tried (>= 3).
    tolerance : float
        Largest allowed deviation relative to the element size.
    max_degree : int, optional
        Highest degree tried; ``degree + 3`` by default (at most 10).
    max_splits : int
        Most spans per direction tried.
    dense : int
        Minimum points per direction of the dense lattice (:func:`dense_params`:
        aligned with the interpolation nodes, at least 4 points per interval,
        at most 41), whose largest deviations are refined locally.

    Returns
    -------
    Approximation
        The cheapest (fewest control points, then highest degree) choice of
        degree and splits meeting the tolerance; the same for every element,
        so faces shared by two elements coincide.

    Raises
    ------
    ValueError
        When no candidate meets the tolerance.
    """
    native = np.asarray(native, dtype=np.float64)
    max_degree = min(10, degree + 3) if max_degree is None else max_degree
    best = None
    for p, s in _candidates(degree, max_degree, max_splits):
        spar = sample_params(p, s)
        dpar = dense_params(spar, dense)
        ctrl = np.empty(native.shape[:2] + (s * p + 1,) * 3 + (3,))
        dev = rel = 0.0
        for t in range(native.shape[0]):  # frame by frame bounds the memory
            system, focus = systems[t]

            def exact(params, nat=native[t], system=system, focus=focus):
                return to_cartesian(system, evaluate_grid(nat, NATIVE_DEGREE, 1, params), focus)
            ctrl[t] = interpolate(exact(spar), p, s)
            ex = exact(dpar)
            d = np.linalg.norm(evaluate_grid(ctrl[t], p, s, dpar) - ex, axis=-1)
            size = np.maximum(element_size(ex), np.finfo(float).tiny)
            if (d.reshape(len(d), -1).max(axis=1) / size).max() <= tolerance:
                d = _refine_max(d, dpar, native[t], ctrl[t], p, s, system, focus)
            else:  # rejected anyway: refining can only raise the maximum
                d = d.reshape(len(d), -1).max(axis=1)
            dev = max(dev, float(d.max()))
            rel = max(rel, float((d / size).max()))
        approx = Approximation(p, s, ctrl, dev, rel, len(dpar))
        if best is None or rel < best.max_relative_deviation:
            best = approx
        if rel <= tolerance:
            return approx
    raise ValueError(f"no Bézier approximation up to degree {max_degree} with {max_splits} "
                     f"splits meets the tolerance {tolerance:g} (best: degree {best.degree}, "
                     f"{best.splits} splits, relative deviation "
                     f"{best.max_relative_deviation:.3g})")
