"""Benchmark helper: digests of stores, renders and exports, for "bit-identical" checks.

    python benchmarks/digests.py OUT_DIR > digests.json

Writes, with the igavox that ``python -m igavox`` runs, stores of the heart (exact,
nearest, shepard with the Newton intersection), the aorta and three G+Smo models
(from ../shared/data) at two resolutions, three renders of one store and its
exports, and prints one JSON object: name -> sha256 of every array and frame
record of each store (timings aside), of each render's pixels and of each
export's files.  Run it before and after a change that must not change results
(into the same OUT_DIR path: exports record their source store's path) and
compare the two outputs.
"""
import hashlib, json, os, subprocess, sys
import numpy as np

OUT = sys.argv[1]
os.makedirs(OUT, exist_ok=True)
SHARED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..",
                      "shared", "data")
PY = sys.executable


def run(*args):
    r = subprocess.run([PY, "-m", "igavox", *args], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"{args}: {r.stderr[-2000:]}")


def store_digest(path):
    import zarr
    h = hashlib.sha256()
    root = zarr.open_group(path, mode="r")

    def walk(g, prefix):
        for name, a in sorted(g.arrays()):
            h.update((prefix + name).encode())
            h.update(np.ascontiguousarray(a[...]).tobytes())
        for name, sub in sorted(g.groups()):
            walk(sub, prefix + name + "/")
    walk(root, "")
    meta = dict(root.attrs["igavox"])
    meta["frames"] = [None if r is None else {k: v for k, v in r.items() if k != "timings"}
                      for r in meta["frames"]]
    for k in ("timings", "created", "igavox_version", "updated"):
        meta.pop(k, None)
    h.update(json.dumps(meta, sort_keys=True, default=str).encode())
    return h.hexdigest()


def file_digest(path):
    h = hashlib.sha256()
    if os.path.isdir(path):
        for root, _, files in sorted(os.walk(path)):
            for f in sorted(files):
                p = os.path.join(root, f)
                h.update(os.path.relpath(p, path).encode())
                h.update(open(p, "rb").read())
    else:
        h.update(open(path, "rb").read())
    return h.hexdigest()


out = {}
cases = [("heart32", "demo:heart", ["-r", "32", "--frames", "0:3", "--store-xi"]),
         ("heart48", "demo:heart", ["-r", "48", "--frames", "0:2", "--store-xi"]),
         ("heart32_nearest", "demo:heart", ["-r", "32", "--frames", "4:6", "--interp", "nearest"]),
         ("heart32_shepard", "demo:heart", ["-r", "32", "--frames", "7:8", "--interp", "shepard",
                                           "--intersect", "newton"]),
         ("aorta24", "demo:aorta", ["-r", "24", "--frames", "0:2"]),
         ("aorta40", "demo:aorta", ["-r", "40", "--frames", "0:1", "--store-xi"])]
for name, r in (("springMP", ("32", "56")), ("terrific", ("32", "56")),
                ("bicepsLeftMP", ("32", "56"))):
    for res in r:
        cases.append((f"{name}{res}", f"{SHARED}/gsElasticity/{name}.xml",
                      ["-r", res, "--store-xi"]))
for name, model, args in cases:
    path = os.path.join(OUT, name + ".zarr")
    run("voxelize", model, "-o", path, "--quiet", "--overwrite", *args)
    out["store:" + name] = store_digest(path)

views = {
    "volume": {"field": "strain_von_mises", "colormap": "magma", "shading": {"enabled": True}},
    "labels": {"mode": "labels", "labels": {"opacity": 0.3, "hidden": [3, 7]},
               "camera": {"projection": "orthographic"}},
    "slice": {"volume": False, "planes": [{"normal": "-y", "mode": "slice"},
                                          {"normal": "x", "mode": "clip"}],
              "camera": {"projection": "perspective", "fov": 40}},
}
from PIL import Image
for vname, spec in views.items():
    vp = os.path.join(OUT, f"{vname}.json")
    json.dump(spec, open(vp, "w"))
    png = os.path.join(OUT, f"{vname}.png")
    run("render", os.path.join(OUT, "heart48.zarr"), "--view", vp, "--frames", "1",
        "--size", "160x120", "-o", png)
    out["render:" + vname] = hashlib.sha256(np.asarray(Image.open(png)).tobytes()).hexdigest()

for fmt in ("vti", "nrrd", "raw", "vtkhdf"):
    p = os.path.join(OUT, "exp_" + fmt)
    if fmt == "vtkhdf":
        p += ".vtkhdf"
    run("export", os.path.join(OUT, "heart32.zarr"), "--format", fmt, "-o", p)
    made = sorted(f for f in os.listdir(OUT) if f.startswith(os.path.basename(p)))
    out["export:" + fmt] = "+".join(file_digest(os.path.join(OUT, f)) for f in made)
mesh = os.path.join(OUT, "mesh.vtu")
run("export-mesh", "demo:heart", "-o", mesh, "--frames", "0:2")
out["export:mesh"] = "+".join(file_digest(os.path.join(OUT, f)) for f in sorted(os.listdir(OUT))
                             if f.startswith("mesh"))
print(json.dumps(out, indent=1, sort_keys=True))
