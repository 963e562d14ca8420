"""Hostile-run harness of igavox: ``python scripts/hostile/run.py --out DIR [--only PATTERN]``.

Builds small fixtures once into DIR/fixtures, runs every case one after the
other (the machine has 2 shared cores) in DIR/cases/<id>/, and writes
DIR/results.json and DIR/summary.md.  Each case ends as exactly one of: ok,
clear error, traceback, hang, silent wrong, data lost (see engine.py).
Runs are repeatable: every random input comes from a seeded generator, and
the cases run in a fixed order.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import core          # noqa: E402
import engine        # noqa: E402
import fixtures      # noqa: E402
import report        # noqa: E402


def collect(ctx) -> list:
    import cases_diskfull
    import cases_env
    import cases_export
    import cases_http
    import cases_models
    import cases_render
    import cases_signals
    import cases_store
    import cases_view
    import cases_voxelize
    return (cases_models.option_cases(ctx)
            + cases_models.variant_cases(ctx.info.get("cmiss", False))
            + cases_voxelize.voxelize_cases(ctx) + cases_voxelize.fields_cases(ctx)
            + cases_export.export_cases(ctx)
            + cases_render.render_cases(ctx) + cases_render.view_file_cases(ctx)
            + cases_store.store_cases(ctx)
            + cases_view.view_cases(ctx) + cases_http.http_cases(ctx)
            + cases_env.encoding_cases(ctx) + cases_env.concurrency_cases(ctx)
            + cases_signals.signal_cases(ctx) + cases_diskfull.diskfull_cases(ctx))


def _git(*args) -> str:
    r = subprocess.run(["git", *args], cwd=core.REPO, capture_output=True, text=True)
    return r.stdout.strip()


def _cleanup(ctx, out: Path) -> list[str]:
    """Stop what the cases left running; returns what had to be stopped."""
    left = []
    for name, obj in list(ctx.servers.items()):
        (getattr(obj, "stop", None) or obj.close)()
        ctx.servers.pop(name)
    # a tmpfs a crashed case did not unmount
    for line in Path("/proc/mounts").read_text().splitlines():
        mnt = line.split()[1]
        if mnt.startswith(str(out)):
            subprocess.run(["umount", "-l", mnt], capture_output=True)
            left.append(f"mount {mnt}")
    # files a command put next to a device ("-o /dev/x" read as a prefix): removed
    for f in Path("/dev").iterdir():
        try:
            if f.is_file() and not f.is_symlink() and f.stat().st_mtime >= ctx.info["started"]:
                left.append(f"file {f}")
                f.unlink()
        except OSError:
            pass
    # processes started by the harness still alive (their cwd is under DIR)
    me = os.getpid()
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == me:
            continue
        try:
            cwd = os.readlink(f"/proc/{pid}/cwd")
        except OSError:
            continue
        if cwd.startswith(str(out / "cases")):
            left.append(f"pid {pid} in {cwd}")
            core.kill_group(int(pid))
            try:
                os.kill(int(pid), 9)
            except OSError:
                pass
    return left


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="results folder")
    ap.add_argument("--only", default=None,
                    help="glob or substring of case ids or groups to run, or @FILE: the "
                    "ids listed in FILE (default: all)")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--jobs", type=int, default=2,
                    help="plain command cases run this many at a time (default 2: the "
                    "machine's cores); servers, signals, races and full disks run alone")
    args = ap.parse_args(argv)
    random.seed(0)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    info = fixtures.build(out / "fixtures")
    ctx = engine.Ctx(out, out / "fixtures", out / "cases", info, {})
    info["started"] = time.time()
    cases = collect(ctx)
    ids = [c.id for c in cases]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    folders = [engine.folder_name(i) for i in ids]
    dup += sorted({f for f in folders if folders.count(f) > 1})
    if dup:
        raise SystemExit(f"duplicate case ids or folders: {dup}")
    if args.only and args.only.startswith("@"):      # @FILE: the case ids listed in FILE
        wanted = set(Path(args.only[1:]).read_text().split())
        cases = [c for c in cases if c.id in wanted]
    elif args.only:
        pat = args.only
        cases = [c for c in cases if fnmatch.fnmatch(c.id, pat) or fnmatch.fnmatch(c.group, pat)
                 or pat in c.id or pat == c.group]
    if args.list:
        for c in cases:
            print(f"{c.id:50s} {c.group:24s} {c.expected}")
        print(f"{len(cases)} cases")
        return 0
    print(f"{len(cases)} cases", flush=True)
    before = {n: core.digest(ctx.fx / n) for n in fixtures.STORES}
    results: dict = {}
    done = [0]
    lock = threading.Lock()          # two workers print progress lines

    def one(case):
        res, secs = engine.timed(ctx, case)
        results[case.id] = {"id": case.id, "group": case.group,
                            "command": res.cmd or ("igavox " + core.show(case.argv)),
                            "expected": case.expected, "outcome": res.outcome,
                            "exit_code": res.rc, "first_line": res.first_line[:300],
                            "message": (res.message or "")[:300], "detail": res.detail[:500],
                            "flags": res.flags, "seconds": round(secs, 2)}
        with lock:
            done[0] += 1
            print(f"[{done[0]}/{len(cases)}] {res.outcome:12s} {secs:5.1f}s {case.id}"
                  + (f"  -- {res.detail[:110]}" if res.outcome != "ok" and res.detail else ""),
                  flush=True)

    # timing-sensitive cases (a custom run: servers, signals, races, mounts) run alone,
    # after the plain ones, which run side by side in a fixed order of submission
    plain = [c for c in cases if c.custom is None]
    alone = [c for c in cases if c.custom is not None]
    try:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            list(pool.map(one, plain))
        for case in alone:
            one(case)
    finally:
        left = _cleanup(ctx, out)
    changed = [n for n in fixtures.STORES
               if core.compare(before[n], core.digest(ctx.fx / n))[0]]
    import procs
    probe = procs.Disk(out / "mount-probe", 1 << 20)
    disk = probe.method.split(" of ")[0].split(" ")[0]
    probe.close()
    probe.path.rmdir()
    meta = {"seconds": time.monotonic() - t0, "branch": _git("rev-parse", "--abbrev-ref", "HEAD"),
            "commit": _git("rev-parse", "HEAD"), "timeout": 60, "only": args.only,
            "jobs": args.jobs,
            "disk": "tmpfs mounts (real ENOSPC)" if disk == "tmpfs" else
            "RLIMIT_FSIZE (EFBIG), mounting is not permitted",
            "memory_limit_bytes": core.MEMORY, "fixtures_changed": changed,
            "left_running_at_end": left}
    ordered = [results[c.id] for c in cases if c.id in results]
    report.write(out, ordered, meta)
    print(f"wrote {out / 'results.json'} and {out / 'summary.md'} "
          f"({meta['seconds']:.0f} s)" + (f"; FIXTURES CHANGED: {changed}" if changed else "")
          + (f"; stopped at the end: {left}" if left else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
