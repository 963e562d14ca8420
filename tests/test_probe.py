"""igavox.probe and ``igavox probe``: values, patch and xi at a point, against analytic truth.

Two models with known maps: a quarter cylinder shell (exact NURBS circles) whose
field is the world coordinate x, and a quadratic cube translated by a known
vector per frame whose field is the reference coordinate x (so a material
point keeps its value and moves by exactly that vector).
"""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest

import igavox
from _cli import igavox_command, one_line
from _probe_models import SHIFT, cube_store, gq, translating_cube
from igavox.demos.shapes import cylinder_shell
from igavox.errors import IgavoxError
from igavox.voxelize.jobs.run import run_voxelize
from igavox.voxelize.options import VoxelizeOptions

KEYS = {"frame", "time", "inside", "patch", "xi", "position", "fields", "exact"}


@pytest.fixture(scope="module")
def shell(tmp_path_factory):
    d = tmp_path_factory.mktemp("probe")
    m = cylinder_shell(n_frames=2, amplitude=0.0)
    path = str(d / "shell.zarr")
    run_voxelize(m, path, options=VoxelizeOptions(resolution=24, fields=("position:x",),
                                                  store_xi=True), frames=[0, 1])
    return m, path


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    return cube_store(tmp_path_factory.mktemp("probe"))


def shell_points(n, seed=0):
    """Points well inside the shell (radius 0.5..1, angle 0..90 degrees, z 0..1)."""
    rng = np.random.default_rng(seed)
    r, a, z = rng.uniform(0.58, 0.92, n), rng.uniform(0.1, 1.47, n), rng.uniform(0.08, 0.92, n)
    return np.stack([r * np.cos(a), r * np.sin(a), z], -1)


def test_exact_value_is_x_and_voxel_value_within_a_voxel(shell):
    m, path = shell
    h = igavox.store.VoxelStore.open(path).spec.grid.spacing
    for p in shell_points(12):
        (rec,) = igavox.probe(path, p, frames=[1], model=m)
        assert set(rec) == KEYS and rec["inside"] and rec["patch"] == 0
        assert abs(rec["exact"]["position_x"] - p[0]) <= 1e-6
        assert abs(rec["fields"]["position_x"] - p[0]) <= h
        # the parameters map back onto the point (the spline evaluated independently)
        x = igavox.spline.evaluate.evaluate_volume(
            m.patches[0].knots, m.patches[0].degrees,
            m.patch_points(m.control_points(0), 0), np.array([rec["xi"]]),
            weights=m.patches[0].weights)[0]
        np.testing.assert_allclose(x, p, atol=1e-9)


def test_exact_values_at_voxel_centres_are_the_stored_ones(shell, cube):
    """At a voxel centre the store holds the model's value there (exact interpolation):
    the probe's exact value is the stored one to float32 rounding, for a control-point
    field (the shell's x) and a Gauss-point field (the cube's gq, also equal to its
    polynomial at the inverted xi)."""
    for (m, path, *_), names in ((shell, ("position_x",)), (cube, ("refx", "gq"))):
        store = igavox.store.VoxelStore.open(path)
        g = store.spec.grid
        lab = store.read_frame(1, fields=())["labels"]
        ks = np.argwhere(lab > 0)
        rng = np.random.default_rng(1)
        for k, j, i in ks[rng.choice(len(ks), 10, replace=False)]:
            c = np.asarray(g.origin) + (np.array([i, j, k]) + 0.5) * g.spacing
            (rec,) = igavox.probe(path, c, frames=[1], model=m)
            if not rec["inside"]:        # a boundary voxel's centre just outside the model
                continue
            for n in names:
                assert rec["exact"][n] == pytest.approx(rec["fields"][n], rel=1e-6, abs=1e-6)
            if "gq" in names:
                assert rec["exact"]["gq"] == pytest.approx(gq(rec["xi"]), abs=1e-12)


def test_without_model_patch_and_xi_come_from_the_store(shell):
    m, path = shell
    p = shell_points(1, seed=3)[0]
    recs = igavox.probe(path, p, model=False)     # (not the demo's recorded recipe)
    assert [r["frame"] for r in recs] == [0, 1]
    for r in recs:
        assert set(r) == KEYS - {"exact"} and r["inside"] and r["patch"] == 0
        exact = igavox.probe(path, p, frames=[r["frame"]], model=m)[0]["xi"]
        # the stored xi is the voxel centre's: a voxel's worth of parameter away at most
        assert np.max(np.abs(np.subtract(r["xi"], exact))) < 0.2


