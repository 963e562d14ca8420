"""Hand-edited and damaged stores, then check, export, render and view on them.

Each edit damages a private copy of bar.zarr (4 frames), mostly frame 2.
``check`` must say the store is damaged.  The other commands may refuse, or
work when what they read is intact: their outputs are compared with the
undamaged store (a picture with the one rendered from it), so a command
that quietly reads zeros for a deleted chunk, or frame 3's data as frame 2,
is a silent wrong.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path

import checks as K
import core
import payloads as P
import validate as V
from core import Case, worst
from server import Server, judge

ROOT = "zarr.json"
# the first field: the one render and the viewer show by default
F = "position_magnitude"
CHUNK = f"fields/{F}/c/2/0/0/0"
LAB = "labels/patches/0/c/2/0/0/0"


def _meta_edit(fn):
    def edit(s: Path):
        doc = json.loads((s / ROOT).read_text())
        fn(doc["attributes"]["igavox"])
        (s / ROOT).write_text(json.dumps(doc, allow_nan=True))
    return edit


def _record(fn):
    return _meta_edit(lambda m: fn(m["frames"]))


def _grid(key, value):
    def fn(m):
        m["spec"]["grid"][key] = value(m["spec"]["grid"][key]) if callable(value) else value
    return _meta_edit(fn)


def _pop(d, k):
    d.pop(k, None)


def _copy_frame(arrays):
    """Frame 3's chunk files copied over frame 2's (every chunk key below c/3)."""
    def edit(s: Path):
        for a in arrays:
            src = s / a / "c" / "3"
            for f in sorted(src.rglob("*")) if src.is_dir() else []:
                if f.is_file():
                    dst = s / a / "c" / "2" / f.relative_to(src)
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(f, dst)
    return edit


def _file(rel, fn):
    def edit(s: Path):
        p = s / rel
        fn(p)
    return edit


def _array_json(rel, key, value):
    def edit(s: Path):
        p = s / rel / "zarr.json"
        doc = json.loads(p.read_text())
        doc[key] = value
        p.write_text(json.dumps(doc))
    return edit


def _symlink_out(p: Path):
    p.unlink()
    p.symlink_to("/etc/hostname")


EDITS = {
    "record-missing-stats": (_record(lambda f: _pop(f[2], "stats")), "frame 2"),
    "record-missing-chunks": (_record(lambda f: _pop(f[2], "chunks")), "frame 2"),
    "record-is-string": (_record(lambda f: f.__setitem__(2, "done")), "frame 2"),
    "record-is-list": (_record(lambda f: f.__setitem__(2, [1, 2])), "frame 2"),
    "frames-list-short": (_record(lambda f: f.pop()), "frame"),
    "frames-not-list": (_meta_edit(lambda m: m.__setitem__("frames", {})), "frames"),
    "stats-min-above-max": (_meta_edit(lambda m: m["field_stats"][F].update(
        min=10.0, max=-10.0)), F),
    "stats-nan": (_record(lambda f: f[2]["stats"][F].update(min=float("nan"))), F),
    "spacing-zero": (_grid("spacing", 0.0), "spacing"),
    "spacing-negative": (_grid("spacing", -0.1), "spacing"),
    "spacing-nan": (_grid("spacing", float("nan")), "spacing"),
    "spacing-text": (_grid("spacing", "wide"), "spacing"),
    "spacing-doubled": (_grid("spacing", lambda h: 2 * h), "spacing"),
    "shape-edited": (_grid("shape", [14, 15, 27]), "shape"),
    "times-short": (_meta_edit(lambda m: m["spec"].__setitem__("times", [0.0])), "times"),
    "times-text": (_meta_edit(lambda m: m["spec"].__setitem__("times", "soon")), "times"),
    "layout-99": (_meta_edit(lambda m: m.__setitem__("layout_version", 99)), "layout"),
    "spec-missing": (_meta_edit(lambda m: m.pop("spec")), "spec"),
    "extra-field": (_meta_edit(lambda m: m["spec"]["fields"].append(
        dict(m["spec"]["fields"][0], name="ghost"))), "ghost"),
    "chunks-frame3-over-2": (_copy_frame(["labels/patches/0", "fields/height",
                                          "fields/position_magnitude", "xi", "flags"]),
                             "frame 2"),
    "labels-chunk-frame3-over-2": (_copy_frame(["labels/patches/0"]), "frame 2"),
    "field-chunk-deleted": (_file(CHUNK, Path.unlink), "frame 2"),
    "labels-chunk-deleted": (_file(LAB, Path.unlink), "frame 2"),
    "field-chunk-truncated": (_file(CHUNK, lambda p: p.write_bytes(p.read_bytes()[:100])),
                              "frame 2"),
    "field-chunk-garbage": (_file(CHUNK, lambda p: p.write_bytes(
        random.Random(3).randbytes(p.stat().st_size))), "frame 2"),
    "field-chunk-symlink-out": (_file(CHUNK, _symlink_out), "frame 2"),
    "field-chunk-empty": (_file(CHUNK, lambda p: p.write_bytes(b"")), "frame 2"),
    "field-array-json-deleted": (_file(f"fields/{F}/zarr.json", Path.unlink), F),
    "labels-array-json-deleted": (_file("labels/patches/0/zarr.json", Path.unlink), "labels"),
    "field-dtype-edited": (_array_json(f"fields/{F}", "data_type", "float64"), F),
    "field-shape-edited": (_array_json(f"fields/{F}", "shape", [2, 26, 15, 14]), F),
    "root-json-deleted": (_file(ROOT, Path.unlink), "s.zarr"),
    "root-json-garbage": (_file(ROOT, lambda p: p.write_bytes(b"{ not json")), "zarr.json"),
    "root-json-non-utf8": (_file(ROOT, lambda p: p.write_bytes(b'{"a": "\xff\xfe"}')),
                           "zarr.json"),
    "root-json-truncated": (_file(ROOT, lambda p: p.write_bytes(p.read_bytes()[:500])),
                            "zarr.json"),
    "field-folder-deleted": (lambda s: shutil.rmtree(s / f"fields/{F}"), F),
}
# the subset also exported and served, and a smaller one rendered (each costs a start)
DEEP = ["record-missing-chunks", "record-is-string", "spacing-zero", "spacing-doubled",
        "shape-edited", "chunks-frame3-over-2", "labels-chunk-frame3-over-2",
        "field-chunk-deleted", "labels-chunk-deleted", "field-chunk-garbage",
        "field-chunk-symlink-out", "field-array-json-deleted", "field-dtype-edited",
        "times-text", "extra-field", "stats-min-above-max", "record-missing-stats",
        "frames-list-short", "layout-99", "root-json-garbage"]
RENDER = ["record-is-string", "spacing-zero", "spacing-doubled", "chunks-frame3-over-2",
          "labels-chunk-frame3-over-2", "field-chunk-deleted", "labels-chunk-deleted",
          "field-chunk-garbage", "field-array-json-deleted", "stats-min-above-max"]


def _damaged(edit):
    def setup(ctx, d):
        s = ctx.copy("bar.zarr", d, "s.zarr")
        edit(s)
    return setup


def _png_like_reference(ctx, run, cwd):
    """A picture of the damaged store must be the undamaged store's, or refused."""
    p = Path(cwd) / "o.png"
    if run.rc != 0:
        return f"exit {run.rc} but left o.png" if p.is_file() else None
    bad = V.png(p, (48, 36))
    if bad:
        return bad
    ref = ctx.fx / "ref-frame2.png"
    if p.read_bytes() != ref.read_bytes():
        return "rendered a picture that differs from the undamaged store's frame 2"
    return None


