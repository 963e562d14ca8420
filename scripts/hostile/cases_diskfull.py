"""Full disks: every writer on a file system too small for its output, then the same
command with room again (see :class:`procs.Disk` for how the disk is made full)."""

from __future__ import annotations

import shutil
from pathlib import Path

import core
import fixtures
import phases
import procs
from cases_signals import (export_final, export_left, field_final, igv_final, igv_left,
                           mesh_final, mesh_left, picture_final, picture_left, same_store,
                           store_state)
from core import Case

G = "disk full"


def full_case(id_, argv, size, inspect, final, names, prepare=None, leave=None):
    """``argv`` writes under ``full/``, a file system of ``size`` bytes."""
    def run(ctx, case, cwd):
        disk = procs.Disk(cwd / "full", size)
        try:
            if prepare:
                prepare(ctx, cwd)
            if leave is not None:
                disk.fill(leave)
            if leave is not None and not disk.mounted:
                disk.fsize = 2000          # no tmpfs to fill: every larger write fails
            first = lambda: _run(argv, cwd, disk.fsize)
            out = phases.run(case, cwd, first, inspect(cwd), argv, final(ctx, cwd),
                             "error", "on a full disk", before_rerun=disk.grow)
            out.detail = f"[{disk.method}] {out.detail}"
            return out
        finally:
            disk.close()
    return Case(id_, G, argv, "error", 180, names=names, custom=run)


def _run(argv, cwd, fsize):
    r = core.run_process(core.igavox_cmd(argv), cwd, timeout=60, fsize=fsize)
    r.cmd = "igavox " + core.show(argv)
    return r


def diskfull_cases(ctx) -> list[Case]:
    hz = ctx.f("heart.zarr")
    H = fixtures.HEART
    vox = H[:2] + ["-o", "full/h.zarr"] + H[2:]
    size = ["--size", "160x120"]
    space = ["space", "full", "disk", "No space", "ENOSPC", "too large", "EFBIG"]
    c = [
        full_case("full-voxelize", vox, 1 << 20, lambda d: store_state(d / "full/h.zarr"),
                  lambda ctx, d: same_store(d / "full/h.zarr", ctx.fx / "heart.zarr"), space),
        full_case("full-fields-add", ["fields", "add", "full/s.zarr", "demo:heart", "--field",
                                      "strain:i1"], 64 << 20,
                  lambda d: store_state(d / "full/s.zarr"),
                  lambda ctx, d: field_final(d / "full/s.zarr", "strain_i1"), space,
                  prepare=lambda ctx, d: shutil.copytree(ctx.fx / "heartxi.zarr",
                                                         d / "full/s.zarr"), leave=8192),
        full_case("full-check-repair", ["check", "full/s.zarr", "--repair"], 4 << 20,
                  lambda d: _repair_left(d / "full/s.zarr"),
                  lambda ctx, d: _repaired(d / "full/s.zarr"), space,
                  prepare=_damaged_bar, leave=0),
        full_case("full-convert", ["convert", "demo:heart", "-o", "full/h.igv"], 2 << 20,
                  lambda d: igv_left(d / "full/h.igv"), lambda ctx, d: igv_final(d / "full/h.igv"),
                  space),
        full_case("full-demo", ["demo", "heart", "-o", "full/h.igv"], 2 << 20,
                  lambda d: igv_left(d / "full/h.igv"), lambda ctx, d: igv_final(d / "full/h.igv"),
                  space),
        full_case("full-export-mesh", ["export-mesh", "demo:heart", "-o", "full/m.vtkhdf",
                                       "--frames", "0:20", "--quiet"], 256 << 10,
                  lambda d: mesh_left(d / "full/m.vtkhdf", 20),
                  lambda ctx, d: mesh_final(d / "full/m.vtkhdf", 20), space),
        full_case("full-render-mp4", ["render", hz, "-o", "full/h.mp4", *size, "--quiet"],
                  16 << 10, lambda d: picture_left("mp4", d / "full/h.mp4", 24),
                  lambda ctx, d: picture_final("mp4", d / "full/h.mp4", 24), space),
        full_case("full-render-gif", ["render", hz, "-o", "full/h.gif", *size, "--quiet"],
                  16 << 10, lambda d: picture_left("gif", d / "full/h.gif", 24),
                  lambda ctx, d: picture_final("gif", d / "full/h.gif", 24), space),
        full_case("full-render-folder", ["render", hz, "-o", "full/fr/", *size, "--quiet"],
                  48 << 10, lambda d: picture_left("dir", d / "full/fr", 24),
                  lambda ctx, d: picture_final("dir", d / "full/fr", 24), space),
        full_case("full-render-png", ["render", hz, "-o", "full/h.png", "--size", "640x480",
                                      "--quiet"], 4 << 10,
                  lambda d: picture_left("png", d / "full/h.png", 1),
                  lambda ctx, d: picture_final("png", d / "full/h.png", 1), space),
    ]
    for fmt, size_ in (("vti", 256 << 10), ("vtkhdf", 128 << 10), ("nrrd", 128 << 10),
                       ("raw", 512 << 10)):
        base = "full/h.vtkhdf" if fmt == "vtkhdf" else "full/h"
        c.append(full_case(f"full-export-{fmt}", ["export", hz, "--format", fmt, "-o", base,
                                                  "--quiet"], size_,
                           lambda d, f=fmt, b=base: export_left(f, d / b, hz),
                           lambda ctx, d, f=fmt, b=base: export_final(f, d / b, hz), space))
    return c


def _damaged_bar(ctx, d):
    s = ctx.copy("bar.zarr", d / "full", "s.zarr")
    chunk = s / "fields/position_magnitude/c/2/0/0/0"
    chunk.write_bytes(b"\0" * chunk.stat().st_size)


def _repair_left(store):
    def inspect(r1):
        bad = core.store_sound(store, Path(store).parent)
        if bad and "frame 2" not in bad and "2" not in bad:
            return "lost", f"a failed repair left new damage: {bad}"
        return None
    return inspect


def _repaired(store):
    def final(r2):
        from cases_store import _done
        return ("wrong", "frame 2 still marked done after --repair") if _done(store)[2] else None
    return final
