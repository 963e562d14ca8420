"""Reading commands on hostile model files, and info / convert / demo / export-mesh / warmup options."""

from __future__ import annotations

import checks as K
import models
from core import Case

# variants that are valid models (must work) or may go either way (an output
# must then be right); every other variant must be refused
VALID = {"non-utf8-name"}
EITHER = {"folded-patch", "coefs-degenerate", "coefs-1e308", "igv-field-nan", "par-dim-2"}
# a FIFO or a device may block a reader for ever: a short timeout says hang sooner
SHORT = {"fifo": 10, "dev-zero": 20, "sparse-1g-xml": 30, "sparse-xml-head": 30}
# info reads every variant; the other readers share its loader, so they get a subset
# (voxelize the larger one: it also builds a grid from what was read)
VOXELIZE = ["empty-xml", "binary-igv", "xml-cut-90", "igv-cut-half", "fifo", "folder",
            "dev-zero", "non-utf8-name", "knots-decreasing", "coefs-nan", "coefs-inf",
            "coefs-1e308", "coefs-degenerate", "weights-zero", "weights-neg", "billion-laughs",
            "igv-points-nan", "igv-version-99", "igv-times-backwards", "igv-field-nan",
            "folded-patch", "knots-unclamped", "par-dim-2", "geo-dim-2", "ex2-nan"]
SUBSET = ["empty-xml", "igv-cut-half", "fifo", "dev-zero", "non-utf8-name", "coefs-nan",
          "igv-points-nan", "folded-patch"]


def _expect(name):
    return "ok" if name in VALID else "any" if name in EITHER else "error"


def _maker(make):
    return lambda ctx, d: {"model": make(ctx, d)}


def _xxe_check(ctx, run, cwd):
    try:
        host = open("/etc/hostname").read().strip()
    except OSError:
        return None
    if host and host in run.out + run.err:
        return "the external entity file:///etc/hostname was read into the output"
    return None


def variant_cases(have_cmiss: bool) -> list[Case]:
    out = []
    variants = dict(models.VARIANTS)
    variants.update(models.cmiss_variants(have_cmiss))
    for name, (make, word) in variants.items():
        exp = _expect(name)
        t = SHORT.get(name, 60)
        extra = _xxe_check if name == "xxe" else None
        out.append(Case(f"info-{name}", "model files", ["info", "@model"], exp, t,
                        setup=_maker(make), names=[word, "m."], check=extra))
        if name in VOXELIZE:
            out.append(Case(f"voxelize-{name}", "model files",
                            ["voxelize", "@model", "-r", "8", "-o", "out.zarr", "--quiet"], exp,
                            t, setup=_maker(make), names=[word, "m."],
                            check=K.store("out.zarr")))
        if name in SUBSET:
            out.append(Case(f"convert-{name}", "model files",
                            ["convert", "@model", "-o", "out.igv"], exp, t,
                            setup=_maker(make), names=[word, "m."], check=K.igv("out.igv")))
            out.append(Case(f"export-mesh-{name}", "model files",
                            ["export-mesh", "@model", "-o", "out.vtu", "--quiet"], exp, t,
                            setup=_maker(make), names=[word, "m."],
                            check=K.mesh("out.vtu", 1) if exp == "ok" else None))
    return out


def option_cases(ctx) -> list[Case]:
    bar, cube = ctx.f("bar.igv"), ctx.f("cube.igv")
    G = "info options"
    c = []
    for v in ("0", "3", "-1", "1e200", "1e-300", "nan", "inf", "99999999999999999999", "2.5"):
        exp = "ok" if v in ("0", "3") else "error"
        c.append(Case(f"info-jacobian-order-{v}", G, ["info", bar, "--jacobian-order", v], exp,
                      names=["--jacobian-order"], check=K.stdout_has("patches")))
    c += [
        Case("info-json", G, ["info", bar, "--json"], check=K.stdout_has(json_out=True)),
        Case("info-certify-all", G, ["info", bar, "--certify", "all"],
             check=K.stdout_has("folded")),
        Case("info-certify-bogus", G, ["info", bar, "--certify", "bogus"], "error",
             names=["--certify"]),
        Case("info-format-bogus", G, ["info", bar, "--format", "bogus"], "error",
             names=["bogus", "--format"]),
        Case("info-format-mismatch", G, ["info", bar, "--format", "gismo"], "error",
             names=["bar.igv"]),
        Case("info-option-bad", G, ["info", bar, "--option", "novalue"], "error",
             names=["--option"]),
        Case("info-option-unknown", G, ["info", bar, "--option", "nonsense=1"], "error",
             names=["nonsense"]),
        Case("info-field-files-bad", G, ["info", bar, "--field-files", "garbage"], "error",
             names=["--field-files"]),
        Case("info-field-files-on-demo", G, ["info", "demo:cube", "--field-files", "p=x*.xml"],
             "error", names=["--field-files"]),
        Case("info-glob-nothing", G, ["info", "nothing_*.xml"], "error", names=["nothing_"]),
        Case("info-demo-unknown", G, ["info", "demo:nosuch"], "error", names=["nosuch"]),
        Case("info-demo-empty", G, ["info", "demo:"], "error", names=["demo"]),
        Case("info-series-mixed", G, ["info", "--series", bar, cube], "error",
             names=["bar.igv", "cube.igv", "series"]),
        Case("info-two-models", G, ["info", bar, cube], check=K.stdout_has("bar.igv", "cube.igv")),
        Case("info-no-args", G, ["info"], "error", names=["MODEL"]),
        Case("info-stdout-full", G, ["info", bar], "error", stdin=None,
             prefix=["-c", "import os,sys,runpy; fd=os.open('/dev/full',os.O_WRONLY); "
                           "os.dup2(fd,1); sys.argv=['igavox']+sys.argv[1:]; "
                           "runpy.run_module('igavox',run_name='__main__')", "info", bar],
             note="stdout is /dev/full", names=["stdout", "space"]),
    ]
    c += _convert(ctx) + _demo(ctx) + _mesh(ctx) + _warmup(ctx)
    return c


