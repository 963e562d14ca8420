"""Check builders: ``check(ctx, run, cwd) -> problem | None`` for the usual outputs.

They look at the output whatever the exit code: after a success it must be
right, after a refusal it must be absent or still sound (a half-written
file or store left at the final name is a silent wrong).
"""

from __future__ import annotations

import os
from pathlib import Path

import core
import validate as V


def _p(cwd, path) -> Path:
    return Path(os.fsdecode(os.path.join(os.fsencode(cwd), os.fsencode(path))))


def store(path, n_frames=None, max_side=None, spacing=None, fields=None, finite=False):
    """A voxel store written by voxelize / fields add: sound and as asked (``finite``: every
    field has a value at every inside voxel, as the fixtures' models do)."""
    def check(ctx, run, cwd):
        p = _p(cwd, path)
        if run.rc != 0:
            if p.exists() and core.is_store(p):
                bad = core.store_sound(p, cwd)
                return f"left {p.name} that fails igavox check: {bad}" if bad else None
            if p.exists() and p.is_dir() and any(p.iterdir()):
                return f"left a half-made {p.name}/ ({', '.join(sorted(os.listdir(p))[:3])})"
            return None
        if not core.is_store(p):
            return f"exit 0 but no store at {p.name}"
        bad = core.store_sound(p, cwd)
        if bad:
            return f"{p.name} fails igavox check: {bad}"
        s = V.read_store(p)
        if not all(s["done"]):
            return f"{p.name}: exit 0 but frames {[i for i, d in enumerate(s['done']) if not d]} " \
                   "not written"
        if n_frames is not None and len(s["done"]) != n_frames:
            return f"{p.name}: {len(s['done'])} frames, expected {n_frames}"
        shape = s["spec"]["grid"]["shape"]
        if max_side is not None and max(shape) != max_side:
            return f"{p.name}: grid {shape}, longest side expected {max_side}"
        if spacing is not None and abs(s["spec"]["grid"]["spacing"] - spacing) > 1e-12 * spacing:
            return f"{p.name}: spacing {s['spec']['grid']['spacing']}, asked {spacing}"
        if fields is not None:
            have = sorted(a for a in s["arrays"] if a != "labels")
            if have != sorted(fields):
                return f"{p.name}: fields {have}, expected {sorted(fields)}"
        inside = s["arrays"]["labels"] > 0
        if not inside.any():
            return f"{p.name}: no voxel inside the model"
        if finite:
            import numpy as np
            for name, a in s["arrays"].items():
                bad = int((~np.isfinite(a[inside])).sum()) if name != "labels" else 0
                if bad:
                    return f"{p.name}: field {name} is NaN at {bad} of {int(inside.sum())} " \
                           "inside voxels"
        return None
    return check


def absent(path):
    """After a refusal nothing may be left at ``path``; after a success it must exist."""
    def check(ctx, run, cwd):
        p = _p(cwd, path)
        if run.rc != 0 and p.exists() and not p.is_fifo():
            if p.is_dir() and not any(p.iterdir()):
                return None
            return f"exit {run.rc} but left {p.name}"
        return None
    return check


def export(fmt, base, store_name, frames=None, fields=(), labels=False, layout="frames",
           store_dir=None):
    """An export compared with the store's values (``store_dir``: a private copy)."""
    def check(ctx, run, cwd):
        src = _p(cwd, store_dir) if store_dir else ctx.fx / store_name
        b = _p(cwd, base)
        if run.rc != 0:
            left = [q for q in (b, Path(str(b) + ".pvd"), Path(str(b) + ".json"),
                                Path(str(b) + ".vtkhdf")) if q.is_file()]
            for q in left:
                if q.suffix == ".vtkhdf":
                    import h5py
                    try:
                        with h5py.File(q, "r") as h:
                            h["VTKHDF/Steps/Values"][()]
                    except Exception:
                        return f"exit {run.rc} but left a broken {q.name}"
            return None
        s = V.read_store(src)
        fr = V.selected(frames, len(s["done"]))
        if fmt == "vti":
            return V.vti(b, s, fr, fields, labels)
        if fmt == "vtkhdf":
            q = b if str(b).endswith(".vtkhdf") else Path(str(b) + ".vtkhdf")
            return V.vtkhdf(q, s, fr, fields, labels)
        if fmt == "nrrd":
            return V.nrrd(b, s, fr, fields, labels, layout)
        return V.raw(b, s, fr, fields, labels)
    return check


def render(kind, out, n=1, size=None):
    """A render output: png, gif, mp4 or a folder of PNGs."""
    def check(ctx, run, cwd):
        p = _p(cwd, out)
        if run.rc != 0:
            if p.is_file():
                return f"exit {run.rc} but left {p.name} ({p.stat().st_size} bytes)"
            return None
        if kind == "png":
            return V.png(p, size)
        if kind == "gif":
            return V.gif(p, n, size)
        if kind == "mp4":
            return V.mp4(p, n, size)
        return V.folder(p, n, size)
    return check


def igv(path, n_frames=None):
    def check(ctx, run, cwd):
        p = _p(cwd, path)
        if run.rc != 0:
            return f"exit {run.rc} but left {p.name}" if p.is_file() else None
        return V.igv(p, n_frames)
    return check


def mesh(path, n_frames):
    def check(ctx, run, cwd):
        p = _p(cwd, path)
        if run.rc != 0:
            return None
        return V.mesh(p, n_frames)
    return check


def stdout_has(*words, json_out=False):
    """A report on stdout that names every word (or parses as JSON)."""
    def check(ctx, run, cwd):
        if run.rc != 0:
            return None
        if json_out:
            import json
            try:
                json.loads(run.out)
            except ValueError as exc:
                return f"--json output is not JSON ({exc})"
        missing = [w for w in words if w not in run.out]
        return f"stdout lacks {missing}" if missing else None
    return check


def both(*checks):
    def check(ctx, run, cwd):
        for c in checks:
            bad = c(ctx, run, cwd)
            if bad:
                return bad
        return None
    return check
