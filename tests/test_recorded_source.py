"""Exact probe values from the input a store records, without naming the model again.

``igavox voxelize`` records how it loaded its input (absolute paths, format, reader
options); ``igavox probe`` and ``igavox.probe`` then load that input for exact values
when its checksum is still the store's, and say why not otherwise.  The truth: the
translating cube's field ``refx`` is the reference x of each material point, so an
exact value follows from the point alone.
"""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest

import igavox
from _cli import igavox_command
from _probe_models import SHIFT, translating_cube
from igavox.io.recorded import SOURCE_KEY, load_recorded, recorded_model, source_record
from igavox.store import VoxelStore

POINT = (0.45, 0.5, 0.55)


def _run(*args, cwd=None):
    return subprocess.run(igavox_command(*args), capture_output=True, text=True, timeout=600,
                          cwd=cwd)


@pytest.fixture(scope="module")
def voxelized(tmp_path_factory):
    """A cube model file voxelized by the command line from a relative path."""
    d = tmp_path_factory.mktemp("recorded")
    igavox.save(translating_cube(), str(d / "cube.igv"))
    r = _run("voxelize", "cube.igv", "-r", "16", "--quiet", "-o", "cube.zarr", cwd=d)
    assert r.returncode == 0, r.stderr
    return d


def _probe_json(store, *extra):
    r = _run("probe", store, "--at", ",".join(map(str, POINT)), "--json", *extra)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), r.stderr


def test_store_records_the_input_with_an_absolute_path(voxelized):
    store = VoxelStore.open(str(voxelized / "cube.zarr"))
    rec = store.spec.parameters[SOURCE_KEY]
    assert rec["path"] == str(voxelized / "cube.igv") and os.path.isabs(rec["path"])
    model, note = recorded_model(store)
    assert note is None and model.n_frames == 3


def test_probe_without_model_gives_the_exact_values_of_the_recorded_input(voxelized):
    store = str(voxelized / "cube.zarr")
    found, err = _probe_json(store)
    given, _ = _probe_json(store, "--model", str(voxelized / "cube.igv"))
    assert found == given and "note" not in err
    # refx is the material point's x in frame 0: POINT's own x there
    assert found[0]["inside"] and found[0]["exact"]["refx"] == pytest.approx(POINT[0], abs=1e-6)
    followed, _ = _probe_json(store, "--follow")
    assert len(followed) == 3
    for rec in followed:         # the material point, moved by SHIFT a frame, keeps its refx
        assert rec["exact"]["refx"] == pytest.approx(POINT[0], abs=1e-6)
        assert np.allclose(rec["position"], np.add(POINT, rec["frame"] * SHIFT), atol=1e-6)
    # the Python API finds it too, and model=False turns it off
    assert igavox.probe(store, POINT) == found
    assert all("exact" not in r for r in igavox.probe(store, POINT, model=False))
    none, _ = _probe_json(store, "--no-model")
    assert all("exact" not in r for r in none)


def test_a_changed_or_missing_input_gives_no_exact_values_and_says_why(tmp_path):
    igavox.save(translating_cube(), str(tmp_path / "cube.igv"))
    r = _run("voxelize", "cube.igv", "-r", "12", "--quiet", "-o", "cube.zarr", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    store = str(tmp_path / "cube.zarr")
    igavox.save(translating_cube(n_frames=4), str(tmp_path / "cube.igv"))   # edited since
    recs, err = _probe_json(store)
    assert recs and all("exact" not in r for r in recs) and "changed since" in err
    os.remove(tmp_path / "cube.igv")
    recs, err = _probe_json(store)
    assert all("exact" not in r for r in recs) and "cannot be loaded" in err
    assert str(tmp_path / "cube.igv") in err


def test_a_moved_input_does_not_stop_a_resume(voxelized, tmp_path):
    """The record is where the input was found: the same input elsewhere resumes the store."""
    import shutil
    d = tmp_path / "m"
    d.mkdir()
    shutil.copy(voxelized / "cube.igv", d / "moved.igv")
    r = _run("voxelize", str(d / "moved.igv"), "-r", "16", "--quiet", "--frames", "0:2",
             "-o", str(d / "s.zarr"))
    assert r.returncode == 0, r.stderr
    os.rename(d / "moved.igv", d / "again.igv")
    r = _run("voxelize", str(d / "again.igv"), "-r", "16", "--quiet", "--frames", "0:2",
             "-o", str(d / "s.zarr"))
    assert r.returncode == 0 and "nothing to do" in r.stdout, r.stdout + r.stderr


def test_records_round_trip_through_load(tmp_path):
    igavox.save(translating_cube(), str(tmp_path / "cube.igv"))
    rec = source_record(str(tmp_path / "cube.igv"), time_unit="ms")
    assert json.loads(json.dumps(rec)) == rec
    model = load_recorded(rec)
    assert model.metadata["time_unit"] == "ms" and model.n_frames == 3
    demo = source_record("demo:cube")
    assert demo["path"] == "demo:cube" and load_recorded(demo).n_patches >= 1
    with pytest.raises(igavox.IgavoxError, match="needs a 'path'"):
        load_recorded({"format": None})


def test_a_demo_voxelized_in_python_records_its_recipe(tmp_path):
    from igavox.voxelize.jobs.run import run_voxelize
    from igavox.voxelize.options import VoxelizeOptions
    m = igavox.load("demo:cube")
    run_voxelize(m, str(tmp_path / "d.zarr"), options=VoxelizeOptions(resolution=10),
                 frames=[0])
    store = VoxelStore.open(str(tmp_path / "d.zarr"))
    assert store.spec.parameters[SOURCE_KEY]["path"] == "demo:cube"
    model, note = recorded_model(store)
    assert note is None and model.n_patches == m.n_patches


def test_view_without_model_serves_exact_probes_of_the_recorded_input(voxelized):
    import http.client
    p = subprocess.Popen(igavox_command("view", str(voxelized / "cube.zarr")),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        url = line.split(" at ")[1].split()[0]
        port = int(url.split(":")[2].split("/")[0])
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        c.request("GET", "/api/probe/series?x=0.45&y=0.5&z=0.55&follow=1")
        r = c.getresponse()
        d = json.loads(r.read())
        assert r.status == 200 and d["exact"] and len(d["records"]) == 3
        assert all(rec["exact"]["refx"] == pytest.approx(POINT[0], abs=1e-6)
                   for rec in d["records"])
    finally:
        p.terminate()
        p.wait(30)
    p = subprocess.run(igavox_command("view", str(voxelized / "cube.zarr"), "--no-model",
                                      "--model", "x.igv"), capture_output=True, text=True)
    assert p.returncode == 2 and "give one" in p.stderr
