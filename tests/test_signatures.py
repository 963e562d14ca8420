"""No input triggers a new numba compile: every kernel holds only the signatures listed.

A fresh process runs the CLI and API paths on different models (polynomial and
NURBS, one and many patches, control-point and Gauss-point fields, every
interpolation mode, both intersection methods, float32 and float16 stores,
--store-xi and fields add, info, render, and inputs of odd dtypes and layouts
through the public API) and reports the signatures each igavox dispatcher then
holds; each must be one that ``src/igavox/kernel_signatures.json`` lists
(what ``igavox warmup`` compiles).  After ``igavox.warmup.warmup()`` in a fresh
process every kernel holds exactly the listed signatures.  And a static check:
every kernel that igavox's Python code calls is one the file lists (or one of
the API-only reference kernels), so that no rare input reaches a kernel that
``igavox warmup`` never compiled.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from igavox.warmup import SIGNATURES_FILE

GISMO = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "gismo",
                     "hist2014", "horseshoe.xml")

_PATHS = textwrap.dedent(r"""
    import json, os, sys, tempfile
    import numpy as np
    import igavox
    from igavox.cli import main
    from igavox.warmup import signatures
    tmp = tempfile.mkdtemp()
    def cli(*args):
        rc = main([str(a) for a in args])
        assert rc == 0, args
    # the command line on models of different kinds
    for i, (model, extra) in enumerate([
            ("demo:twisted_bar", ["--intersect", "newton"]),
            ("demo:torus_section", ["--interp", "shepard"]),
            ("demo:cube", ["--interp", "nearest", "--dtype", "float16"]),
            ("demo:heart", ["--store-xi", "--field", "strain:i1"]),
            ("demo:cylinder_shell", ["--ray-axis", "x"])]):
        cli("voxelize", model, "-r", 14, "--frames", "0:2", "--quiet", "-o",
            f"{tmp}/s{i}.zarr", *extra)
    cli("fields", "add", f"{tmp}/s3.zarr", "demo:heart", "--field", "strain:von_mises")
    cli("render", f"{tmp}/s3.zarr", "--size", "40x30", "-o", f"{tmp}/r.png")
    cli("info", "demo:heart")
    gismo = sys.argv[1]
    if os.path.exists(gismo):
        cli("info", gismo)
        cli("voxelize", gismo, "-r", 12, "--quiet", "-o", f"{tmp}/g.zarr")
    # the public API with inputs a user might pass: float32, Fortran order, int32 knots
    k = np.array([0, 0, 1, 1], np.int32)
    g = np.stack(np.meshgrid(*3 * [np.linspace(0, 1, 2, dtype=np.float32)],
                             indexing="ij"), -1)
    frames = np.asfortranarray(np.stack([g, 1.5 * g]))
    m = igavox.from_arrays(patches=[{"degrees": (1, 1, 1), "knots": (k, k, k)}],
                           control_points=[frames],
                           fields={"t": {"values": [frames[..., 0]], "kind": "scalar"}})
    for interp in ("exact", "shepard", "nearest"):
        for method in ("watertight", "newton"):
            igavox.voxelize(m, 1, resolution=9, interp=interp, intersect=method)
    json.dump(signatures(), sys.stdout)
""")

_WARM = "import json, sys\nfrom igavox.warmup import warmup, signatures\nwarmup()\n" \
        "json.dump(signatures(), sys.stdout)\n"


def _child(code: str, *args) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         timeout=1200)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def listed() -> dict:
    with open(SIGNATURES_FILE) as fh:
        return json.load(fh)


def test_no_path_compiles_an_unlisted_signature(listed):
    held = _child(_PATHS, GISMO)
    assert held, "the paths compiled no kernel at all"
    extra = {k: sorted(set(v) - set(listed.get(k, []))) for k, v in held.items()}
    extra = {k: v for k, v in extra.items() if v}
    assert not extra, f"signatures not in {os.path.basename(SIGNATURES_FILE)}: {extra}"
    # the paths reach the main kernels of every stage
    for name in ("igavox.voxelize.rays.invert.invert_rays", "igavox.voxelize.rays.infill.infill",
                 "igavox.voxelize.intersect.watertight._raster_fill_task", "igavox.store.cast._cast_stats"):
        assert name in listed and name in held, name


def test_warmup_compiles_exactly_the_listed_signatures(listed):
    held = _child(_WARM)
    assert held == listed


def test_label_kernels_are_listed_for_uint16_and_uint32(listed):
    from igavox.warmup import LABEL_KERNELS
    for name in LABEL_KERNELS:
        sigs = " ".join(listed[name])
        assert "Array(uint16" in sigs and "Array(uint32" in sigs, name


#: kernels that Python code calls but no command runs, so ``igavox warmup`` does not
#: compile them: the API's reference computations (``quadrature.jacobian_samples``,
#: ``volume_by_jacobian``, ``folds.det_bernstein``, ``rays.fields.gauss_lagrange``)
_API_ONLY = {"igavox.spline._kernels.element_checks", "igavox.spline._kernels.tensor_jacobians",
             "igavox.spline.detj.weights_range", "igavox.spline.folds._det_numerator",
             "igavox.voxelize.rays.fields._gauss_lagrange"}


def _jitted(fn) -> bool:
    import ast
    return any(any(w in ast.unparse(d) for w in ("jit", "register_jitable", "cuda"))
               for d in fn.decorator_list)


def test_every_kernel_python_calls_is_recorded():
    """A kernel called from Python (outside compiled code) is one ``igavox warmup``
    compiles, so a rare input cannot compile it mid-run (the fold check's
    subdivision and info's large-field reduction once did)."""
    import ast
    import importlib
    import pkgutil

    import igavox
    from igavox.warmup import igavox_dispatchers
    for m in pkgutil.walk_packages(igavox.__path__, "igavox."):
        if not any(x in m.name for x in (".cuda", "napari", "__main__")):
            importlib.import_module(m.name)
    kernels = {}     # short name -> full names (a name two modules share counts for both)
    for k, d in igavox_dispatchers().items():
        if not d.targetoptions.get("forceinline"):
            kernels.setdefault(k.rsplit(".", 1)[1], set()).add(k)
    with open(SIGNATURES_FILE) as fh:
        recorded = set(json.load(fh))
    called = {}
    root = os.path.dirname(igavox.__file__)
    for base, _, files in os.walk(root):
        if os.sep + "cuda" in base:
            continue
        for f in (f for f in files if f.endswith(".py")):
            path = os.path.join(base, f)
            with open(path) as fh:
                tree = ast.parse(fh.read())
            for fn in ast.walk(tree):
                if not isinstance(fn, ast.FunctionDef) or _jitted(fn):
                    continue
                for c in ast.walk(fn):
                    if not isinstance(c, ast.Call):
                        continue
                    # the called function, and kernels passed on (chunk_tasks(kernel, ...))
                    for node in [c.func] + list(c.args) + [k.value for k in c.keywords]:
                        name = (node.attr if isinstance(node, ast.Attribute)
                                else getattr(node, "id", None))
                        for full in kernels.get(name, ()):
                            called.setdefault(full, set()).add(
                                f"{os.path.relpath(path, root)}:{fn.name}")
    assert called, "the scan found no kernel calls at all"
    unrecorded = {k: sorted(v) for k, v in called.items()
                  if k not in recorded and k not in _API_ONLY}
    assert not unrecorded, f"kernels called from Python that igavox warmup misses: {unrecorded}"
    assert _API_ONLY <= set(called), _API_ONLY - set(called)   # the list stays current