def _convert(ctx):
    bar = ctx.f("bar.igv")
    G = "convert"
    return [
        Case("convert-ok", G, ["convert", bar, "-o", "b.igv"], check=K.igv("b.igv", 8)),
        Case("convert-xml-ok", G, ["convert", ctx.f("one.xml"), "-o", "o.igv"],
             check=K.igv("o.igv", 1)),
        Case("convert-onto-input", G, ["convert", "b.igv", "-o", "b.igv", "--overwrite"], "error",
             setup=lambda ctx, d: ctx.copy("bar.igv", d, "b.igv") and None, names=["b.igv"]),
        Case("convert-onto-text-file", G, ["convert", bar, "-o", "notes.txt", "--overwrite"],
             "error", setup=lambda ctx, d: (d / "notes.txt").write_text("keep me\n") and None,
             guard=["notes.txt"], names=["notes.txt"]),
        Case("convert-onto-store", G, ["convert", bar, "-o", "s.zarr", "--overwrite"], "error",
             setup=lambda ctx, d: ctx.copy("cube.zarr", d, "s.zarr") and None,
             guard=["s.zarr"], names=["s.zarr"]),
        Case("convert-exists-no-overwrite", G, ["convert", bar, "-o", "b.igv"], "error",
             setup=lambda ctx, d: ctx.copy("cube.igv", d, "b.igv") and None, guard=["b.igv"],
             names=["b.igv", "--overwrite"]),
        Case("convert-missing-folder", G, ["convert", bar, "-o", "no/such/b.igv"], "any",
             check=K.igv("no/such/b.igv", 8), names=["no/such"]),
        Case("convert-under-proc", G, ["convert", bar, "-o", "/proc/igavox-b.igv"], "error",
             names=["/proc"]),
        Case("convert-file-as-folder", G, ["convert", bar, "-o", "afile/b.igv"], "error",
             setup=lambda ctx, d: (d / "afile").write_text("x") and None, names=["afile"]),
        Case("convert-output-folder", G, ["convert", bar, "-o", "adir"], "error",
             setup=lambda ctx, d: (d / "adir").mkdir(), names=["adir"]),
        Case("convert-compression-bogus", G, ["convert", bar, "-o", "b.igv", "--compression",
                                              "zip"], "error", names=["--compression"]),
        Case("convert-efbig", G, ["convert", "demo:heart", "-o", "h.igv"], "error", fsize=1 << 20,
             check=K.absent("h.igv"), names=["h.igv"]),
    ]


