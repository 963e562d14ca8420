"""Benchmark: big grids, as a user runs them (the CLI in a child process) and views them.

For each of ``--resolutions`` (default 256 512; 1024 only when asked) it runs
the user's command ``python -m igavox voxelize demo:DEMO -r R --frames 0:F
--mode MODE [--memory-limit SIZE] -o STORE --quiet`` in a child process (the
igavox of this checkout's ``src``) and prints one JSON document with, per
resolution:

* ``voxelize``: the command's own timing table (``table``: every phase's total
  and per-frame seconds, and ``wall``, what the user waited for the frames),
  the child's wall seconds from start to exit (``process_wall_s``: imports,
  the demo's build or load from its cache, the grid, the store's creation
  too), its peak RSS (``peak_rss_mb``: ``os.wait4``'s rusage of that child
  alone) and the memory estimate the run checked against before it started
  (``memory_estimate``, computed here by :func:`igavox.voxelize.jobs.memory.
  estimate_run_memory` for the same options: its terms in bytes);
* ``store``: bytes on disk per frame of every array (labels and each field per
  pyramid level, flags, xi: the files of its done frames, ``c/<frame>/``), with
  the array's shape, dtype and layout (``chunk``: the chunk shape, or ``shard``
  and its ``inner`` brick when the frame is a shard); ``by_level``: the same
  per level for the labels and each field; ``bytes_per_frame``: all arrays,
  ``bytes_on_disk``: the whole store (``du -sb``), metadata included;
  ``phase_s_median``: each phase's median seconds over the frames' records.
  ``python benchmarks/scale.py --store-only STORE`` prints these of any store
  (one being written too: a frame counts once its record is committed);
* ``viewer`` (``--viewer-resolutions``, default 256 512): ``igavox view``'s
  Python server (:class:`igavox.viewer.server.ViewerServer`, in its own child
  process, started cold: ``warm=False``, nothing prepared) asked over HTTP what
  its page asks (``static/api.js``, ``volume.js``, ``picture.js``): the page and
  its modules; ``/api/meta`` and ``/api/view`` together, ``POST /api/tf``, then
  the preview's payloads (the field at the server's ``preview_level`` and the
  occupancy; the labels too where the view shows them) two at a time as the
  page's volume cache does: ``first_picture_data_s`` and bytes; then the rest
  of the first full picture (the labels and the full field), and, per played
  frame (``--played`` other done frames, default 2, spread over them: labels,
  occupancy, field), seconds and bytes; bytes are the gzip bodies on the wire
  (``Accept-Encoding: gzip``, as a browser), ``raw`` what they decode to.  Then the same first picture again from the
  server's payload cache (``cached_first_picture_s``).  No browser: what a
  WebGL2 ray caster does with the bytes is ``benchmarks/viewer.py``'s; a
  published site (static files, no server) is ``benchmarks/publish.py``'s.

Top level: ``machine`` and ``calibration`` (``_machine.describe``), the load
average before and after, and the run's options.

    python benchmarks/scale.py                                 # 256R, 512R; 3 frames
    python benchmarks/scale.py --resolutions 1024 --frames 1 --memory-limit 8G
    python benchmarks/scale.py --resolutions 256 --frames 2 --keep /tmp/scale-bench
"""

from __future__ import annotations

import argparse
import concurrent.futures
import http.client
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")
sys.path.insert(0, HERE)
from _machine import describe  # noqa: E402  (what it ran on, the calibration kernel)


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _child(cmd: list[str], log: str) -> dict:
    """Run ``cmd``; its exit code, wall seconds, peak RSS (its own) and output."""
    with open(log + ".out", "w") as out, open(log + ".err", "w") as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=out, stderr=err, env=_env())
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    with open(log + ".out") as fh:
        stdout = fh.read()
    with open(log + ".err") as fh:
        stderr = fh.read()
    return {"rc": p.returncode, "wall_s": wall, "peak_rss_mb": ru.ru_maxrss / 1024.0,
            "user_s": ru.ru_utime, "sys_s": ru.ru_stime, "stdout": stdout, "stderr": stderr}


