"""Frame times carry their unit: the demos give theirs, files without one get
``voxelize --time-unit``; the store's OME axes and exports name it."""

import os

import pytest
import zarr

from igavox.cli import main
from igavox.demos import build
from igavox.io import gismo, native
from igavox.store import VoxelStore


@pytest.mark.parametrize("name", ["heart", "cube", "twisted_bar"])
def test_demos_give_their_times_in_seconds(name):
    m = build(name, n_frames=4) if name == "heart" else build(name)
    assert m.metadata["time_unit"] == "s"


def _axis_units(path):
    ms = zarr.open_group(path, mode="r").attrs["ome"]["multiscales"][0]
    return {a["name"]: a.get("unit") for a in ms["axes"]}


def test_a_demo_store_has_its_time_axis_unit(tmp_path):
    out = str(tmp_path / "c.zarr")
    assert main(["voxelize", "demo:cube", "-r", "6", "-o", out, "--quiet"]) == 0
    assert VoxelStore.open(out).spec.time_unit == "s"
    assert _axis_units(out) == {"t": "second", "z": "meter", "y": "meter", "x": "meter"}


def test_time_unit_option_for_a_file_that_gives_none(tmp_path, capsys):
    model = build("cube")
    frames = []
    for k in range(2):                      # a G+Smo series: XML has no time unit
        f = str(tmp_path / f"cube_{k}.xml")
        gismo.write(model, f, frame=min(k, model.n_frames - 1))
        frames.append(f)
    assert "time_unit" not in gismo.read(frames).metadata
    out = str(tmp_path / "g.zarr")
    assert main(["voxelize", *frames, "-r", "6", "-o", out, "--quiet",
                 "--time-unit", "ms"]) == 0
    assert VoxelStore.open(out).spec.time_unit == "ms"
    assert _axis_units(out)["t"] == "millisecond"
    capsys.readouterr()
    # a model whose file names its unit keeps it; another one is refused in one line
    igv = str(tmp_path / "cube.igv")
    native.write(model, igv)
    assert native.read(igv).metadata["time_unit"] == "s"
    assert main(["voxelize", igv, "-r", "6", "-o", str(tmp_path / "n.zarr"), "--quiet",
                 "--time-unit", "ms"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--time-unit ms: the model gives its times in s" in err
    assert main(["voxelize", igv, "-r", "6", "-o", str(tmp_path / "n.zarr"), "--quiet",
                 "--time-unit", "s"]) == 0


def test_time_unit_reaches_the_vtkhdf_export(tmp_path):
    h5py = pytest.importorskip("h5py")
    out = str(tmp_path / "c.zarr")
    assert main(["voxelize", "demo:cube", "-r", "6", "-o", out, "--quiet"]) == 0
    vtkhdf = str(tmp_path / "c.vtkhdf")
    assert main(["export", out, "--format", "vtkhdf", "-o", vtkhdf, "--quiet"]) == 0
    with h5py.File(vtkhdf, "r") as f:
        assert [bytes(v).decode() for v in f["VTKHDF/FieldData/TimeUnit"][()]] == ["s"]
    assert os.path.getsize(vtkhdf) > 0
