"""render to every kind of output, its numeric options at their extremes, hostile view files."""

from __future__ import annotations

import checks as K
import viewspecs
from core import Case

SIZE = ("48", "36")


def _r(ctx, out, *opts, size=True, store="bar.zarr"):
    a = ["render", ctx.f(store), "-o", out, "--quiet"]
    if size:
        a += ["--size", "x".join(SIZE)]
    return a + list(opts)


def render_cases(ctx) -> list[Case]:
    G = "render"
    sz = (48, 36)
    n = 4
    c = [
        Case("render-png", G, _r(ctx, "o.png"), check=K.render("png", "o.png", 1, sz)),
        Case("render-gif", G, _r(ctx, "o.gif"), check=K.render("gif", "o.gif", n, sz)),
        Case("render-mp4", G, _r(ctx, "o.mp4"), check=K.render("mp4", "o.mp4", n, sz)),
        Case("render-folder", G, _r(ctx, "frames/"), check=K.render("dir", "frames", n, sz)),
        Case("render-folder-resume", G, _r(ctx, "frames/"),
             setup=lambda ctx, d: _pre(d, _r(ctx, "frames/", "--frames", "0:2")),
             check=K.render("dir", "frames", n, sz)),
        Case("render-folder-other-view", G, _r(ctx, "frames/", "--field", "height"), "error",
             setup=lambda ctx, d: _pre(d, _r(ctx, "frames/")), names=["--overwrite"]),
        Case("render-folder-other-view-overwrite", G,
             _r(ctx, "frames/", "--field", "height", "--overwrite"),
             setup=lambda ctx, d: _pre(d, _r(ctx, "frames/")),
             check=K.render("dir", "frames", n, sz)),
        Case("render-png-frame-2", G, _r(ctx, "o.png", "--frames", "2"),
             check=K.render("png", "o.png", 1, sz)),
        Case("render-png-many-frames", G, _r(ctx, "o.png", "--frames", "1:3"), "error",
             names=["--frames", "o.png"]),
        Case("render-field-height", G, _r(ctx, "o.png", "--field", "height"),
             check=K.render("png", "o.png", 1, sz)),
        Case("render-field-unknown", G, _r(ctx, "o.png", "--field", "nosuch"), "error",
             names=["nosuch"]),
        Case("render-field-labels", G, _r(ctx, "o.png", "--field", "labels"), "any",
             check=K.render("png", "o.png", 1, sz), names=["labels"]),
        Case("render-mp4-odd-size", G, _r(ctx, "o.mp4", size=False) + ["--size", "33x25"], "any",
             check=K.render("mp4", "o.mp4", n, (33, 25)), names=["33x25", "even"]),
        Case("render-gif-one-frame", G, _r(ctx, "o.gif", "--frames", "0"),
             check=K.render("gif", "o.gif", 1, sz)),
        Case("render-mp4-one-frame", G, _r(ctx, "o.mp4", "--frames", "0"),
             check=K.render("mp4", "o.mp4", 1, sz)),
        Case("render-png-fps", G, _r(ctx, "o.png", "--fps", "5"), "error", names=["--fps"]),
        Case("render-png-overwrite", G, _r(ctx, "o.png", "--overwrite"), "any",
             check=K.render("png", "o.png", 1, sz)),
        Case("render-ext-jpg", G, _r(ctx, "o.jpg"), "error", names=["o.jpg"]),
        # a name without a suffix is taken as a folder of frames (DIR/ without the slash)
        Case("render-ext-none", G, _r(ctx, "out"), "any", check=K.render("dir", "out", n, sz),
             names=["out"]),
        Case("render-ext-upper", G, _r(ctx, "O.PNG"), "any", check=K.render("png", "O.PNG", 1, sz),
             names=["O.PNG"]),
        Case("render-missing-folder", G, _r(ctx, "no/such/o.png"), "any",
             check=K.render("png", "no/such/o.png", 1, sz), names=["no/such"]),
        Case("render-under-proc", G, _r(ctx, "/proc/o.png"), "error", names=["/proc"]),
        Case("render-file-as-folder", G, _r(ctx, "afile/o.png"), "error",
             setup=lambda ctx, d: (d / "afile").write_text("x") and None, guard=["afile"],
             names=["afile"]),
        Case("render-inside-store", G, ["render", "s.zarr", "-o", "s.zarr/o.png", "--size",
                                        "48x36", "--quiet"], "error",
             setup=lambda ctx, d: ctx.copy("bar.zarr", d, "s.zarr") and None, names=["s.zarr"]),
        Case("render-folder-is-store", G, ["render", "s.zarr", "-o", "s.zarr/", "--size",
                                           "48x36", "--quiet"], "error",
             setup=lambda ctx, d: ctx.copy("bar.zarr", d, "s.zarr") and None, names=["s.zarr"]),
        Case("render-onto-text-file", G, _r(ctx, "notes.png"), "any",
             setup=lambda ctx, d: (d / "notes.png").write_text("keep\n") and None,
             check=K.render("png", "notes.png", 1, sz)),
        Case("render-mp4-efbig", G, _r(ctx, "o.mp4"), "error", fsize=2000,
             check=K.render("mp4", "o.mp4", n, sz), names=["o.mp4"]),
        Case("render-png-efbig", G, _r(ctx, "o.png", size=False) + ["--size", "400x300"],
             "error", fsize=2000, check=K.render("png", "o.png", 1, (400, 300)),
             names=["o.png"]),
        Case("render-store-missing", G, ["render", "nothere.zarr", "-o", "o.png"], "error",
             names=["nothere.zarr"]),
        Case("render-view-missing", G, _r(ctx, "o.png", "--view", "nothere.json"), "error",
             names=["nothere.json"]),
        Case("render-view-fifo", G, _r(ctx, "o.png", "--view", "v.json"), "error", timeout=10,
             setup=lambda ctx, d: __import__("os").mkfifo(d / "v.json"), names=["v.json"]),
        Case("render-view-dev-zero", G, _r(ctx, "o.png", "--view", "/dev/zero"), "error",
             timeout=20, names=["/dev/zero"]),
        Case("render-view-folder", G, _r(ctx, "o.png", "--view", "vd"), "error",
             setup=lambda ctx, d: (d / "vd").mkdir(), names=["vd"]),
    ]
    for v in ("0x0", "-1x5", "1x1", "100000x100000", "1e200x1", "nanxnan", "64", "x48",
              "64x48x3", "16385x16", "16384x1", "99999999999999999999x1", "48X36", "4.5x3"):
        exp = "ok" if v in ("1x1", "16384x1") else "any" if v in (" 48x36", "48X36") else "error"
        c.append(Case(f"render-size-{v.strip() or 'blank'}", G,
                      _r(ctx, "o.png", size=False) + ["--size", v], exp, timeout=60,
                      check=K.render("png", "o.png", 1), names=["--size", v.strip()]))
    for v in ("0", "-1", "1e200", "1e-300", "nan", "inf", "99999999999999999999", "abc", "0.5",
              "1000"):
        exp = "ok" if v in ("0.5",) else "any" if v == "1000" else "error"
        c.append(Case(f"render-fps-{v}", G, _r(ctx, "o.mp4", "--fps", v), exp,
                      check=K.render("mp4", "o.mp4", n, sz), names=["--fps", "fps"]))
    for v in ("::-1", "0:0", "1:2:0", "4:5", "::2"):
        exp = "ok" if v == "::2" else "error"
        c.append(Case(f"render-frames-{v}", G, _r(ctx, "o.gif", "--frames", v), exp,
                      check=K.render("gif", "o.gif", 2, sz), names=["--frames"]))
    return c


