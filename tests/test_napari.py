"""napari opens a voxel store through napari-ome-zarr: a time series with the grid's
spacing and the patch labels as a labels layer (a real napari viewer, under Xvfb)."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from igavox.cli import main

pytest.importorskip("napari", reason="the napari extra is not installed")
pytest.importorskip("napari_ome_zarr", reason="the napari extra is not installed")
pytest.importorskip("PyQt5", reason="napari needs a Qt binding (PyQt5, in the napari extra)")
if shutil.which("xvfb-run") is None:
    pytest.skip("napari's OpenGL canvas needs an X server: apt-get install xvfb "
                "(Qt's offscreen platform has no OpenGL)", allow_module_level=True)

HERE = os.path.dirname(os.path.abspath(__file__))


def test_napari_opens_the_store_as_time_series_with_labels(tmp_path):
    store = str(tmp_path / "heart.zarr")
    assert main(["voxelize", "demo:heart", "-r", "40", "--frames", "0:60:20", "-o", store,
                 "--levels", "3", "--quiet"]) == 0
    import zarr
    root = zarr.open_group(store, mode="r")
    spec = root.attrs["igavox"]["spec"]
    h, times = spec["grid"]["spacing"], spec["times"]
    first = spec["fields"][0]["name"]
    out_json, out_png = str(tmp_path / "r.json"), str(tmp_path / "napari.png")
    env = {**os.environ, "QT_QPA_PLATFORM": "xcb"}
    p = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", sys.executable,
                        os.path.join(HERE, "_napari_child.py"), store, out_json, out_png],
                       env=env, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.load(open(out_json))
    assert rep["axis_labels"] == ["t", "z", "y", "x"]
    kinds = {layer["type"]: layer for layer in rep["layers"]}
    assert set(kinds) == {"Image", "Labels"}
    T, (X, Y, Z) = len(times), spec["grid"]["shape"]
    dt = (times[-1] - times[0]) / (T - 1)
    for layer in rep["layers"]:
        assert layer["shape"] == [T, Z, Y, X]
        np.testing.assert_allclose(layer["scale"], [dt, h, h, h], rtol=1e-12)
        # the pyramid: three levels, each 2x coarser (ceil of odd sizes)
        assert layer["multiscale"]
        assert layer["level_shapes"] == [[T] + [-(-n // 2 ** lev) for n in (Z, Y, X)]
                                         for lev in range(3)]
    img, lab = kinds["Image"], kinds["Labels"]
    assert "patches" in lab["name"]
    # the layers hold the store's data: frame 1 of the first field and of the labels
    field1 = root[f"fields/{first}"][1]
    np.testing.assert_allclose(img["frame1_sum"], np.nansum(field1.astype(np.float64)),
                               rtol=1e-9)
    assert lab["frame1_sum"] == float(root["labels/patches/0"][1].astype(np.float64).sum())
    assert rep["screenshot_std"] > 5.0            # not a blank canvas
    # the defaults the store's OME metadata gives: the contrast window is the field's
    # range over the frames, the labels are shown, the time axis has its unit
    stats = root.attrs["ome"]["omero"]["channels"][0]["window"]
    data = root[f"fields/{first}"][:]
    np.testing.assert_allclose(img["contrast_limits"], [np.nanmin(data), np.nanmax(data)],
                               rtol=1e-6)
    assert stats["start"] == img["contrast_limits"][0]
    assert img["visible"] and lab["visible"]
    assert img["units"][0] == lab["units"][0] == "second"
    assert img["units"][1:] == ["millimeter"] * 3
    for shot in ("defaults", "defaults_last"):   # not black: the model fills part of it
        d = rep[shot]
        assert d["lit_fraction"] > 0.02 and max(d["lit_mean"]) > 60 and d["colours"] >= 3, d
    assert rep["defaults"] != rep["defaults_last"]      # the time slider moves the picture
    if os.environ.get("IGAVOX_UPDATE_DOCS"):
        shutil.copy(out_png, os.path.join(HERE, "..", "docs", "img", "napari_heart.png"))