def parse_table(text: str) -> dict:
    """The voxelize command's timing table: ``{phase: {"total_s", "s_per_frame"}}``."""
    rows, on = {}, False
    for line in text.splitlines():
        if re.match(r"^phase\s+total s\s+s/frame\s*$", line):
            on = True
            continue
        m = re.match(r"^(\S.*?)\s{2,}(-?[\d.]+)\s+(-?[\d.]+)\s*$", line) if on else None
        if m:
            rows[m.group(1).replace(" ", "_")] = {"total_s": float(m.group(2)),
                                                   "s_per_frame": float(m.group(3))}
    return rows


def _layout(meta: dict) -> dict:
    """Shape, dtype and chunking of an array's ``zarr.json``."""
    out = {"shape": meta["shape"], "dtype": meta["data_type"]}
    chunk = meta["chunk_grid"]["configuration"]["chunk_shape"]
    shard = next((c for c in meta.get("codecs", []) if c["name"] == "sharding_indexed"), None)
    if shard:
        out["shard"] = chunk
        out["inner"] = shard["configuration"]["chunk_shape"]
    else:
        out["chunk"] = chunk
    return out


def _records(path: str) -> list:
    """The store's frame records (its records node's ``frames``; None: not done)."""
    with open(os.path.join(path, "igavox", "zarr.json")) as fh:
        return json.load(fh)["attributes"]["frames"]


def _done_frames(path: str) -> list[int]:
    return [i for i, r in enumerate(_records(path)) if r]


def _phase_medians(path: str) -> dict:
    """Median seconds per phase over the done frames' records (each frame's own timings;
    in batch mode a frame's store write runs beside the next frames' compute)."""
    import statistics
    recs = [r["timings"] for r in _records(path) if r]
    keys = sorted({k for r in recs for k in r})
    return {k: statistics.median(r.get(k, 0.0) for r in recs) for k in keys} if recs else {}


def _level_of(name: str) -> tuple[str, int]:
    """``("labels" | field name, level)`` of an array's path, or ``(name, 0)``."""
    parts = name.split("/")
    if parts[:2] == ["labels", "patches"]:
        return "labels", int(parts[2])
    if parts[0] == "levels" and parts[2] == "fields":
        return parts[3], int(parts[1])
    if parts[0] == "fields":
        return parts[1], 0
    return name, 0


def store_figures(path: str) -> dict:
    """Bytes per done frame of every array of the store (its frames' chunk or shard
    files, ``c/<frame>/...``), with its layout, and by level (labels, each field).

    A frame being written (chunks there, its record not yet) is not counted.
    """
    done = _done_frames(path)
    n = max(len(done), 1)
    arrays, by_level, total = {}, {}, 0
    for d, _, files in os.walk(path):
        total += sum(os.path.getsize(os.path.join(d, f)) for f in files)
        if "zarr.json" not in files:
            continue
        with open(os.path.join(d, "zarr.json")) as fh:
            meta = json.load(fh)
        if meta.get("node_type") != "array" or not meta.get("shape"):
            continue
        nbytes = sum(os.path.getsize(os.path.join(dd, f)) for i in done
                     for dd, _, fs in os.walk(os.path.join(d, "c", str(i))) for f in fs)
        name = os.path.relpath(d, path)
        arrays[name] = {"bytes_per_frame": nbytes / n, **_layout(meta)}
        what, level = _level_of(name)
        if what != name:
            by_level.setdefault(str(level), {})[what] = nbytes / n
    frames_bytes = sum(a["bytes_per_frame"] for a in arrays.values())
    return {"frames_done": len(done), "phase_s_median": _phase_medians(path),
            "bytes_per_frame": frames_bytes,
            "bytes_on_disk": total, "by_level": dict(sorted(by_level.items())),
            "arrays": dict(sorted(arrays.items()))}