# the specs also rendered (every spec goes through the server's parser in cases_http):
# those whose values reach the ray caster, and the file-level ones
RENDERED = ["minimal", "labels-mode", "clip-plane", "empty-file", "not-json", "non-utf8",
            "utf16-bom", "deep-nesting", "huge-number", "fov-1e-300", "fov-nan", "fov-180",
            "ortho-scale-0", "ortho-scale-1e300", "position-nan", "position-1e300",
            "position-is-focal", "up-zero", "up-along-view", "range-reversed", "range-nan",
            "range-1e308", "opacity-x-decreasing", "density-1e300", "density-nan", "step-1e-300",
            "step-1e9", "plane-normal-zero", "hidden-huge", "frame-999", "size-zero",
            "size-huge", "size-float", "background-text", "colormap-garbage-colours",
            "shading-ambient-nan", "frames-stop-neg"]


def view_file_cases(ctx) -> list[Case]:
    """Hostile view specs through render (a PNG; size specs without --size)."""
    G = "view files (render)"
    c = []
    for name in RENDERED:
        data, exp = viewspecs.SPECS[name]
        sized = not name.startswith("size-")
        argv = _r(ctx, "o.png", "--view", "v.json", size=sized)
        c.append(Case(f"render-view-{name}", G, argv, exp,
                      setup=lambda ctx, d, b=data: (d / "v.json").write_bytes(b) and None,
                      check=K.render("png", "o.png", 1, (48, 36) if sized else None),
                      names=["v.json"]))
    return c


def _pre(d, argv):
    import core
    r = core.run_process(core.igavox_cmd(argv), d, timeout=60)
    if r.rc != 0:
        raise RuntimeError(f"preparing render failed: {r.err[-300:]}")