def _demo(ctx):
    G = "demo"
    return [
        Case("demo-cube-print", G, ["demo", "cube"], check=K.stdout_has("patches")),
        Case("demo-cube-save", G, ["demo", "cube", "-o", "c.igv"], check=K.igv("c.igv", 8)),
        Case("demo-gzip", G, ["demo", "torus_section", "-o", "t.igv", "--compression", "gzip"],
             check=K.igv("t.igv")),
        Case("demo-none", G, ["demo", "cylinder_shell", "-o", "t.igv", "--compression", "none"],
             check=K.igv("t.igv")),
        Case("demo-json", G, ["demo", "cube", "--json"], check=K.stdout_has(json_out=True)),
        Case("demo-unknown", G, ["demo", "nosuch"], "error", names=["nosuch"]),
        Case("demo-empty-name", G, ["demo", ""], "error", names=["demo"]),
        Case("demo-overwrite-text", G, ["demo", "cube", "-o", "n.txt", "--overwrite"], "error",
             setup=lambda ctx, d: (d / "n.txt").write_text("keep\n") and None, guard=["n.txt"],
             names=["n.txt"]),
        Case("demo-exists", G, ["demo", "cube", "-o", "c.igv"], "error",
             setup=lambda ctx, d: ctx.copy("bar.igv", d, "c.igv") and None, guard=["c.igv"],
             names=["c.igv", "--overwrite"]),
        Case("demo-to-folder", G, ["demo", "cube", "-o", "d"], "error",
             setup=lambda ctx, d: (d / "d").mkdir(), names=["d"]),
        Case("demo-under-proc", G, ["demo", "cube", "-o", "/proc/c.igv"], "error",
             names=["/proc"]),
        Case("demo-efbig", G, ["demo", "heart", "-o", "h.igv"], "error", fsize=1 << 20,
             check=K.absent("h.igv"), names=["h.igv"]),
        Case("demo-home-unwritable", G, ["demo", "heart", "--json"], "any",
             env={"HOME": "/proc/nohome", "XDG_CACHE_HOME": None,
                  "NUMBA_CACHE_DIR": str(_numba_cache())}, timeout=120,
             check=K.stdout_has(json_out=True), names=["cache"]),
        Case("demo-cap", G, ["demo", "cap", "-o", "cap.igv"], "any", timeout=120,
             check=K.igv("cap.igv"), names=["cap"]),
    ]


def _numba_cache():
    import glob
    import os
    found = sorted(glob.glob(os.path.expanduser("~/.cache/igavox/numba-*")))
    return found[-1] if found else os.path.expanduser("~/.cache/igavox")


def _mesh(ctx):
    bar = ctx.f("bar.igv")
    G = "export-mesh"
    c = [
        Case("mesh-vtu", G, ["export-mesh", bar, "-o", "m.vtu", "--quiet"],
             check=K.mesh("m.vtu", 8)),
        Case("mesh-vtkhdf", G, ["export-mesh", bar, "-o", "m.vtkhdf", "--quiet"],
             check=K.mesh("m.vtkhdf", 8)),
        Case("mesh-frames", G, ["export-mesh", bar, "-o", "m.vtu", "--frames", "2:5", "--quiet"],
             check=K.mesh("m.vtu", 3)),
        Case("mesh-demo-heart", G, ["export-mesh", "demo:heart", "-o", "h.vtkhdf", "--frames",
                                    "0:2", "--quiet"], check=K.mesh("h.vtkhdf", 2)),
        Case("mesh-bad-extension", G, ["export-mesh", bar, "-o", "m.txt"], "error",
             names=["m.txt"]),
        Case("mesh-onto-input", G, ["export-mesh", "b.igv", "-o", "b.igv", "--overwrite"],
             "error", setup=lambda ctx, d: ctx.copy("bar.igv", d, "b.igv") and None,
             names=["b.igv"]),
        Case("mesh-onto-store-dir", G, ["export-mesh", bar, "-o", "s.zarr/m.vtu", "--quiet"],
             "error", setup=lambda ctx, d: ctx.copy("cube.zarr", d, "s.zarr") and None,
             guard=["s.zarr"], names=["s.zarr"]),
        Case("mesh-under-proc", G, ["export-mesh", bar, "-o", "/proc/m.vtkhdf"], "error",
             names=["/proc"]),
        Case("mesh-missing-folder", G, ["export-mesh", bar, "-o", "no/m.vtkhdf", "--quiet"],
             "any", check=K.mesh("no/m.vtkhdf", 8), names=["no/"]),
        Case("mesh-efbig", G, ["export-mesh", "demo:heart", "-o", "h.vtkhdf", "--frames", "0:20",
                               "--quiet"], "error", fsize=1 << 20, check=K.absent("h.vtkhdf"),
             names=["h.vtkhdf"]),
    ]
    for fr in ("::-1", "5:2", "0:0", "1:2:0", "x", "9:10", "-100:"):
        c.append(Case(f"mesh-frames-{fr}", G, ["export-mesh", bar, "-o", "m.vtu", "--frames",
                                                fr, "--quiet"], "error", names=["--frames"]))
    return c


def _warmup(ctx):
    G = "warmup"
    return [
        Case("warmup-json", G, ["warmup", "--json", "--quiet"], timeout=240,
             check=K.stdout_has(json_out=True)),
        Case("warmup-bogus-option", G, ["warmup", "--bogus"], "error", names=["--bogus"]),
        Case("warmup-stdout-closed", G, ["warmup", "--json", "--quiet"], "any", timeout=240,
             prefix=["-c", "import os,sys,runpy; os.close(1); sys.argv=['igavox']+sys.argv[1:];"
                           " runpy.run_module('igavox',run_name='__main__')",
                     "warmup", "--json", "--quiet"], note="stdout closed"),
    ]
