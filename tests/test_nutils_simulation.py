"""A real simulation end to end: nutils solves transient heat conduction on a spline
volume (docs/examples/nutils_heat), igavox.from_nutils takes it exactly, igavox voxelizes.

Truths: nutils' own evaluation of its solution at points nutils locates itself, and
nutils' integral of 1 over the domain.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import igavox
from igavox.spline.evaluate import evaluate_volume

pytest.importorskip("nutils")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "nutils_heat" / "heat.py"


@pytest.fixture(scope="module")
def run():
    spec = importlib.util.spec_from_file_location("nutils_heat", EXAMPLE)
    heat = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(heat)
    out = heat.simulate(nelems=(2, 2, 6), steps=20, t_end=3.0)
    out["model"] = heat.to_model(out)
    return out


def test_exact_field_equals_nutils_at_random_inside_points(run):
    model, topo, basis = run["model"], run["topology"], run["basis"]
    assert model.n_frames == 21 and model.metadata["time_unit"] == "s"
    assert np.array_equal(model.times, run["times"])
    p = model.patches[0]
    rng = np.random.default_rng(0)
    prm = rng.random((40, 3)) * np.array([2.0, 2.0, 6.0])      # inside [0,2]x[0,2]x[0,6]
    x = evaluate_volume(p.knots, p.degrees, model.patch_points(model.control_points(0), 0),
                        prm)
    from nutils import mesh
    _, index = mesh.rectilinear([np.arange(n + 1.0) for n in (2, 2, 6)])
    sample = topo.locate(run["geom"], x, tol=1e-13, eps=1e-10)
    # nutils finds the same parameters igavox started from: the geometry is the same
    assert np.abs(sample.eval(index) - prm).max() <= 1e-8
    changed = 0
    for t in range(model.n_frames):
        ours = evaluate_volume(p.knots, p.degrees,
                               model.patch_points(model.fields["temperature"].frame(t), 0),
                               prm)[:, 0]
        theirs = sample.eval(basis @ run["temperature"][t])
        assert np.abs(ours - theirs).max() <= 1e-8, f"frame {t}"
        changed += t > 0 and np.abs(theirs).max() > 1e-3
    assert changed >= 19          # the solution evolves: the check is not on zeros


def test_voxel_volume_converges_to_nutils_volume(run):
    model, exact = run["model"], run["volume"]
    assert exact == pytest.approx(4.0, rel=2e-3)     # the twist keeps the 1 x 1 section
    errors = []
    for h in (0.2, 0.1, 0.05):
        vf = igavox.voxelize(model, 0, voxel_size=h)
        errors.append(abs(np.count_nonzero(vf.labels) * h ** 3 - exact) / exact)
    assert errors[2] < errors[0] and errors[2] < 0.02, errors
