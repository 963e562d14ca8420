"""voxelize and fields add: every numeric option at its extremes, outputs in odd places."""

from __future__ import annotations

import functools

import checks as K
from core import Case

EXTREMES = ("0", "-1", "1e200", "1e-300", "nan", "inf", "99999999999999999999", "abc", "")
# every numeric option gets these (refusals are cheap: most stop in the argument parser)
NUMS = ("0", "-1", "1e200", "1e-300", "nan", "inf", "99999999999999999999")


def _vox(ctx, *opts, r="8", frames="0:2", out="o.zarr"):
    a = ["voxelize", ctx.f("bar.igv"), "-o", out, "--quiet"]
    if r is not None:
        a += ["-r", r]
    if frames is not None:
        a += ["--frames", frames]
    return a + list(opts)


def voxelize_cases(ctx) -> list[Case]:
    G = "voxelize"
    c = [Case("vox-ok", G, _vox(ctx), check=K.store("o.zarr", 2, max_side=10))]
    for v in EXTREMES + ("1", "3.5", "100000"):
        exp = "any" if v in ("1", "2") else "error"
        chk = K.store("o.zarr", 2, max_side=None if v in ("1", "2") else 10)
        c.append(Case(f"vox-r-{v or 'empty'}", G, _vox(ctx, r=v), exp, check=chk,
                      names=["-r", "--resolution", "resolution"], timeout=60))
    for v in NUMS + ("abc", "0.25", "1e-4"):
        exp = "ok" if v == "0.25" else "error"
        chk = K.store("o.zarr", 2, spacing=0.25 if v == "0.25" else None)
        c.append(Case(f"vox-voxel-size-{v or 'empty'}", G,
                      _vox(ctx, "--voxel-size", v, r=None), exp, check=chk,
                      names=["--voxel-size", "voxel"]))
    c.append(Case("vox-r-and-voxel-size", G, _vox(ctx, "--voxel-size", "0.5"), "error",
                  names=["--voxel-size", "-r"]))
    for v in NUMS + ("1.5",):
        exp = "ok" if v == "0" else "error"
        c.append(Case(f"vox-padding-{v}", G, _vox(ctx, "--padding", v), exp,
                      check=K.store("o.zarr", 2, max_side=8 if v == "0" else None),
                      names=["--padding", "padding"]))
    for v in NUMS + ("0.5",):
        c.append(Case(f"vox-tolerance-{v}", G, _vox(ctx, "--tolerance", v),
                      "any" if v == "1e-300" else "error",
                      check=K.store("o.zarr", 2), names=["--tolerance", "tolerance"]))
    for v in NUMS + ("4294967296",):
        exp = "ok" if v == "0" else "any" if v in ("-1", "4294967296", NUMS[-1]) else "error"
        c.append(Case(f"vox-seed-{v}", G, _vox(ctx, "--seed", v, "--intersect", "newton"), exp,
                      check=K.store("o.zarr", 2), names=["--seed", "seed"]))
    for v in NUMS:
        # a huge power is nearest-neighbour in the limit: allowed if the values stay finite
        c.append(Case(f"vox-shepard-power-{v}", G,
                      _vox(ctx, "--interp", "shepard", "--shepard-power", v),
                      "any" if v in ("1e-300", "1e200", NUMS[-1]) else "error",
                      check=K.store("o.zarr", 2, finite=True),
                      names=["--shepard-power", "shepard"]))
    c.append(Case("vox-shepard-power-with-exact", G, _vox(ctx, "--shepard-power", "3"), "error",
                  check=K.store("o.zarr", 2), names=["--shepard-power", "--interp"]))
    for v in ("::-1", "5:2", "0:0", "1:2:0", "abc", "100:200", " ", "1:2:3:4", "::", "-1"):
        exp = "ok" if v in ("7", "-1", "::") else "error"
        n = 8 if v == "::" else 1
        c.append(Case(f"vox-frames-{v.strip() or 'blank'}", G, _vox(ctx, frames=v), exp,
                      check=K.store("o.zarr", n), names=["--frames"]))
    for v in NUMS + ("1K", "1.5G", "nanG"):
        exp = "ok" if v == "1.5G" else "any" if v in ("1e200", "inf", NUMS[-1]) else "error"
        c.append(Case(f"vox-memory-limit-{v}", G,
                      _vox(ctx, "--mode", "batch", "--memory-limit", v), exp,
                      check=K.store("o.zarr", 2), names=["--memory-limit", "memory"]))
    c.append(Case("vox-memory-limit-sequential", G, _vox(ctx, "--memory-limit", "1G"), "error",
                  check=K.store("o.zarr", 2), names=["--memory-limit", "--mode"]))
    for name, f, exp in (("unknown", "nosuch", "error"), ("wrong-quantity", "height:von_mises",
                                                          "error"),
                         ("vector-xx", "position:xx", "error"), ("empty", "", "error"),
                         ("no-quantity", "height:", "any"), ("valid", "position:x", "ok")):
        want = {"valid": ["position_x"], "no-quantity": ["height"]}.get(name)
        c.append(Case(f"vox-field-{name}", G, _vox(ctx, "--field", f), exp,
                      check=K.store("o.zarr", 2, fields=want),
                      names=["--field", f or "field"]))
    c += [
        Case("vox-field-twice", G, _vox(ctx, "--field", "height", "--field", "height"), "any",
             check=K.store("o.zarr", 2, fields=["height"]), names=["height"]),
        Case("vox-float16", G, _vox(ctx, "--dtype", "float16"), check=K.store("o.zarr", 2)),
        Case("vox-ray-x", G, _vox(ctx, "--ray-axis", "x"), check=K.store("o.zarr", 2)),
        Case("vox-newton-nearest", G, _vox(ctx, "--intersect", "newton", "--interp", "nearest"),
             check=K.store("o.zarr", 2)),
        Case("vox-batch", G, _vox(ctx, "--mode", "batch"), check=K.store("o.zarr", 2)),
        Case("vox-backend-cuda", G, _vox(ctx, "--backend", "cuda"), "any",
             check=K.store("o.zarr", 2), names=["cuda", "GPU"]),
        Case("vox-backend-auto", G, _vox(ctx, "--backend", "auto"), check=K.store("o.zarr", 2)),
        Case("vox-dask-local-0", G, _vox(ctx, "--dask", "local:0"), "error",
             names=["--dask", "local:0"]),
        Case("vox-dask-local-neg", G, _vox(ctx, "--dask", "local:-1"), "error",
             names=["--dask", "local:-1"]),
        Case("vox-dask-local-abc", G, _vox(ctx, "--dask", "local:abc"), "error",
             names=["--dask", "local:abc"]),
        Case("vox-dask-unreachable", G, _vox(ctx, "--dask", "tcp://127.0.0.1:9"), "error",
             timeout=60, names=["--dask", "127.0.0.1:9"]),
    ]
    c += _outputs(ctx)
    return c