def memory_estimate(demo: str, r: int, frames: int, mode: str, limit: str) -> dict:
    """The run's memory estimate (its terms, bytes), as the command computes it."""
    code = (
        "import json, sys\n"
        "from igavox.demos import build\n"
        "from igavox.sizes import parse_size\n"
        "from igavox.voxelize.options import VoxelizeOptions\n"
        "from igavox.voxelize.voxelizer import Voxelizer\n"
        "from igavox.voxelize.jobs.memory import estimate_run_memory, available_memory\n"
        "demo, r, f, mode, limit = sys.argv[1:]\n"
        "m = build(demo)\n"
        "vox = Voxelizer(m, VoxelizeOptions(resolution=int(r)), reuse_outputs=mode == "
        "'sequential', defer=mode == 'batch')\n"
        "e = estimate_run_memory(vox, frames=list(range(int(f))), mode=mode, "
        "memory_limit=parse_size(limit), dtype='float32', store_xi=False)\n"
        "a, why = available_memory()\n"
        "print(json.dumps({**e.to_dict(), 'available': a, 'available_limit': why, "
        "'grid': list(vox.grid.array_shape), 'fields': [p.name for p in vox.plans]}))\n")
    p = subprocess.run([sys.executable, "-c", code, demo, str(r), str(frames), mode, limit],
                       capture_output=True, text=True, env=_env())
    if p.returncode:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


# -- the viewer over HTTP (in its own child process: its RSS is the server's)

def _get(host, port, method, url, body=None):
    c = http.client.HTTPConnection(host, port, timeout=900)
    headers = {"Accept-Encoding": "gzip"}
    if body is not None:
        headers["Content-Type"] = "application/json"
    t = time.perf_counter()
    c.request(method, url, body=None if body is None else json.dumps(body), headers=headers)
    r = c.getresponse()
    data = r.read()
    dt = time.perf_counter() - t
    meta = r.getheader("X-Igavox-Meta")
    c.close()
    if r.status != 200:
        raise SystemExit(f"{url}: {r.status} {data[:200]!r}")
    return {"url": url, "s": dt, "bytes": len(data),
            "raw": json.loads(meta).get("nbytes", len(data)) if meta else len(data),
            "body": data if meta is None else None}


def _payload_urls(spec: dict, frame: int, level: int, *, preview: bool) -> list[str]:
    """What the page's volume cache asks for a frame (picture.js): the preview's, or a
    full frame's (labels, occupancy, field)."""
    field = spec.get("field") if spec.get("mode") != "labels" else None
    labels = (spec.get("mode") == "labels" or not field
              or bool((spec.get("labels") or {}).get("hidden")))
    urls = []
    if not preview or labels:
        urls.append(f"/api/labels?t={frame}")
    urls.append(f"/api/occupancy?t={frame}")
    if field:
        lv = f"&level={level}" if preview and level else ""
        urls.append(f"/api/frame?field={field}&t={frame}&bits=8{lv}")
    return urls


def _two_at_a_time(host, port, urls):
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda u: _get(host, port, "GET", u), urls))


def _sum(rows, key):
    return sum(r[key] for r in rows)


