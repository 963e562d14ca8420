"""kill -9, SIGINT and SIGTERM in the middle of long runs, and full disks; then the same
command again, which must finish what was cut short."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import core
import fixtures
import phases
import procs
import validate as V
from core import Case

HEART = fixtures.HEART


def _heart_vox(out, *extra):
    return HEART[:2] + ["-o", out] + HEART[2:] + list(extra)


def _seen(path_glob_parent, pattern, after=0.05):
    """ready(): a file matching ``pattern`` has existed for ``after`` seconds."""
    state = {}

    def ready():
        if list(Path(path_glob_parent).glob(pattern)):
            state.setdefault("t", time.monotonic())
            return time.monotonic() - state["t"] >= after
        return False
    return ready


# -- what an interrupted run may leave, and what the finished one must be

def _final(paths):
    """Files at final names (a writer's hidden temporaries are not outputs)."""
    return sorted(p for p in paths if not p.name.startswith(".") and ".tmp" not in p.name)

def store_state(path):
    def inspect(r1):
        p = Path(path)
        if p.exists() and core.is_store(p):
            bad = core.store_sound(p, p.parent)
            return ("wrong", f"the store left behind fails igavox check: {bad}") if bad else None
        return None
    return inspect


def same_store(path, ref_name):
    def final(r2):
        bad = core.store_sound(path, Path(path).parent)
        if bad:
            return "wrong", f"fails igavox check: {bad}"
        a, b = V.read_store(path), V.read_store(Path(ref_name))
        if not all(a["done"]):
            return "wrong", "frames still not done"
        for name in b["arrays"]:
            d = V.same(a["arrays"][name], b["arrays"][name], name)
            if d:
                return "wrong", f"differs from an uninterrupted run: {d}"
        return None
    return final


def export_final(fmt, base, store):
    def final(r2):
        s = V.read_store(store)
        fr = list(range(len(s["done"])))
        b = Path(base)
        bad = {"vti": lambda: V.vti(b, s, fr), "vtkhdf": lambda: V.vtkhdf(b, s, fr),
               "nrrd": lambda: V.nrrd(b, s, fr), "raw": lambda: V.raw(b, s, fr)}[fmt]()
        folder = b if fmt in ("vti", "nrrd") else b.parent
        bad = bad or (folder.is_dir() and V.no_partial(folder))
        return ("wrong", bad) if bad else None
    return final


def export_left(fmt, base, store):
    """Files at their final names after a cut: each complete, or absent."""
    def inspect(r1):
        b = Path(base)
        s = V.read_store(store)
        if fmt == "vti":
            vtk = V._quiet_vtk()
            for f in _final((b.parent / b.name).glob("*.vti")):
                r = vtk.vtkXMLImageDataReader()
                r.SetFileName(str(f))
                r.Update()
                if r.GetOutput().GetNumberOfCells() != int(__import__("numpy").prod(s["shape"][1:])):
                    return "wrong", f"left a broken {f.name} at its final name"
            pvd = Path(str(b) + ".pvd")
            if pvd.is_file():
                try:
                    __import__("xml.etree.ElementTree").etree.ElementTree.parse(pvd)
                except Exception:
                    return "wrong", f"left a broken {pvd.name}"
        elif fmt == "vtkhdf" and b.is_file():
            import h5py
            try:
                with h5py.File(b, "r") as h:
                    n = len(h["VTKHDF/Steps/Values"][()])
            except Exception as exc:
                return "wrong", f"left {b.name} that h5py cannot read ({type(exc).__name__})"
            if n and V.vtkhdf(b, s, list(range(n))):
                return "wrong", f"left {b.name} at its final name claiming {n} steps, " + \
                    V.vtkhdf(b, s, list(range(n)))
        elif fmt == "nrrd":
            import nrrd
            for f in _final(b.glob("*.nrrd")):
                try:
                    nrrd.read(str(f))
                except Exception:
                    return "wrong", f"left a broken {f.name} at its final name"
        elif fmt == "raw":
            j = Path(str(b) + ".json")
            if j.is_file():
                return ("wrong", "left " + j.name + " next to incomplete data") \
                    if V.raw(b, s, list(range(len(s["done"])))) else None
        return None
    return inspect


def picture_left(kind, out, n):
    def inspect(r1):
        p = Path(out)
        if kind == "dir":
            for f in _final(p.glob("*.png")):
                bad = V.png(f)
                if bad:
                    return "wrong", f"left a broken {f.name}"
            return None
        if p.is_file():
            bad = V.mp4(p, n) if kind == "mp4" else V.gif(p, n) if kind == "gif" else V.png(p)
            if bad:
                return "wrong", f"left an incomplete {p.name} at its final name: {bad}"
        return None
    return inspect


def picture_final(kind, out, n, ref=None):
    def final(r2):
        p = Path(out)
        bad = V.folder(p, n) if kind == "dir" else V.mp4(p, n) if kind == "mp4" else \
            V.gif(p, n) if kind == "gif" else V.png(p)
        if bad:
            return "wrong", bad
        if kind == "dir":
            bad = V.no_partial(p)
            if bad:
                return "wrong", f"{p.name}/: {bad} (a broken *.png beside the frames)"
        if ref and kind == "dir":
            for f in sorted(Path(ref).glob("*.png")):
                if (p / f.name).read_bytes() != f.read_bytes():
                    return "wrong", f"{f.name} differs from an uninterrupted render"
        return None
    return final


def igv_left(out):
    def inspect(r1):
        p = Path(out)
        if p.is_file():
            bad = V.igv(p)
            return ("wrong", f"left a broken {p.name} at its final name: {bad}") if bad else None
        return None
    return inspect


def igv_final(out):
    return lambda r2: (("wrong", V.igv(Path(out))) if V.igv(Path(out)) else None)


def mesh_final(out, n):
    return lambda r2: (("wrong", V.mesh(Path(out), n)) if V.mesh(Path(out), n) else None)


def mesh_left(out, n):
    def inspect(r1):
        p = Path(out)
        if p.is_file():
            bad = V.mesh(p, n)
            return ("wrong", f"left an incomplete {p.name}: {bad}") if bad else None
        return None
    return inspect


def field_final(store, name):
    def final(r2):
        bad = core.store_sound(store, Path(store).parent)
        if bad:
            return "wrong", f"fails igavox check: {bad}"
        s = V.read_store(store)
        return None if name in s["arrays"] else ("wrong", f"no field {name} after the rerun")
    return final


def sig_case(id_, argv, sig, ready, inspect, final, setup=None, env=None, whole=False):
    """``whole``: a command that is not resumable (it writes one file at the end): a rerun
    may then refuse because the complete output exists."""
    what = {signal.SIGKILL: "kill -9", signal.SIGINT: "SIGINT (Ctrl-C)",
            signal.SIGTERM: "SIGTERM"}[sig]

    def run(ctx, case, cwd):
        r = lambda: procs.interrupt(argv, cwd, sig, ready=ready(cwd), at=30, env=env)
        return phases.run(case, cwd, r, inspect(cwd), argv, final(ctx, cwd),
                          "sigint" if sig == signal.SIGINT else "kill", what, env,
                          exists_ok=whole)
    return Case(id_, "signals", argv, "ok", 150, setup=setup, custom=run)


def signal_cases(ctx) -> list[Case]:
    hz = ctx.f("heart.zarr")
    K9, INT, TERM = signal.SIGKILL, signal.SIGINT, signal.SIGTERM
    c = []
    for sig, tag in ((K9, "kill9"), (INT, "sigint"), (TERM, "sigterm")):
        c.append(sig_case(f"sig-voxelize-{tag}", _heart_vox("h.zarr"), sig,
                          lambda d: (lambda: procs.done_frames(d / "h.zarr") >= 3),
                          lambda d: store_state(d / "h.zarr"),
                          lambda ctx, d: same_store(d / "h.zarr", ctx.fx / "heart.zarr")))
    c.append(sig_case("sig-voxelize-batch-kill9", _heart_vox("h.zarr", "--mode", "batch"), K9,
                      lambda d: (lambda: procs.done_frames(d / "h.zarr") >= 3),
                      lambda d: store_state(d / "h.zarr"),
                      lambda ctx, d: same_store(d / "h.zarr", ctx.fx / "heart.zarr")))
    for fmt, sig, tag, ready in (
            ("vti", K9, "kill9", lambda d: (lambda: procs.count(d / "h", "*.vti") >= 3)),
            ("vti", INT, "sigint", lambda d: (lambda: procs.count(d / "h", "*.vti") >= 3)),
            ("nrrd", K9, "kill9", lambda d: (lambda: procs.count(d / "h", "*.nrrd") >= 6)),
            ("vtkhdf", K9, "kill9", lambda d: _seen(d, "h.vtkhdf*", 0.1)),
            ("vtkhdf", TERM, "sigterm", lambda d: _seen(d, "h.vtkhdf*", 0.1)),
            ("raw", K9, "kill9", lambda d: _seen(d, "h.*raw*", 0.03))):
        base = "h.vtkhdf" if fmt == "vtkhdf" else "h"
        c.append(sig_case(f"sig-export-{fmt}-{tag}",
                          ["export", hz, "--format", fmt, "-o", base, "--quiet"], sig, ready,
                          lambda d, f=fmt, b=base: export_left(f, d / b, hz),
                          lambda ctx, d, f=fmt, b=base: export_final(f, d / b, hz)))
    size = ["--size", "160x120"]
    c += [
        sig_case("sig-render-folder-kill9", ["render", hz, "-o", "fr/", *size, "--quiet"], K9,
                 lambda d: (lambda: procs.count(d / "fr", "*.png") >= 3),
                 lambda d: picture_left("dir", d / "fr", 24),
                 lambda ctx, d: picture_final("dir", d / "fr", 24, d / "ref"),
                 setup=lambda ctx, d: _pre(d, ["render", hz, "-o", "ref/", *size, "--quiet"])),
        sig_case("sig-render-mp4-kill9", ["render", hz, "-o", "h.mp4", *size, "--quiet"], K9,
                 lambda d: _seen(d, "h*mp4*", 0.15), lambda d: picture_left("mp4", d / "h.mp4", 24),
                 lambda ctx, d: picture_final("mp4", d / "h.mp4", 24)),
        sig_case("sig-render-gif-sigint", ["render", hz, "-o", "h.gif", *size, "--quiet"], INT,
                 lambda d: _seen(d, "h*gif*", 0.1), lambda d: picture_left("gif", d / "h.gif", 24),
                 lambda ctx, d: picture_final("gif", d / "h.gif", 24)),
        sig_case("sig-fields-add-kill9", ["fields", "add", "s.zarr", "demo:heart", "--field",
                                          "strain:i1"], K9,
                 lambda d: (lambda: "adding" in (d / "s.zarr" / "zarr.json").read_text()),
                 lambda d: store_state(d / "s.zarr"),
                 lambda ctx, d: field_final(d / "s.zarr", "strain_i1"),
                 setup=lambda ctx, d: ctx.copy("heartxi.zarr", d, "s.zarr") and None),
        sig_case("sig-convert-kill9", ["convert", "demo:heart", "-o", "h.igv"], K9,
                 lambda d: _seen(d, "h.igv?*", 0.1), lambda d: igv_left(d / "h.igv"),
                 lambda ctx, d: igv_final(d / "h.igv"), whole=True),
        sig_case("sig-export-mesh-kill9", ["export-mesh", "demo:heart", "-o", "m.vtkhdf",
                                           "--frames", "0:60", "--quiet"], K9,
                 lambda d: _seen(d, "m.vtkhdf?*", 0.2), lambda d: mesh_left(d / "m.vtkhdf", 60),
                 lambda ctx, d: mesh_final(d / "m.vtkhdf", 60), whole=True),
    ]
    return c


def _pre(d, argv):
    r = core.run_process(core.igavox_cmd(argv), d, timeout=120)
    if r.rc != 0:
        raise RuntimeError(f"preparing failed: {r.err[-300:]}")
