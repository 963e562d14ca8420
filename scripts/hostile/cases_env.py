"""File names that are not UTF-8, strict encodings, odd names; and writers side by side."""

from __future__ import annotations

import os
import time

import checks as K
import core
import fixtures
import procs
import validate as V
from cases_view import serve
from core import Case, Outcome, worst

NU = b"s\xff\xfe.zarr"          # a store whose name is not UTF-8
NM = b"m\xff.igv"
STRICT = {"PYTHONIOENCODING": "utf-8:strict", "LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0"}
ASCII = {"PYTHONIOENCODING": "ascii:strict", "LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0"}


def _cp(src, name):
    def setup(ctx, d):
        import shutil
        dst = os.path.join(os.fsencode(d), name)
        s = ctx.fx / src
        if s.is_dir():
            shutil.copytree(os.fsencode(s), dst)
        else:
            shutil.copy2(os.fsencode(s), dst)
    return setup


def encoding_cases(ctx) -> list[Case]:
    G = "names & encodings"
    c = []
    for tag, env in (("", None), ("-strict", STRICT)):
        c += [
            Case(f"enc-info{tag}", G, ["info", NM], setup=_cp("bar.igv", NM), env=env,
                 check=K.stdout_has("patches")),
            Case(f"enc-voxelize{tag}", G, ["voxelize", NM, "-r", "8", "--frames", "0:2", "-o",
                                           NU], setup=_cp("bar.igv", NM), env=env,
                 check=K.store(os.fsdecode(NU), 2)),
            Case(f"enc-check{tag}", G, ["check", NU], setup=_cp("bar.zarr", NU), env=env,
                 check=K.stdout_has("sound")),
            Case(f"enc-export{tag}", G, ["export", NU, "--format", "raw", "-o", b"o\xfe"],
                 setup=_cp("bar.zarr", NU), env=env,
                 check=K.export("raw", os.fsdecode(b"o\xfe"), "bar.zarr")),
            Case(f"enc-render{tag}", G, ["render", NU, "-o", b"p\xff.png", "--size", "48x36"],
                 setup=_cp("bar.zarr", NU), env=env,
                 check=K.render("png", os.fsdecode(b"p\xff.png"), 1, (48, 36))),
            Case(f"enc-convert{tag}", G, ["convert", NM, "-o", b"c\xfe.igv"],
                 setup=_cp("bar.igv", NM), env=env, check=K.igv(os.fsdecode(b"c\xfe.igv"), 8)),
            Case(f"enc-demo{tag}", G, ["demo", "cube", "-o", b"d\xfe.igv"], env=env,
                 check=K.igv(os.fsdecode(b"d\xfe.igv"), 8)),
            Case(f"enc-export-mesh{tag}", G, ["export-mesh", NM, "-o", b"m\xfe.vtu", "--quiet"],
                 setup=_cp("bar.igv", NM), env=env, check=K.mesh(os.fsdecode(b"m\xfe.vtu"), 8)),
            Case(f"enc-fields{tag}", G, ["fields", "add", NU, "demo:twisted_bar", "--field",
                                         "position:y"], setup=_cp("bar.zarr", NU), env=env,
                 auto_guard=False,
                 check=K.store(os.fsdecode(NU), 4)),
            Case(f"enc-view{tag}", G, ["view", NU], setup=_cp("bar.zarr", NU), env=env,
                 custom=serve(NU, env=env)),
            Case(f"enc-missing{tag}", G, ["info", b"gone\xff.xml"], "error", env=env,
                 names=["gone"]),
        ]
    bar = ctx.f("bar.igv")
    c += [
        Case("enc-ascii-info", G, ["info", bar], "ok", env=ASCII, check=K.stdout_has("patches")),
        Case("enc-ascii-demo-json", G, ["demo", "cube", "--json"], "ok", env=ASCII,
             check=K.stdout_has(json_out=True)),
        Case("enc-ascii-voxelize", G, ["voxelize", bar, "-r", "8", "--frames", "0:2", "-o",
                                       "o.zarr"], "ok", env=ASCII, check=K.store("o.zarr", 2)),
        Case("enc-c-locale-info", G, ["info", bar], env={"LC_ALL": "C", "LANG": "C"},
             check=K.stdout_has("patches")),
        Case("enc-newline-name", G, ["voxelize", bar, "-r", "8", "--frames", "0:1", "-o",
                                     "a\nb.zarr", "--quiet"], check=K.store("a\nb.zarr", 1)),
        Case("enc-space-name", G, ["export", ctx.f("bar.zarr"), "--format", "vti", "-o",
                                   "my export", "--quiet"],
             check=K.export("vti", "my export", "bar.zarr")),
        Case("enc-unicode-name", G, ["render", ctx.f("bar.zarr"), "-o", "Ünïcødé ✓.gif",
                                     "--size", "48x36", "--quiet"], env=STRICT,
             check=K.render("gif", "Ünïcødé ✓.gif", 4, (48, 36))),
    ]
    return c


