"""The inputs every case starts from, built once into DIR/fixtures.

Small on purpose (the whole run must fit in minutes on 2 cores):

* ``bar.zarr``: twisted bar, 24 voxels along its length, 4 frames, ``--store-xi``
  (so ``fields add`` works), fields ``position_magnitude`` and ``height``;
* ``cube.zarr``: the cube demo at 16 voxels, 8 frames;
* ``heart.zarr``: the heart at 32 voxels, 24 frames (long enough to be
  interrupted by a signal), and ``heartxi.zarr`` the same with ``--store-xi``;
* ``ref-frame2.png``: frame 2 of bar.zarr rendered at 48x36;
* ``bar.igv``, ``cube.igv``: the native model files of those demos;
* ``one.xml``: a one-patch quadratic G+Smo volume written here (its variants
  are made by :mod:`models`);
* ``cubes.ex2``: a CMISS file from the reference data, when it is there.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import core
import models

REFERENCE = core.REPO.parent / "shared" / "data"
CMISS = REFERENCE / "cmlibs_zinc_tests" / "two_cubes_hermite_nocross.ex2"

STORES = {
    "bar.zarr": ["voxelize", "demo:twisted_bar", "-r", "24", "--frames", "0:4",
                 "--store-xi", "--quiet"],
    "cube.zarr": ["voxelize", "demo:cube", "-r", "16", "--quiet"],
    "heart.zarr": ["voxelize", "demo:heart", "-r", "32", "--frames", "0:24", "--quiet"],
    "heartxi.zarr": ["voxelize", "demo:heart", "-r", "32", "--frames", "0:24", "--store-xi",
                     "--quiet"],
}
# the heart store's command again, for the cases that write it themselves (a resumed or
# interrupted run must end with exactly these bits)
HEART = ["voxelize", "demo:heart", "-r", "32", "--frames", "0:24", "--quiet"]


def _igavox(args, cwd, timeout=900):
    r = core.run_process(core.igavox_cmd(args), cwd, timeout=timeout)
    if r.rc != 0:
        raise SystemExit(f"fixture failed: igavox {' '.join(args)}\n{r.err[-2000:]}")
    return r


def build(fx: Path, log=print) -> dict:
    """Build the fixtures (once per DIR; kept between runs) and describe them."""
    fx.mkdir(parents=True, exist_ok=True)
    marker = fx / "fixtures.json"
    if marker.exists():
        return json.loads(marker.read_text())
    log("fixtures: warmup (compiles the kernels on a cold cache)")
    _igavox(["warmup", "--quiet"], fx, timeout=900)
    for name, args in STORES.items():
        log(f"fixtures: {name}")
        _igavox(args[:2] + ["-o", name] + args[2:], fx)
    for demo, name in (("twisted_bar", "bar.igv"), ("cube", "cube.igv")):
        _igavox(["demo", demo, "-o", name], fx)
    (fx / "one.xml").write_bytes(models.gismo())
    # the picture an undamaged bar.zarr gives (damaged copies are compared with it)
    _igavox(["render", "bar.zarr", "--frames", "2", "--size", "48x36", "-o", "ref-frame2.png",
             "--quiet"], fx)
    if CMISS.is_file():
        shutil.copy2(CMISS, fx / "cubes.ex2")
    info = {"stores": {}}
    for name in STORES:
        meta = json.loads((fx / name / "zarr.json").read_text())["attributes"]["igavox"]
        spec = meta["spec"]
        info["stores"][name] = {
            "shape_xyz": spec["grid"]["shape"], "spacing": spec["grid"]["spacing"],
            "n_frames": len(spec["frame_indices"]),
            "fields": [f["name"] for f in spec["fields"]]}
    info["cmiss"] = (fx / "cubes.ex2").is_file()
    # the default view of a store, as the viewer gives it: the base of the view files
    info["view"] = {"version": 1}
    marker.write_text(json.dumps(info, indent=1))
    return info