def viewer_one(path: str, width: int, height: int, played: int = 2) -> dict:
    """The page's requests of the first picture and of every further frame (see doc)."""
    sys.path.insert(0, SRC)
    from igavox.viewer.server import ViewerServer, static_files
    import numpy as np
    from igavox.viewer.data import pack_field
    from igavox.viewer.payloads import coarsen, occupancy
    out = {"store": path, "size": [width, height]}
    # the server process's one-time cost apart: its numba kernels loaded from the cache
    # (on a small array of its own: nothing of the store read or cached)
    t0 = time.perf_counter()
    for bits in (8, 16):
        coarsen(pack_field(np.full((8, 8, 8), 0.5, np.float32), 0.0, 1.0, bits), 1)
    occupancy(np.ones((8, 8, 8), np.uint16))
    out["kernels_load_s"] = time.perf_counter() - t0
    with ViewerServer(path, warm=False) as srv:
        h, p = srv.host, srv.port
        t0 = time.perf_counter()
        page = [_get(h, p, "GET", "/")] + _two_at_a_time(
            h, p, [f"/static/{n}" for n in sorted(static_files()) if n != "index.html"])
        out["page"] = {"s": time.perf_counter() - t0, "bytes": _sum(page, "bytes"),
                       "files": len(page)}
        t0 = time.perf_counter()
        meta_r, view_r = _two_at_a_time(h, p, ["/api/meta", f"/api/view?width={width}"
                                               f"&height={height}"])
        meta, spec = json.loads(meta_r["body"]), json.loads(view_r["body"])
        tf = _get(h, p, "POST", "/api/tf", spec)
        t_json = time.perf_counter() - t0
        level = int(meta.get("preview_level", 0) or 0)
        frame = int(spec["frame"])
        prev = _two_at_a_time(h, p, _payload_urls(spec, frame, level, preview=True))
        t_prev = time.perf_counter() - t0
        # the full picture: what the preview did not fetch (the occupancy is cached)
        have = {r["url"] for r in prev}
        rest = _two_at_a_time(h, p, [u for u in _payload_urls(spec, frame, 0, preview=False)
                                     if u not in have])
        t_full = time.perf_counter() - t0
        js = meta_r["bytes"] + view_r["bytes"] + tf["bytes"]
        out.update({
            "array_shape": meta["array_shape"], "field": spec.get("field"),
            "mode": spec.get("mode"), "preview_level": level, "frame": frame,
            "json_s": t_json, "json_bytes": js,
            "first_picture_data_s": t_prev,
            "first_picture_bytes": js + _sum(prev, "bytes"),
            "preview_payloads": [{k: r[k] for k in ("url", "s", "bytes", "raw")} for r in prev],
            "first_full_picture_data_s": t_full,
            "first_full_picture_bytes": js + _sum(prev, "bytes") + _sum(rest, "bytes"),
            "full_payloads": [{k: r[k] for k in ("url", "s", "bytes", "raw")} for r in rest]})
        # spread over the done frames (the first ones of an animation may hold little)
        rest_done = [i for i, d in enumerate(meta["done"]) if d and i != frame]
        n_play = min(played, len(rest_done))
        others = [rest_done[(k + 1) * len(rest_done) // n_play - 1] for k in range(n_play)]
        rows_played = []
        for i in others:
            t = time.perf_counter()
            rows = _two_at_a_time(h, p, _payload_urls(spec, i, 0, preview=False))
            rows_played.append({"frame": i, "s": time.perf_counter() - t,
                                "bytes": _sum(rows, "bytes"), "raw": _sum(rows, "raw"),
                                "by_kind": {r["url"].split("?")[0].rsplit("/", 1)[1]:
                                            r["bytes"] for r in rows}})
        out["played_frames"] = rows_played
        if rows_played:
            n = len(rows_played)
            out["played_frame_s"] = sum(x["s"] for x in rows_played) / n
            out["played_frame_bytes"] = sum(x["bytes"] for x in rows_played) / n
        # the same first picture again: from the server's payload cache
        t = time.perf_counter()
        _two_at_a_time(h, p, _payload_urls(spec, frame, level, preview=True)
                       + [u for u in _payload_urls(spec, frame, 0, preview=False)
                          if u not in have])
        out["cached_first_picture_s"] = time.perf_counter() - t
    out["server_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def one_resolution(args, r: int, work: str) -> dict:
    path = os.path.join(work, f"{args.demo}{r}.zarr")
    cmd = [sys.executable, "-m", "igavox", "voxelize", f"demo:{args.demo}", "-r", str(r),
           "--frames", f"0:{args.frames}", "--mode", args.mode, "-o", path, "--quiet",
           "--overwrite"]
    if args.mode == "batch":
        cmd[cmd.index("--quiet"):cmd.index("--quiet")] = ["--memory-limit", args.memory_limit]
    res = {"resolution": r, "command": " ".join(["python"] + cmd[1:]),
           "load_average_before": list(os.getloadavg())}
    res["memory_estimate"] = memory_estimate(args.demo, r, args.frames, args.mode,
                                             args.memory_limit)
    run = _child(cmd, os.path.join(work, f"voxelize{r}"))
    res["load_average_after"] = list(os.getloadavg())
    if run["rc"]:
        res["error"] = (run["stderr"].strip().splitlines() or ["exit %d" % run["rc"]])[-1]
        res["peak_rss_mb"] = run["peak_rss_mb"]
        return res
    table = parse_table(run["stdout"])
    if "wall" not in table:
        res["error"] = "no timing table in the command's output (its format changed?)"
    res["voxelize"] = {"table": table, "process_wall_s": run["wall_s"],
                       "user_s": run["user_s"], "sys_s": run["sys_s"],
                       "peak_rss_mb": run["peak_rss_mb"],
                       "s_per_frame_wall": (table.get("wall") or {}).get("s_per_frame"),
                       "summary": [ln for ln in run["stdout"].splitlines()
                                   if ln.startswith(path)]}
    res["store"] = store_figures(path)
    if r in args.viewer_resolutions:
        v = _child([sys.executable, __file__, "--viewer-one", path, "--size", args.size,
                    "--played", str(args.played)],
                   os.path.join(work, f"viewer{r}"))
        if v["rc"]:
            res["viewer"] = {"error": (v["stderr"].strip().splitlines() or ["?"])[-1]}
        else:
            res["viewer"] = json.loads(v["stdout"].strip().splitlines()[-1])
            res["viewer"]["server_peak_rss_mb"] = v["peak_rss_mb"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", default="heart")
    ap.add_argument("--resolutions", nargs="+", type=int, default=[256, 512])
    ap.add_argument("--frames", type=int, default=3, help="frames 0:F of each run")
    ap.add_argument("--mode", default="batch", choices=("batch", "sequential"))
    ap.add_argument("--memory-limit", default="4G", help="batch mode's --memory-limit")
    ap.add_argument("--viewer-resolutions", nargs="*", type=int, default=[256, 512],
                    help="resolutions whose store the viewer server serves (none: no viewer)")
    ap.add_argument("--size", default="800x600", help="the page's canvas (the view's size)")
    ap.add_argument("--played", type=int, default=2,
                    help="frames after the first one whose payloads are fetched (default 2)")
    ap.add_argument("--keep", metavar="DIR", help="write the stores and logs into DIR and "
                    "keep them (default: a temporary folder, removed)")
    ap.add_argument("--no-warmup", action="store_true",
                    help="do not run `igavox warmup` first (a cold kernel cache then "
                         "compiles inside the first run)")
    ap.add_argument("--store-only", metavar="STORE",
                    help="only print the store figures of STORE (no run)")
    ap.add_argument("--viewer-only", metavar="STORE",
                    help="only print the viewer figures of STORE (no run)")
    ap.add_argument("--viewer-one", metavar="STORE", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.store_only:
        print(json.dumps(store_figures(args.store_only), indent=1))
        return 0
    if args.viewer_only:
        args.viewer_one = args.viewer_only
    if args.viewer_one:
        w, h = (int(v) for v in args.size.split("x"))
        print(json.dumps(viewer_one(args.viewer_one, w, h, args.played)))
        return 0
    work = args.keep or tempfile.mkdtemp(prefix="igavox-scale-")
    os.makedirs(work, exist_ok=True)
    out = {"benchmark": "scale", **describe(), "cpus": os.cpu_count(),
           "load_average_before": list(os.getloadavg()),
           "options": {"demo": args.demo, "frames": args.frames, "mode": args.mode,
                       "memory_limit": args.memory_limit, "size": args.size}}
    try:
        if not args.no_warmup:
            w = _child([sys.executable, "-m", "igavox", "warmup"], os.path.join(work, "warmup"))
            out["warmup_s"] = w["wall_s"]
        out["results"] = [one_resolution(args, r, work) for r in args.resolutions]
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    out["load_average_after"] = list(os.getloadavg())
    out["published_site"] = "benchmarks/publish.py (a site's bytes and its first picture)"
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
