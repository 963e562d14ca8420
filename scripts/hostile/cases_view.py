"""igavox view as a command: starting it on odd stores and options, stopping it by signal,
and the store rewritten under a running server."""

from __future__ import annotations

import os
import signal
import socket
import time

import core
import engine
import payloads as P
import validate as V
import viewspecs
from core import Case, Outcome
from server import Server, judge

G = "view (command)"


def serve(store, extra=(), env=None, probes=("/api/meta", "/api/view")):
    """Start the server; a refusal is judged as a command, a started server by its answers."""
    def run(ctx, case, cwd):
        srv = Server(store, cwd, extra, env, wait=case.timeout)
        if srv.port is None:
            r = srv.exit_run(timeout=1.0)     # still running without a URL: a hang
            return engine.classify(case, r, ("", ""), None)
        try:
            if not srv.host.strip("[]"):
                return Outcome("silent wrong", "it serves but prints an unusable URL: "
                               + "".join(srv.out).strip()[:120], None,
                               "".join(srv.out).strip()[:150], "", srv.shown)
            for path in probes:
                out = judge(srv, f"{srv.shown}; GET {path}", "ok", "GET", path)
                if out.outcome != "ok":
                    return out
            if case.expected == "error":
                return Outcome("silent wrong", "accepted: it serves (GET "
                               + ", ".join(probes) + " answer 200)", None,
                               "".join(srv.out).strip()[:150], "", srv.shown)
            return Outcome("ok", "", None, "", "", srv.shown)
        finally:
            srv.stop()
    return run


def view_cases(ctx) -> list[Case]:
    bar = ctx.f("bar.zarr")
    mk = lambda id_, exp, store, extra=(), setup=None, names=(), env=None, t=30: Case(
        id_, G, ["view", store, *extra], exp, t, setup=setup, names=list(names),
        custom=serve(store, extra, env))
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    ctx.servers["busy-port"] = busy          # kept open for the whole run, closed at the end
    port = str(busy.getsockname()[1])
    c = [
        mk("view-ok", "ok", bar),
        mk("view-open", "ok", bar, ["--open"]),
        mk("view-missing", "error", "nothere.zarr", names=["nothere.zarr"]),
        mk("view-file", "error", ctx.f("bar.igv"), names=["bar.igv"]),
        mk("view-empty-dir", "error", "e.zarr", setup=lambda ctx, d: (d / "e.zarr").mkdir(),
           names=["e.zarr"]),
        mk("view-foreign-dir", "error", "f", setup=lambda ctx, d: ((d / "f").mkdir(),
                                                                   (d / "f" / "a").write_text("x"))
           and None, names=["f"]),
        mk("view-fifo", "error", "q.zarr", setup=lambda ctx, d: os.mkfifo(d / "q.zarr"),
           names=["q.zarr"], t=10),
        mk("view-dev-zero", "error", "/dev/zero", names=["/dev/zero"]),
        mk("view-port-busy", "error", bar, ["--port", port], names=[port]),
        mk("view-host-bogus", "error", bar, ["--host", "bogus.invalid"], names=["bogus.invalid"]),
        mk("view-host-foreign", "error", bar, ["--host", "192.0.2.1"], names=["192.0.2.1"]),
        mk("view-host-empty", "any", bar, ["--host", ""], names=["--host"]),
        mk("view-view-missing", "error", bar, ["--view", "nothere.json"], names=["nothere.json"]),
        mk("view-view-folder", "error", bar, ["--view", "vd"],
           setup=lambda ctx, d: (d / "vd").mkdir(), names=["vd"]),
        mk("view-view-dev-zero", "error", bar, ["--view", "/dev/zero"], names=["/dev/zero"]),
        mk("view-view-fifo", "error", bar, ["--view", "v.json"],
           setup=lambda ctx, d: os.mkfifo(d / "v.json"), names=["v.json"], t=10),
    ]
    for v in ("-1", "65536", "abc", "1e200", "99999999999999999999", "1.5"):
        c.append(mk(f"view-port-{v}", "error", bar, ["--port", v], names=["--port"]))
    for name in ("minimal", "not-json", "non-utf8", "deep-nesting", "fov-nan", "fov-1e-300",
                 "field-unknown", "frame-999", "size-huge", "json-null"):
        data, exp = viewspecs.SPECS[name]
        c.append(mk(f"view-view-{name}", exp, bar, ["--view", "v.json"], names=["v.json"],
                    setup=lambda ctx, d, b=data: (d / "v.json").write_bytes(b) and None))
    for sig in ("SIGINT", "SIGTERM"):
        c.append(Case(f"view-{sig.lower()}", G, ["view", bar], "ok", custom=_stop_by(sig)))
    c += _rewrite_cases(ctx)
    return c