def test_outside_points_are_nulls(shell):
    m, path = shell
    for p in [(0.1, 0.1, 0.5), (0.75, 0.75, 0.5), (5.0, 5.0, 5.0), (-3.0, 0.2, 0.4)]:
        for model in (None, m):
            (rec,) = igavox.probe(path, p, frames=0, model=model)
            assert rec["inside"] is False and rec["patch"] is None and rec["xi"] is None
            assert rec["fields"] == {"position_x": None}
            if model is not None:
                assert rec["exact"] == {"position_x": None}


def test_follow_moves_with_the_translated_material_point(cube):
    m, path, _ = cube
    h = igavox.store.VoxelStore.open(path).spec.grid.spacing
    p = np.array([0.45, 0.5, 0.55])
    recs = igavox.probe(path, p, model=m, follow=True)
    assert [r["frame"] for r in recs] == [0, 1, 2]
    first = recs[0]
    for t, r in enumerate(recs):
        np.testing.assert_allclose(r["position"], p + t * SHIFT, atol=1e-9)
        assert r["patch"] == first["patch"] and r["xi"] == first["xi"]
        x0 = igavox.probe(path, p, frames=[0], model=m)[0]["exact"]["refx"]
        assert abs(r["exact"]["refx"] - x0) < 1e-9           # a material value
        assert abs(r["fields"]["refx"] - x0) <= 2 * h
    # a fixed point instead sees the material go by: its exact value changes
    fixed = igavox.probe(path, p, model=m)
    assert fixed[1]["exact"]["refx"] < fixed[0]["exact"]["refx"] - 0.2
    # without the model the stored xi is followed: the same motion to a voxel or so
    loose = igavox.probe(path, p, follow=True)
    for t, r in enumerate(loose):
        assert r["inside"]
        assert np.linalg.norm(np.subtract(r["position"], p + t * SHIFT)) <= 2 * h


def test_bad_requests_raise(shell):
    m, path = shell
    with pytest.raises(IgavoxError, match="three"):
        igavox.probe(path, (0, 1))
    with pytest.raises(IgavoxError, match="finite"):
        igavox.probe(path, (0, math.nan, 1))
    with pytest.raises(IgavoxError, match="out of range"):
        igavox.probe(path, (0.6, 0.3, 0.5), frames="0:9")
    with pytest.raises(IgavoxError, match="not the model"):
        igavox.probe(path, (0.6, 0.3, 0.5), model=translating_cube())


def run_cli(*args):
    return subprocess.run(igavox_command("probe", *args), capture_output=True, text=True,
                          timeout=300)


def test_cli_json_records_and_errors(cube):
    m, path, model_file = cube
    p = [0.45, 0.5, 0.55]
    r = run_cli(path, "--at", ",".join(map(str, p)), "--model", model_file, "--follow",
                "--json")
    assert r.returncode == 0, r.stderr
    recs = json.loads(r.stdout)
    assert len(r.stdout.strip().splitlines()) == len(recs) + 2     # one record a line
    assert recs == json.loads(json.dumps(igavox.probe(path, p, model=m, follow=True)))
    for rec in recs:
        assert set(rec) == KEYS
        assert isinstance(rec["frame"], int) and isinstance(rec["time"], float)
        assert isinstance(rec["inside"], bool) and isinstance(rec["patch"], int)
        assert len(rec["xi"]) == 3 and len(rec["position"]) == 3
        assert set(rec["fields"]) == set(rec["exact"]) == {"refx", "gq"}
    r = run_cli(path, "--at", "0.45,0.5,0.55", "--frames", "1:3")
    assert r.returncode == 0 and "refx" in r.stdout and len(r.stdout.splitlines()) == 3
    r = run_cli(path, "--at", "0.45,0.5,0.55", "--field", "gq", "--json", "--model", model_file)
    assert r.returncode == 0 and all(set(x["fields"]) == set(x["exact"]) == {"gq"}
                                     for x in json.loads(r.stdout))
    # errors: one line, exit code 2
    for args, words in [(("--at", "1,2"), "three"), (("--at", "0,0,0", "--frames", "0:7"),
                                                      "out of range"),
                        (("--at", "x,0,0"), "three numbers")]:
        r = run_cli(path, *args)
        assert r.returncode == 2 and words in one_line(r.stderr), r.stderr
    other = model_file.replace("cube.igv", "other.igv")
    igavox.save(cylinder_shell(n_frames=3), other)
    r = run_cli(path, "--at", "0.45,0.5,0.55", "--model", other)
    assert r.returncode == 2 and "not the model" in one_line(r.stderr), r.stderr