def _outputs(ctx):
    G = "voxelize outputs"
    bar = ctx.f("bar.igv")
    cp = lambda src, as_name: (lambda ctx, d: ctx.copy(src, d, as_name) and None)
    return [
        Case("vox-out-is-input-model", G, ["voxelize", "m.igv", "-r", "8", "-o", "m.igv",
                                           "--overwrite", "--quiet"], "error",
             setup=cp("bar.igv", "m.igv"), guard=["m.igv"], names=["m.igv"]),
        Case("vox-out-existing-file", G, _vox(ctx, out="notes.txt"), "error",
             setup=lambda ctx, d: (d / "notes.txt").write_text("keep\n") and None,
             guard=["notes.txt"], names=["notes.txt"]),
        Case("vox-out-existing-file-overwrite", G, _vox(ctx, "--overwrite", out="notes.txt"),
             "error", setup=lambda ctx, d: (d / "notes.txt").write_text("keep\n") and None,
             guard=["notes.txt"], names=["notes.txt"]),
        Case("vox-out-foreign-dir-overwrite", G, _vox(ctx, "--overwrite", out="mine"), "error",
             setup=lambda ctx, d: ((d / "mine").mkdir(), (d / "mine" / "thesis.tex")
                                   .write_text("keep\n")) and None,
             guard=["mine"], names=["mine"]),
        Case("vox-out-foreign-dir", G, _vox(ctx, out="mine"), "error",
             setup=lambda ctx, d: ((d / "mine").mkdir(), (d / "mine" / "a.txt")
                                   .write_text("keep\n")) and None,
             guard=["mine"], names=["mine"]),
        Case("vox-out-empty-dir", G, _vox(ctx, out="empty"),
             setup=lambda ctx, d: (d / "empty").mkdir(), check=K.store("empty", 2)),
        Case("vox-out-resume-same", G, ["voxelize", "demo:twisted_bar", "-r", "24", "--frames",
                                        "0:4", "--store-xi", "-o", "s.zarr", "--quiet"],
             setup=cp("bar.zarr", "s.zarr"), check=K.store("s.zarr", 4, max_side=26)),
        Case("vox-out-other-settings", G, ["voxelize", "demo:twisted_bar", "-r", "12",
                                           "--frames", "0:4", "-o", "s.zarr", "--quiet"],
             "error", setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"],
             names=["s.zarr", "--overwrite"]),
        Case("vox-out-other-settings-overwrite", G, ["voxelize", "demo:twisted_bar", "-r", "12",
                                                     "--frames", "0:2", "-o", "s.zarr",
                                                     "--overwrite", "--quiet"],
             setup=cp("bar.zarr", "s.zarr"), check=K.store("s.zarr", 2, max_side=14)),
        Case("vox-out-other-model-same-path", G, ["voxelize", "demo:cube", "-r", "24",
                                                  "--frames", "0:4", "--store-xi", "-o",
                                                  "s.zarr", "--quiet"], "error",
             setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["s.zarr"]),
        Case("vox-out-under-proc", G, _vox(ctx, out="/proc/o.zarr"), "error",
             names=["/proc/o.zarr"]),
        Case("vox-out-missing-parent", G, _vox(ctx, out="no/such/o.zarr"), "any",
             check=K.store("no/such/o.zarr", 2), names=["no/such"]),
        Case("vox-out-file-as-folder", G, _vox(ctx, out="afile/o.zarr"), "error",
             setup=lambda ctx, d: (d / "afile").write_text("x") and None, guard=["afile"],
             names=["afile"]),
        Case("vox-out-inside-store", G, _vox(ctx, out="s.zarr/inner.zarr"), "error",
             setup=cp("cube.zarr", "s.zarr"), guard=["s.zarr"], names=["s.zarr"]),
        Case("vox-out-store-is-symlink-loop", G, _vox(ctx, out="loop.zarr"), "error",
             setup=lambda ctx, d: (d / "loop.zarr").symlink_to("loop.zarr") and None,
             names=["loop.zarr"]),
        Case("vox-out-name-too-long", G, _vox(ctx, out="x" * 300 + ".zarr"), "error",
             names=["long", "xxxxxxxx"]),
        Case("vox-out-dash-name", G, ["voxelize", bar, "-r", "8", "--frames", "0:1",
                                      "--quiet", "-o", "-x.zarr"], "any",
             check=K.store("-x.zarr", 1), names=["-x.zarr", "-o"]),
        Case("vox-efbig", G, _vox(ctx, r="24", frames="0:8", out="big.zarr"), "error",
             fsize=12000, check=K.store("big.zarr"), names=["big.zarr"]),
    ]