# -- writers side by side

def _vox(out, *extra):
    H = fixtures.HEART
    return H[:2] + ["-o", out] + H[2:] + list(extra)


def _judge_all(runs, allowed_refusal: str) -> Outcome | None:
    """A traceback or hang in any of the runs; a refusal that does not say why."""
    for r in runs:
        if r.timed_out:
            return Outcome("hang", "one of them did not finish", None, "", "", r.cmd)
        if core.has_traceback(r):
            return Outcome("traceback", core.traceback_summary(r.err), r.rc,
                           core.first_lines(r.err), "", r.cmd)
    for r in runs:
        if r.rc not in (0, None):
            msg = core.error_line(r.err)
            if allowed_refusal and not any(w in msg for w in allowed_refusal.split("|")):
                return Outcome("clear error", f"refusal does not say it is busy: {msg}", r.rc,
                               core.first_lines(r.err), msg, r.cmd, ["vague refusal"])
    return None


def conc(id_, argvs, delays, final, refusal="pid|lock|another|busy|writ", setup=None):
    def run(ctx, case, cwd):
        runs = procs.together(argvs, cwd, [d(cwd) if callable(d) else d for d in delays])
        cmd = "  &  ".join(r.cmd for r in runs)
        bad = _judge_all(runs, refusal)
        p = final(ctx, cwd, runs)
        outs = [bad] if bad else []
        if p:
            kind, text = p
            outs.append(Outcome("data lost" if kind == "lost" else "silent wrong", text,
                                None, "", "", cmd))
        if outs:
            o = worst(outs)
            o.cmd = cmd
            return o
        codes = ", ".join(str(r.rc) for r in runs)
        msgs = "; ".join(core.error_line(r.err) for r in runs if r.rc)
        return Outcome("ok", f"exit codes {codes}" + (f"; refusal: {msgs[:200]}" if msgs else ""),
                       None, "", msgs, cmd)
    return Case(id_, "concurrency", [], "ok", 150, setup=setup, custom=run)


def _store_final(name, ref="heart.zarr", field=None):
    def final(ctx, cwd, runs):
        p = cwd / name
        if not core.is_store(p):
            return "wrong", f"no store at {name} after both finished"
        bad = core.store_sound(p, cwd)
        if bad:
            return "lost", f"{name} fails igavox check: {bad}"
        s, r = V.read_store(p), V.read_store(ctx.fx / ref)
        if field and field not in s["arrays"] and all(x.rc == 0 for x in runs):
            return "wrong", f"both exited 0 but {name} has no {field}"
        if not all(s["done"]) and all(x.rc == 0 for x in runs):
            return "wrong", "both exited 0 but frames are not done"
        for a in r["arrays"]:
            if all(s["done"]):
                d = V.same(s["arrays"][a], r["arrays"][a], a)
                if d:
                    return "wrong", f"differs from one writer's store: {d}"
        return None
    return final


def _export_final(fmt, base):
    def final(ctx, cwd, runs):
        if not any(r.rc == 0 for r in runs):
            return "wrong", "neither export succeeded"
        s = V.read_store(ctx.fx / "heart.zarr")
        fr = list(range(len(s["done"])))
        b = cwd / base
        bad = V.vtkhdf(b, s, fr) if fmt == "vtkhdf" else V.vti(b, s, fr) if fmt == "vti" \
            else V.folder(b, 24)
        return ("wrong", bad) if bad else None
    return final


