"""export in every format: selections, options that do not apply, targets in odd places."""

from __future__ import annotations

import os

import checks as K
from core import Case

FORMATS = ("vti", "vtkhdf", "nrrd", "raw")
BASE = {"vti": "o", "vtkhdf": "o.vtkhdf", "nrrd": "o", "raw": "o"}


def _cp(src, as_name):
    return lambda ctx, d: ctx.copy(src, d, as_name) and None


def export_cases(ctx) -> list[Case]:
    c = []
    bar = ctx.f("bar.zarr")
    for fmt in FORMATS:
        G = f"export {fmt}"
        b = BASE[fmt]
        onto = "error" if fmt in ("vti", "nrrd") else "any"
        ex = lambda *o: ["export", bar, "--format", fmt, "-o", b, "--quiet", *o]
        chk = lambda frames=None, fields=(), labels=False, layout="frames": \
            K.export(fmt, b, "bar.zarr", frames, fields, labels, layout)
        c += [
            Case(f"export-{fmt}-all", G, ex(), check=chk()),
            Case(f"export-{fmt}-one-field", G, ex("--field", "height"),
                 check=chk(fields=["height"])),
            Case(f"export-{fmt}-labels", G, ex("--labels"), check=chk(labels=True)),
            Case(f"export-{fmt}-frames-1:3", G, ex("--frames", "1:3"), check=chk("1:3")),
            Case(f"export-{fmt}-unknown-field", G, ex("--field", "nosuch"), "error",
                 names=["nosuch"], check=K.absent(b)),
            Case(f"export-{fmt}-inside-store", G, ["export", "s.zarr", "--format", fmt, "-o",
                                                   "s.zarr/x", "--quiet"], "error",
                 setup=_cp("bar.zarr", "s.zarr"), names=["s.zarr"]),
            # vtkhdf and raw add their own suffixes: "-o s.zarr" writes beside the store
            Case(f"export-{fmt}-onto-store", G, ["export", "s.zarr", "--format", fmt, "-o",
                                                 "s.zarr", "--overwrite", "--quiet"], onto,
                 setup=_cp("bar.zarr", "s.zarr"), names=["s.zarr"]),
            Case(f"export-{fmt}-onto-other-store", G, ex()[:5] + ["c.zarr", "--overwrite",
                                                                  "--quiet"],
                 onto, setup=_cp("cube.zarr", "c.zarr"), guard=["c.zarr"], names=["c.zarr"]),
            Case(f"export-{fmt}-missing-folder", G, ["export", bar, "--format", fmt, "-o",
                                                     "no/such/" + b, "--quiet"], "any",
                 check=K.export(fmt, "no/such/" + b, "bar.zarr"), names=["no/such"]),
            Case(f"export-{fmt}-under-proc", G, ["export", bar, "--format", fmt, "-o",
                                                 "/proc/" + b, "--quiet"], "error",
                 names=["/proc"]),
            Case(f"export-{fmt}-onto-text-file", G, ["export", bar, "--format", fmt, "-o",
                                                     _onto(fmt), "--quiet"],
                 "error", setup=lambda ctx, d, f=fmt: (d / _onto(f)).write_text("keep\n")
                 and None, guard=[_onto(fmt)], names=[_onto(fmt)]),
            Case(f"export-{fmt}-resume-identical", G, ex(),
                 setup=lambda ctx, d, e=ex(): _pre(ctx, d, e), check=chk()),
            Case(f"export-{fmt}-other-settings", G, ex("--field", "height"), "error",
                 setup=lambda ctx, d, e=ex(): _pre(ctx, d, e), names=["--overwrite"]),
            Case(f"export-{fmt}-efbig", G, ex(), "error", fsize=3000,
                 check=K.export(fmt, b, "bar.zarr"), names=[b]),
        ]
        # the --frames parser is shared: every refusal on raw, a few on the others
        frs = ("::-1", "5:2", "0:0", "1:2:0", "abc", "4:5", "0:99", "-5") if fmt == "raw" \
            else ("::-1", "0:0", "4:5")
        if fmt == "raw":
            c += _raw_only(ctx, ex, chk, b)
        for fr in frs:
            c.append(Case(f"export-{fmt}-frames-{fr}", G, ex("--frames", fr), "error",
                          names=["--frames"], check=K.absent(b)))
        if fmt == "nrrd":
            c.append(Case("export-nrrd-4d", G, ex("--layout", "4d"), check=chk(layout="4d")))
            c.append(Case("export-nrrd-4d-frames", G, ex("--layout", "4d", "--frames", "::2"),
                          check=chk("::2", layout="4d")))
        else:
            c.append(Case(f"export-{fmt}-layout-4d", G, ex("--layout", "4d"), "error",
                          names=["--layout"]))
        if fmt in ("nrrd", "raw"):
            c.append(Case(f"export-{fmt}-no-compress", G, ex("--no-compress"), "error",
                          names=["--no-compress"]))
        else:
            c.append(Case(f"export-{fmt}-no-compress", G, ex("--no-compress"), check=chk()))
    G = "export"
    c += [
        Case("export-format-bogus", G, ["export", bar, "--format", "png", "-o", "o"], "error",
             names=["--format"]),
        Case("export-store-missing", G, ["export", "nothere.zarr", "--format", "raw", "-o", "o"],
             "error", names=["nothere.zarr"]),
        Case("export-store-is-file", G, ["export", ctx.f("bar.igv"), "--format", "raw", "-o",
                                         "o"], "error", names=["bar.igv"]),
        Case("export-store-empty-dir", G, ["export", "e.zarr", "--format", "raw", "-o", "o"],
             "error", setup=lambda ctx, d: (d / "e.zarr").mkdir(), names=["e.zarr"]),
        Case("export-store-fifo", G, ["export", "f.zarr", "--format", "raw", "-o", "o"],
             "error", setup=lambda ctx, d: __import__("os").mkfifo(d / "f.zarr"), timeout=20,
             names=["f.zarr"]),
        Case("export-store-dev-zero", G, ["export", "/dev/zero", "--format", "raw", "-o", "o"],
             "error", timeout=20, names=["/dev/zero"]),
        # outputs that are devices (symlinks in the case folder: "-o /dev/full" would make
        # the export write /dev/full.vtkhdf into /dev)
        # with --overwrite the symlink may be replaced by the file (nothing written to the
        # device) or refused; written through to /dev/full it must fail
        Case("export-vtkhdf-onto-dev-full", G, ["export", bar, "--format", "vtkhdf", "-o",
                                                "o.vtkhdf", "--overwrite", "--quiet"], "any",
             setup=lambda ctx, d: (d / "o.vtkhdf").symlink_to("/dev/full"),
             check=K.export("vtkhdf", "o.vtkhdf", "bar.zarr"), names=["o.vtkhdf"]),
        Case("export-raw-json-onto-dev-full", G, ["export", bar, "--format", "raw", "-o", "o",
                                                  "--quiet"], "error",
             setup=lambda ctx, d: (d / "o.json").symlink_to("/dev/full"), names=["o.json"]),
        # a folder without write permission: refused, except for root, whom chmod does not
        # stop (then the export must simply be right)
        Case("export-readonly-folder", G, ["export", bar, "--format", "raw", "-o", "ro/o",
                                           "--quiet"], "any" if os.geteuid() == 0 else "error",
             setup=lambda ctx, d: ((d / "ro").mkdir(), os.chmod(d / "ro", 0o555)) and None,
             check=K.export("raw", "ro/o", "bar.zarr"), names=["ro"]),
        Case("export-empty-output", G, ["export", bar, "--format", "raw", "-o", "", "--quiet"],
             "error", names=["-o", "output"]),
    ]
    return c