# fields add writes into the store it is given, so that store is not guarded by default
FCase = functools.partial(Case, auto_guard=False)


def fields_cases(ctx) -> list[Case]:
    """fields add writes into its store: the store is guarded only where it must be refused."""
    G = "fields add"
    cp = lambda src, as_name: (lambda ctx, d: ctx.copy(src, d, as_name) and None)
    m = "demo:twisted_bar"
    return [
        FCase("fields-add-ok", G, ["fields", "add", "s.zarr", m, "--field", "position:x"],
             setup=cp("bar.zarr", "s.zarr"),
             check=K.store("s.zarr", 4, fields=["position_magnitude", "height", "position_x"])),
        FCase("fields-add-float16", G, ["fields", "add", "s.zarr", m, "--field", "position:z",
                                       "--dtype", "float16"], setup=cp("bar.zarr", "s.zarr"),
             check=K.store("s.zarr", 4)),
        FCase("fields-add-no-xi", G, ["fields", "add", "s.zarr", "demo:cube", "--field",
                                     "position:x"], "error", setup=cp("cube.zarr", "s.zarr"),
             guard=["s.zarr"], names=["s.zarr", "--store-xi"]),
        FCase("fields-add-unknown", G, ["fields", "add", "s.zarr", m, "--field", "nosuch"],
             "error", setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["nosuch"]),
        FCase("fields-add-wrong-model", G, ["fields", "add", "s.zarr", "demo:cube", "--field",
                                           "position:x"], "error",
             setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["s.zarr", "model"]),
        FCase("fields-add-wrong-model-file", G, ["fields", "add", "s.zarr", ctx.f("cube.igv"),
                                                "--field", "height"], "error",
             setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["s.zarr", "cube.igv"]),
        FCase("fields-add-existing", G, ["fields", "add", "s.zarr", m, "--field", "height"],
             "error", setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"],
             names=["height", "--overwrite"]),
        FCase("fields-add-existing-overwrite", G, ["fields", "add", "s.zarr", m, "--field",
                                                   "position:x", "--overwrite"],
              setup=lambda ctx, d: (cp("bar.zarr", "s.zarr")(ctx, d), _pre(d, [
                  "fields", "add", "s.zarr", m, "--field", "position:x"])) and None,
              check=K.store("s.zarr", 4)),
        # the same field again without --overwrite: refused, or done at once (no change)
        FCase("fields-add-added-again", G, ["fields", "add", "s.zarr", m, "--field",
                                            "position:x"], "any",
              setup=lambda ctx, d: (cp("bar.zarr", "s.zarr")(ctx, d), _pre(d, [
                  "fields", "add", "s.zarr", m, "--field", "position:x"])) and None,
              check=K.store("s.zarr", 4), names=["position_x", "--overwrite"]),
        FCase("fields-add-no-field", G, ["fields", "add", "s.zarr", m], "error",
             setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["--field"]),
        FCase("fields-add-not-store", G, ["fields", "add", "nothere.zarr", m, "--field",
                                         "height"], "error", names=["nothere.zarr"]),
        FCase("fields-add-store-is-file", G, ["fields", "add", "f.zarr", m, "--field", "height"],
             "error", setup=lambda ctx, d: (d / "f.zarr").write_text("x") and None,
             guard=["f.zarr"], names=["f.zarr"]),
        FCase("fields-add-wrong-quantity", G, ["fields", "add", "s.zarr", m, "--field",
                                              "height:von_mises"], "error",
             setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["von_mises", "height"]),
        FCase("fields-add-efbig", G, ["fields", "add", "s.zarr", m, "--field", "position:y"],
             "error", setup=cp("bar.zarr", "s.zarr"), fsize=1500,
             check=K.store("s.zarr", 4), names=["s.zarr"]),
        FCase("fields-add-bad-name-chars", G, ["fields", "add", "s.zarr", m, "--field",
                                              "../../evil"], "error",
             setup=cp("bar.zarr", "s.zarr"), guard=["s.zarr"], names=["evil"]),
    ]


def _pre(d, argv):
    import core
    r = core.run_process(core.igavox_cmd(argv), d, timeout=60)
    if r.rc != 0:
        raise RuntimeError(f"preparing failed: {r.err[-300:]}")