def _served_while_written(ctx, case, cwd):
    """The viewer on a store that voxelize is still writing: 409 for frames not yet done,
    then the new frames once they are."""
    from server import Server, judge
    import payloads as P
    p = procs.core.spawn(core.igavox_cmd(_vox("h.zarr")), cwd, out=open(cwd / ".v.out", "wb"),
                         err=open(cwd / ".v.err", "wb"))
    t0 = time.monotonic()
    while not (cwd / "h.zarr" / "zarr.json").exists() and time.monotonic() - t0 < 30:
        time.sleep(0.02)
    srv = Server("h.zarr", cwd)
    try:
        first = judge(srv, "GET /api/frame?field=strain_von_mises&t=23 while voxelize writes",
                      "error", "GET", "/api/frame?field=strain_von_mises&t=23")
        if first.outcome == "clear error" and first.rc == 409:
            first.outcome = "ok"          # the documented answer for a frame not written yet
        outs = [first]
        p.wait(120)
        time.sleep(1.5)
        st = lambda: V.read_store(cwd / "h.zarr")
        outs.append(judge(srv, "GET /api/labels?t=23 after voxelize finished", "ok", "GET",
                          "/api/labels?t=23", validate=P.labels(st, 23)))
        outs.append(judge(srv, "GET /api/meta after voxelize finished", "ok", "GET", "/api/meta",
                          validate=P.meta(st)))
        o = worst(outs)
        o.cmd = "igavox voxelize demo:heart ... -o h.zarr & igavox view h.zarr: " + o.cmd
        return o
    finally:
        srv.stop()
        core.kill_group(p.pid)


def _writing(name, frames=2):
    """A condition on the case folder: the store exists and has ``frames`` frames done."""
    return lambda cwd: (lambda: procs.done_frames(cwd / name) >= frames)


def concurrency_cases(ctx) -> list[Case]:
    hz = ctx.f("heart.zarr")
    cpxi = lambda ctx, d: ctx.copy("heartxi.zarr", d, "s.zarr") and None
    return [
        conc("conc-two-voxelize", [_vox("h.zarr"), _vox("h.zarr")], [0, 0.8],
             _store_final("h.zarr")),
        conc("conc-two-voxelize-wait", [_vox("h.zarr", "--wait"), _vox("h.zarr", "--wait")],
             [0, 0.8], _store_final("h.zarr"), refusal=""),
        conc("conc-two-voxelize-late", [_vox("h.zarr"), _vox("h.zarr")],
             [0, _writing("h.zarr")], _store_final("h.zarr")),
        conc("conc-voxelize-and-fields-add",
             [_vox("h.zarr", "--store-xi"),
              ["fields", "add", "h.zarr", "demo:heart", "--field", "strain:i1"]],
             [0, _writing("h.zarr")],
             _store_final("h.zarr", "heartxi.zarr"),
             refusal="pid|lock|another|busy|writ|done|pending|voxelized"),
        conc("conc-fields-add-twice",
             [["fields", "add", "s.zarr", "demo:heart", "--field", "strain:i1"],
              ["fields", "add", "s.zarr", "demo:heart", "--field", "strain:i2"]], [0, 0.3],
             _store_final("s.zarr", "heartxi.zarr"), setup=cpxi),
        conc("conc-repair-during-voxelize", [_vox("h.zarr"), ["check", "h.zarr", "--repair"]],
             [0, _writing("h.zarr")], _store_final("h.zarr")),
        conc("conc-export-during-voxelize", [_vox("h.zarr"), ["export", "h.zarr", "--format",
                                                              "vtkhdf", "-o", "e.vtkhdf",
                                                              "--quiet"]],
             [0, _writing("h.zarr")], _partial_export,
             refusal="not|written|pending|voxelized|done"),
        conc("conc-two-exports-vtkhdf",
             [["export", hz, "--format", "vtkhdf", "-o", "e.vtkhdf", "--quiet"]] * 2, [0, 0.05],
             _export_final("vtkhdf", "e.vtkhdf")),
        conc("conc-two-exports-vti", [["export", hz, "--format", "vti", "-o", "e", "--quiet"]] * 2,
             [0, 0.05], _export_final("vti", "e")),
        conc("conc-two-renders-folder", [["render", hz, "-o", "fr/", "--size", "96x72",
                                          "--quiet"]] * 2, [0, 0.05],
             _export_final("folder", "fr")),
        Case("conc-view-while-voxelize", "concurrency", [], "ok", 150,
             custom=_served_while_written),
    ]


def _partial_export(ctx, cwd, runs):
    e = cwd / "e.vtkhdf"
    if runs[1].rc == 0 and e.is_file():
        s = V.read_store(cwd / "h.zarr")
        import h5py
        with h5py.File(e, "r") as h:
            n = len(h["VTKHDF/Steps/Values"][()])
        bad = V.vtkhdf(e, s, list(range(n)))
        if bad:
            return "wrong", f"exported while frames were pending: {bad}"
    return _store_final("h.zarr")(ctx, cwd, runs)
