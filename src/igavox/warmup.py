"""Compile every numba kernel that igavox's commands run, ahead of time (``igavox warmup``).

Runs the real code paths on tiny built-in inputs: voxelize (both intersection
methods, every interpolation mode, polynomial, rational and Hermite models,
control-point and Gauss-point fields, float32 and float16 stores, ``--store-xi``
and ``fields add``), ``info``'s checks, and the offline renderer; then the
uint32-label twins of the label kernels (models with 65,535 patches or more)
from the uint16 signatures just compiled.  Each kernel lands in numba's cache
(:func:`igavox.jit.cache_dir`), so later runs load instead of compiling.

:func:`igavox_dispatchers` and :data:`SIGNATURES_FILE` serve the test that no
input triggers a compile beyond the signatures listed there.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from typing import Callable

import numpy as np

__all__ = ["warmup", "igavox_dispatchers", "signatures", "SIGNATURES_FILE", "LABEL_KERNELS"]

from .signature_list import LABEL_KERNELS, SIGNATURES_FILE  # noqa: E402


def igavox_dispatchers() -> dict:
    """``"module.function" -> numba dispatcher`` for every kernel of the loaded igavox modules."""
    from numba.core.registry import CPUDispatcher
    out = {}
    for name, mod in list(sys.modules.items()):
        if not name.startswith("igavox.") or mod is None:
            continue
        for attr, obj in list(vars(mod).items()):
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name:
                out[f"{name}.{obj.py_func.__name__}"] = obj
    return out


def signatures() -> dict[str, list[str]]:
    """The signatures each loaded kernel holds now, as strings (sorted).

    Helpers that LLVM inlines into their callers (``forceinline``, see
    :data:`igavox.jit.HOT`) are left out: they are never called from Python, and
    they hold signatures only when a caller was compiled, not loaded, here.
    """
    return {k: sorted(str(s) for s in d.signatures)
            for k, d in sorted(igavox_dispatchers().items())
            if d.signatures and not d.targetoptions.get("forceinline")}


def _uint32_twins() -> None:
    """Compile the label kernels for uint32 labels from their uint16 signatures."""
    from numba import types
    disp = igavox_dispatchers()
    for name in LABEL_KERNELS:
        d = disp.get(name)
        if d is None:
            continue
        for sig in list(d.signatures):
            if any(isinstance(a, types.Array) and a.dtype == types.uint16 for a in sig):
                d.compile(tuple(a.copy(dtype=types.uint32)
                                if isinstance(a, types.Array) and a.dtype == types.uint16
                                else a for a in sig))


def _steps(tmp: str):
    """(label, callable) pairs: the code paths, cheapest first."""
    from .demos import build
    from .info import summarize
    from .voxelize.options import VoxelizeOptions
    from .voxelize.jobs.run import run_voxelize

    models = {}

    def model(name):
        if name not in models:  # the heart's 200 frames only slow its info step down
            models[name] = build(name, **({"n_frames": 3} if name == "heart" else {}))
        return models[name]

    def vox(demo, store_dtype, **opts):
        path = os.path.join(tmp, f"{demo}-{len(os.listdir(tmp))}.zarr")
        run_voxelize(model(demo), path, options=VoxelizeOptions(resolution=10, **opts),
                     frames=[0], dtype=store_dtype, check_memory=False)
        return path

    steps = []
    for demo in ("cube", "cylinder_shell", "heart"):
        for intersect in ("watertight", "newton"):
            for interp in ("exact", "shepard", "nearest"):
                steps.append((f"voxelize {demo} {intersect} {interp}",
                              lambda d=demo, i=intersect, m=interp: vox(
                                  d, "float32", intersect=i, interp=m)))
    holder = {}

    def xi_store():
        holder["xi"] = vox("heart", "float16", store_xi=True, fields=())

    def add():
        from .voxelize.jobs.add_fields import add_fields
        add_fields(holder["xi"], model("heart"), None)

    def render():
        from .render import render_frame
        from .store import VoxelStore
        store = VoxelStore.open(holder["xi"])
        render_frame(store, frame=0, size=(32, 24))

    def render_iso():  # the isosurface view coloured by a field, and a threshold band
        from .render import render_frame
        from .render.raycast import Renderer
        from .store import VoxelStore
        from .view import ViewSpec
        store = VoxelStore.open(holder["xi"])
        d = Renderer(store, None, size=(32, 24)).spec.to_dict()
        name = d["field"]
        render_frame(store, ViewSpec.from_dict({**d, "mode": "iso",
                                                "iso": {"color_field": name}}), size=(32, 24))
        render_frame(store, ViewSpec.from_dict({**d, "mode": "iso"}), size=(32, 24))

    def sections():  # the viewer's histograms and plane sections (both samplings)
        from .viewer.data import StoreSource
        from .viewer.resample import LINEAR, NEAREST
        from .viewer.sections import Sections
        data = StoreSource(holder["xi"])
        name = data.metadata()["fields"][0]["name"]
        sec = Sections(data)
        sec.histogram(name, 0)
        for mode in (LINEAR, NEAREST):
            sec.plane(name, 0, origin=(0.0, 0.0, 0.0), normal=(0.3, 0.2, 1.0), size=(8, 6),
                      mode=mode)

    def viewer():  # the server's frame payloads (quantization to 8 and 16 bits)
        from .viewer.data import StoreSource
        data = StoreSource(holder["xi"])
        name = data.metadata()["fields"][0]["name"]
        for bits in (8, 16):
            data.field_frame(name, 0, bits)
        data.field_frame(name, 0, 8, 1)      # the coarse levels of the 8-bit payload
        data.labels_frame(0)
        data.occupancy_frame(0)

    def fold_subdivision():
        # the fold check subdivides only elements whose certified bounds are in doubt,
        # which no demo frame has: compile it here, or such an input compiles mid-run
        from .spline.extraction import BezierMesh
        from .spline.folds import _refine_one
        m = model("cube")
        net = BezierMesh(m).extract(m.control_points(0)).elements[0][0]
        _refine_one(np.ascontiguousarray(net), 1.0, 1e-9, 12)

    def pyramid_levels():
        # the demos' warm-up grids are too small for a pyramid: the level kernels here,
        # for every label dtype and the fields (float16 ones go through float32)
        from .store.pyramid import downsample_labels, downsample_mean
        downsample_labels(np.ones((3, 2, 5), np.uint16))    # (uint32: the twins below)
        for dtype in (np.float32, np.float16):
            downsample_mean(np.ones((3, 2, 5), dtype))

    def large_field_ranges():
        # info reduces a field frame of more than 65,536 values (the aorta's) with a
        # kernel; no demo of the steps below has one
        from .info import _column_ranges
        _column_ranges(np.zeros((8, 3)), np.full(3, np.inf), np.full(3, -np.inf),
                       np.zeros(2))

    steps += [("fold check subdivision", fold_subdivision),
              ("info, a large field", large_field_ranges),
              ("store pyramid levels", pyramid_levels),
              ("voxelize --store-xi, float16", xi_store), ("fields add", add),
              ("render", render), ("render isosurface", render_iso),
              ("viewer payloads", viewer), ("viewer sections", sections)]
    for demo in ("cube", "cylinder_shell", "heart"):
        steps.append((f"info {demo}", lambda d=demo: summarize(model(d))))
    steps.append(("uint32 labels", _uint32_twins))
    return steps


def warmup(*, progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Compile (or load from the cache) every kernel igavox runs.

    Returns
    -------
    dict
        ``wall_s``, ``compile_s`` (numba compiling; loads from the cache are not counted), ``steps`` (label -> seconds),
        ``kernels`` (``"module.function"`` -> number of signatures), ``cache`` and
        ``compile_s_by_kernel`` (seconds per top-level kernel, nested ones inside).
    """
    from .jit import cache_dir, compile_seconds, compiled_kernels
    t0 = time.perf_counter()
    c0 = compile_seconds()
    times = {}
    with tempfile.TemporaryDirectory(prefix="igavox-warmup-") as tmp:
        steps = _steps(tmp)
        for i, (label, fn) in enumerate(steps):
            if progress is not None:
                progress(label, i, len(steps))
            s0 = time.perf_counter()
            fn()
            times[label] = round(time.perf_counter() - s0, 3)
    sigs = signatures()
    return {"wall_s": round(time.perf_counter() - t0, 3),
            "compile_s": round(compile_seconds() - c0, 3), "steps": times,
            "kernels": {k: len(v) for k, v in sigs.items()}, "cache": cache_dir(),
            "compile_s_by_kernel": {k: round(v, 3) for k, v in sorted(
                compiled_kernels().items(), key=lambda kv: -kv[1])}}


def _main(argv=None) -> int:  # pragma: no cover - developer tool
    """``python -m igavox.warmup [--write]``: warm up; ``--write`` records the signatures."""
    argv = sys.argv[1:] if argv is None else argv
    report = warmup()
    if "--write" in argv:
        tmp = SIGNATURES_FILE + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(signatures(), fh, indent=1, sort_keys=True)
            fh.write("\n")
        os.replace(tmp, SIGNATURES_FILE)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main())