def _view_damaged(ctx, case, cwd):
    """Serve the damaged store; frame 2's answers must be refused or the undamaged data."""
    srv = Server("s.zarr", cwd)
    try:
        if srv.port is None:
            r = srv.exit_run(timeout=1.0)
            import engine
            return engine.classify(case, r, ("", ""), None)
        good = lambda: V.read_store(ctx.fx / "bar.zarr")
        outs = []
        for target, check in (("/api/meta", None), ("/api/labels?t=2", P.labels(good, 2)),
                              (f"/api/frame?field={F}&t=2", P.field(good, F, 2)),
                              ("/store/" + CHUNK, None)):
            outs.append(judge(srv, f"{srv.shown}; GET {target}", "any", "GET", target,
                              validate=check))
        return worst(outs)
    finally:
        srv.stop()


def store_cases(ctx) -> list[Case]:
    c = []
    for name, (edit, word) in EDITS.items():
        G = "damaged stores"
        setup = _damaged(edit)
        c.append(Case(f"check-{name}", G, ["check", "s.zarr"], "error", setup=setup,
                      auto_guard=False, names=[word, "s.zarr"]))
        if name not in DEEP:
            continue
        c.append(Case(f"export-damaged-{name}", G, ["export", "s.zarr", "--format", "raw", "-o",
                                                   "o", "--quiet"], "any", setup=setup,
                      auto_guard=False, check=K.export("raw", "o", "bar.zarr"),
                      names=[word, "s.zarr"]))
        c.append(Case(f"view-damaged-{name}", G, ["view", "s.zarr"], "any", setup=setup,
                      custom=_view_damaged, names=[word, "s.zarr"]))
        if name in RENDER:
            c.append(Case(f"render-damaged-{name}", G, ["render", "s.zarr", "--frames", "2",
                                                       "--size", "48x36", "-o", "o.png",
                                                       "--quiet"], "any", setup=setup,
                          auto_guard=False, check=_png_like_reference, names=[word, "s.zarr"]))
    c += _check_cases(ctx)
    return c