def _stop_by(name):
    sig = getattr(signal, name)

    def run(ctx, case, cwd):
        srv = Server(ctx.f("bar.zarr"), cwd)
        cmd = f"{srv.shown}, then {name}"
        if srv.port is None:
            return Outcome("traceback", "did not start", None, "", "", cmd)
        judge(srv, cmd, "ok", "GET", "/api/meta")
        os.kill(srv.p.pid, sig)
        r = srv.exit_run(timeout=10)
        r.cmd = cmd
        if r.timed_out:
            return Outcome("hang", f"still running 10 s after {name}", None, "", "", cmd)
        if core.has_traceback(r):
            return Outcome("traceback", core.traceback_summary(r.err), r.rc, "", "", cmd)
        ok_rc = (0, 130, -signal.SIGTERM, 128 + signal.SIGTERM, 143)
        if r.rc not in ok_rc:
            return Outcome("silent wrong", f"exit {r.rc} after {name}", r.rc, "", "", cmd)
        return Outcome("ok", f"exit {r.rc}", r.rc, core.first_lines(r.err), "", cmd)
    return run


def _rewrite_cases(ctx):
    """voxelize --overwrite with another -r while a server serves the store: every answer
    afterwards must be the new store's."""
    state = {}
    d = ctx.cases / "_rewrite"
    path = d / "s.zarr"

    def start(ctx, case, cwd):
        d.mkdir(parents=True, exist_ok=True)
        ctx.copy("bar.zarr", d, "s.zarr")
        srv = Server("s.zarr", d)
        state["srv"] = srv
        ctx.servers["rewrite"] = srv
        old = lambda: V.read_store(path)
        for target, check in (("/api/labels?t=0", P.labels(old, 0)),
                              ("/api/frame?field=height&t=0", P.field(old, "height", 0)),
                              ("/api/occupancy?t=0", P.occupancy(old, 0)), ("/api/meta", None)):
            out = judge(srv, f"before the rewrite: GET {target}", "ok", "GET", target,
                        validate=check)
            if out.outcome != "ok":
                return out
        r = core.run_process(core.igavox_cmd(
            ["voxelize", "demo:twisted_bar", "-r", "12", "--frames", "0:4", "--store-xi", "-o",
             "s.zarr", "--overwrite", "--quiet"]), d, timeout=120)
        time.sleep(1.5)                       # the server re-reads the metadata each second
        cmd = "igavox voxelize demo:twisted_bar -r 12 ... -o s.zarr --overwrite (server running)"
        if r.rc != 0:
            return engine.classify(case, r, ("", ""), None)
        return Outcome("ok", "", 0, "", "", cmd)

    new = lambda: V.read_store(path)

    def after(target, check):
        def run(ctx, case, cwd):
            srv = state.get("srv")
            if srv is None or srv.port is None:
                return Outcome("traceback", "no server", None, "", "", target)
            return judge(srv, f"after the rewrite: GET {target}", "ok", "GET", target,
                         validate=check)
        return run

    def stop(ctx, case, cwd):
        srv = state.get("srv")
        if srv:
            srv.stop()
            ctx.servers.pop("rewrite", None)
            if "Traceback" in "".join(srv.err):
                return Outcome("traceback", core.traceback_summary("".join(srv.err)), None,
                               "", "", "the rewrite server's stderr")
        return Outcome("ok", "", None, "", "", "the rewrite server stopped")

    G2 = "view: store rewritten"
    c = [Case("rewrite-start", G2, [], "ok", custom=start)]
    for target, check in (("/api/meta", P.meta(new)), ("/api/labels?t=0", P.labels(new, 0)),
                          ("/api/labels?t=3", P.labels(new, 3)),
                          ("/api/frame?field=height&t=0", P.field(new, "height", 0)),
                          ("/api/frame?field=height&t=0&level=1",
                           P.field(new, "height", 0, level=1)),
                          ("/api/frame?field=position_magnitude&t=2",
                           P.field(new, "position_magnitude", 2)),
                          ("/api/occupancy?t=0", P.occupancy(new, 0)),
                          ("/store/zarr.json", lambda s, h, b: P.file_bytes(path / "zarr.json")(
                              s, h, b))):
        tag = target.split("/")[-1].replace("?", "-").replace("&", "-").replace("=", "")
        c.append(Case(f"rewrite-{tag}", G2, [], "ok", custom=after(target, check)))
    c.append(Case("rewrite-stop", G2, [], "ok", custom=stop))
    return c