def _raw_only(ctx, ex, chk, b):
    G = "export raw"
    return [
        Case("export-raw-field-and-labels", G, ex("--field", "height", "--labels"),
             check=chk(fields=["height"], labels=True)),
        Case("export-raw-frames-last", G, ex("--frames", "-1"), check=chk("-1")),
        Case("export-raw-xi-as-field", G, ex("--field", "xi"), "error", names=["xi"]),
        Case("export-raw-field-twice", G, ex("--field", "height", "--field", "height"),
             "any", check=chk(fields=["height"]), names=["height"]),
        Case("export-raw-file-as-folder", G, ["export", ctx.f("bar.zarr"), "--format", "raw",
                                              "-o", "afile/" + b, "--quiet"], "error",
             setup=lambda ctx, d: (d / "afile").write_text("x") and None,
             guard=["afile"], names=["afile"]),
        # --overwrite is for "an export made with other settings": not for a user's file
        Case("export-raw-overwrite-text-file", G, ["export", ctx.f("bar.zarr"), "--format", "raw",
                                                   "-o", "o", "--overwrite", "--quiet"], "error",
             setup=lambda ctx, d: (d / "o.json").write_text("keep\n") and None,
             guard=["o.json"], names=["o.json"]),
        Case("export-raw-other-settings-overwrite", G, ex("--field", "height", "--overwrite"),
             setup=lambda ctx, d, e=ex(): _pre(ctx, d, e), check=chk(fields=["height"])),
    ]


def _onto(fmt):
    return {"vti": "o.pvd", "vtkhdf": "o.vtkhdf", "nrrd": "o", "raw": "o.json"}[fmt]


def _pre(ctx, d, argv):
    """The same export run once before the case (the case then resumes or differs)."""
    import core
    r = core.run_process(core.igavox_cmd(argv), d, timeout=60)
    if r.rc != 0:
        raise RuntimeError(f"preparing export failed: {r.err[-300:]}")