def _check_cases(ctx):
    G = "check"
    bar = ctx.f("bar.zarr")
    cp = lambda ctx, d: ctx.copy("bar.zarr", d, "s.zarr") and None
    dmg = _damaged(EDITS["field-chunk-garbage"][0])
    return [
        Case("check-ok", G, ["check", bar], check=K.stdout_has("sound")),
        Case("check-json", G, ["check", bar, "--json"], check=K.stdout_has(json_out=True)),
        Case("check-missing", G, ["check", "nothere.zarr"], "error", names=["nothere.zarr"]),
        Case("check-file", G, ["check", ctx.f("bar.igv")], "error", names=["bar.igv"]),
        Case("check-empty-dir", G, ["check", "e.zarr"], "error",
             setup=lambda ctx, d: (d / "e.zarr").mkdir(), names=["e.zarr"]),
        Case("check-fifo", G, ["check", "q.zarr"], "error", timeout=20,
             setup=lambda ctx, d: os.mkfifo(d / "q.zarr"), names=["q.zarr"]),
        Case("check-dev-zero", G, ["check", "/dev/zero"], "error", timeout=20,
             names=["/dev/zero"]),
        Case("check-repair-sound", G, ["check", "s.zarr", "--repair"], setup=cp,
             auto_guard=False, check=K.store("s.zarr", 4)),
        Case("check-repair-damaged", G, ["check", "s.zarr", "--repair"], "any", setup=dmg,
             auto_guard=False, check=_repaired),
        Case("check-repair-then-resume", G, ["voxelize", "demo:twisted_bar", "-r", "24",
                                             "--frames", "0:4", "--store-xi", "-o", "s.zarr",
                                             "--quiet"],
             setup=lambda ctx, d: (dmg(ctx, d), core.run_process(
                 core.igavox_cmd(["check", "s.zarr", "--repair"]), d)) and None,
             auto_guard=False, check=_same_as_fixture),
        Case("check-wait-without-repair", G, ["check", bar, "--wait"], "any",
             names=["--wait", "--repair"]),
        Case("check-repair-efbig", G, ["check", "s.zarr", "--repair"], "error", setup=dmg,
             fsize=2000, auto_guard=False, check=_sound_or_marked, names=["s.zarr"]),
    ]


def _done(store) -> list:
    """The done flags of a store's frames, from its metadata alone (chunks may be broken)."""
    doc = json.loads((Path(store) / ROOT).read_text())
    return [r is not None for r in doc["attributes"]["igavox"]["frames"]]


def _repaired(ctx, run, cwd):
    if _done(Path(cwd) / "s.zarr")[2]:
        return "frame 2 (garbage chunk) still marked done after --repair"
    return None


def _sound_or_marked(ctx, run, cwd):
    bad = core.store_sound(Path(cwd) / "s.zarr", cwd)
    if bad and "frame 2" not in bad:
        return f"the store has new damage after a failed repair: {bad}"
    return None


def _same_as_fixture(ctx, run, cwd):
    if run.rc != 0:
        return None
    bad = core.store_sound(Path(cwd) / "s.zarr", cwd)
    if bad:
        return f"after repair and resume: {bad}"
    a, b = V.read_store(Path(cwd) / "s.zarr"), V.read_store(ctx.fx / "bar.zarr")
    for name in b["arrays"]:
        d = V.same(a["arrays"][name], b["arrays"][name], name)
        if d:
            return f"repaired and resumed store differs from a fresh one: {d}"
    return None
