"""Transient heat conduction in a twisted bar, solved by nutils, shown by igavox.

The bar is a quadratic B-spline volume (nutils ``topology.basis('spline',
degree=2)`` on a structured mesh): a 1 x 1 x 4 box twisted by a quarter turn
about its axis.  The temperature obeys ``dT/dt = alpha * laplace(T)`` with
``T = 1`` on the end ``z = 0``, ``T = 0`` on the end ``z = 4``, insulated sides
and ``T = 0`` at ``t = 0``; Galerkin in space on the same spline basis,
implicit Euler in time.  ``igavox.from_nutils`` turns the geometry and every
step's coefficients into an exact igavox model (no resampling).

Run it (from the repository root)::

    python docs/examples/nutils_heat/heat.py -o heat.igv
    igavox voxelize heat.igv -r 96 -o heat.zarr
    igavox render heat.zarr --view docs/examples/nutils_heat/view.json \\
        --size 480x360 -o heat.mp4

:func:`simulate` is what ``tests/test_nutils_simulation.py`` runs on a coarser
mesh.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

#: cross-section side, length, twist (radians over the length), diffusivity
SIDE, LENGTH, TWIST, ALPHA = 1.0, 4.0, np.pi / 2, 1.0


def twisted(xi):
    """Parametric unit-cube coordinates (nutils function, (3,)) to the twisted bar."""
    X = SIDE * (xi[0] - 0.5)
    Y = SIDE * (xi[1] - 0.5)
    Z = LENGTH * xi[2]
    a = TWIST * xi[2]
    return np.stack([X * np.cos(a) - Y * np.sin(a), X * np.sin(a) + Y * np.cos(a), Z])


def simulate(nelems=(4, 4, 12), degree: int = 2, steps: int = 24, t_end: float = 3.0):
    """Solve the problem; returns everything the adapter and the checks need.

    Returns
    -------
    dict with ``topology``, ``basis``, ``geometry`` (ndofs, 3) coefficients,
    ``geom`` (the nutils geometry function), ``temperature`` (T + 1, ndofs)
    coefficients (step 0 is the initial state), ``times`` (T + 1,), ``degree``,
    ``volume`` (nutils' integral of 1 over the bar) and ``seconds``.
    """
    from nutils import function, mesh
    t0 = time.perf_counter()
    topo, index = mesh.rectilinear([np.arange(n + 1.0) for n in nelems])
    xi = index / np.asarray(nelems, dtype=float)        # unit cube
    basis = topo.basis("spline", degree=degree)
    # the geometry is the spline interpolant of the twist: its coefficients define
    # the domain that is simulated and shown (exactly a spline volume)
    kw = dict(degree=2 * degree + 2, legacy=False)
    geo = _project_geometry(topo, basis, twisted(xi), index, degree)
    geom = basis @ geo
    J = function.J(geom)
    grad = function.grad(basis, geom)
    M = topo.integrate(basis[:, None] * basis[None, :] * J, **kw)
    K = topo.integrate((grad[:, None, :] * grad[None, :, :]).sum(-1) * J, **kw)
    volume = float(topo.integrate(J, **kw))
    cons = np.full(basis.shape[0], np.nan)
    for side, value in (("front", 1.0), ("back", 0.0)):
        c = topo.boundary[side].project(value, onto=basis, geometry=geom,
                                        ischeme="gauss", degree=2 * degree)
        cons = np.where(np.isnan(c), cons, c)
    fixed = ~np.isnan(cons)
    free = ~fixed
    dt = t_end / steps
    A = M + dt * ALPHA * K
    Aff = A[np.ix_(free, free)]
    u = np.zeros(basis.shape[0])                         # T = 0 at t = 0 everywhere
    temps = [u.copy()]
    for _ in range(steps):
        # implicit Euler: (M + dt alpha K) u_new = M u_old, with u_new = cons on the ends
        rhs = M @ u
        new = np.where(fixed, cons, 0.0)
        rhs = rhs - A @ new
        new[free] = np.linalg.solve(Aff, rhs[free])
        u = new
        temps.append(u.copy())
    return {"topology": topo, "basis": basis, "geometry": geo, "geom": geom,
            "temperature": np.array(temps), "times": np.linspace(0.0, t_end, steps + 1),
            "degree": degree, "volume": volume, "seconds": time.perf_counter() - t0}


def _project_geometry(topo, basis, target, index, degree):
    """L2 projection of ``target`` on the spline basis in the parametric (index) metric."""
    from nutils import function
    J = function.J(index)
    kw = dict(degree=2 * degree + 4, legacy=False)
    M = topo.integrate(basis[:, None] * basis[None, :] * J, **kw)
    b = topo.integrate(basis[:, None] * target[None, :] * J, **kw)
    return np.linalg.solve(M, b)


def to_model(run):
    """The igavox model of a :func:`simulate` result (exact, through from_nutils)."""
    import igavox
    return igavox.from_nutils(run["topology"], run["geometry"], degree=run["degree"],
                              basis=run["basis"], times=run["times"], time_unit="s",
                              length_unit="m",
                              fields={"temperature": {"values": run["temperature"],
                                                      "units": "K"}})


def check(run, model, *, n_points: int = 200, voxel_sizes=(0.2, 0.1, 0.05), seed: int = 0):
    """The figures of the README: igavox's exact field against nutils' own evaluation
    at random inside points (every frame), and the voxel volume against nutils'
    integral of 1.  Returns ``(max_field_difference, [(h, voxel_volume, rel_error)])``."""
    import igavox
    from nutils import mesh
    from igavox.spline.evaluate import evaluate_volume
    p = model.patches[0]
    shape = p.element_shape
    prm = np.random.default_rng(seed).random((n_points, 3)) * np.array(shape, float)
    x = evaluate_volume(p.knots, p.degrees, model.patch_points(model.control_points(0), 0),
                        prm)
    sample = run["topology"].locate(run["geom"], x, tol=1e-13, eps=1e-10)
    _, index = mesh.rectilinear([np.arange(n + 1.0) for n in shape])
    worst = float(np.abs(sample.eval(index) - prm).max())
    for t in range(model.n_frames):
        ours = evaluate_volume(p.knots, p.degrees,
                               model.patch_points(model.fields["temperature"].frame(t), 0),
                               prm)[:, 0]
        theirs = sample.eval(run["basis"] @ run["temperature"][t])
        worst = max(worst, float(np.abs(ours - theirs).max()))
    vols = []
    for h in voxel_sizes:
        vf = igavox.voxelize(model, 0, voxel_size=h)
        v = np.count_nonzero(vf.labels) * h ** 3
        vols.append((h, v, abs(v - run["volume"]) / run["volume"]))
    return worst, vols


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="heat.igv", help="igavox model file to write")
    ap.add_argument("--elements", default="4,4,12", help="elements per direction")
    ap.add_argument("--steps", type=int, default=24)
    ap.add_argument("--check", action="store_true",
                    help="compare with nutils' own evaluation and volume (the README's figures)")
    args = ap.parse_args(argv)
    import igavox
    run = simulate(tuple(int(n) for n in args.elements.split(",")), steps=args.steps)
    model = to_model(run)
    igavox.save(model, args.output)
    print(f"nutils: {run['basis'].shape[0]} dofs, {args.steps} implicit Euler steps in "
          f"{run['seconds']:.1f} s; volume {run['volume']:.8f} m^3")
    print(f"wrote {args.output}: {model}")
    if args.check:
        worst, vols = check(run, model)
        print(f"max |igavox - nutils| over 200 random inside points, geometry parameters "
              f"and all {model.n_frames} frames: {worst:.1e}")
        for h, v, err in vols:
            print(f"voxel size {h:g} m: voxel volume {v:.5f} m^3, relative error {err:.2e}")


if __name__ == "__main__":
    main()
