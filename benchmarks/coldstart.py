"""Benchmark: the first run on a fresh machine (numba compile) against a warm start.

Every command runs in its own child process, as a user would run it, with
``NUMBA_CACHE_DIR`` pointing at an empty folder (cold) or at the one a
previous command filled (warm).  Prints one JSON document: wall seconds and
peak RSS per command, the per-kernel compile seconds of the cold warmup, what
it ran on and the calibration kernel (benchmarks/_machine.py).

    python benchmarks/coldstart.py

Run it with the interpreter whose igavox is measured: for a README user's figures,
the ``python`` of a virtual environment made by the quick start's ``pip install .``
(the JSON's ``igavox`` entry says which install ran).

Targets (issue 14, 2-core machine, measured alone): cold compile of everything
``voxelize`` needs <= 60 s (wall: the cold voxelize less the warm one; the
kernels compile in parallel worker processes, igavox.precompile); warm ``igavox voxelize demo:heart -r 32 --frames
0:1`` <= 2 s; ``igavox --help`` <= 0.5 s; ``igavox info`` of a small file < 2 s.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from _machine import describe  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL_FILE = os.path.join(ROOT, "..", "shared", "data", "gismo", "hist2014", "horseshoe.xml")
IGAVOX = [sys.executable, "-m", "igavox"]


def _tree_rss_kb(pid: int) -> int:
    """Resident set size of a process and all its descendants (kB, from /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/statm") as fh:
                rss[int(d)] = int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d))
    total, stack = 0, [pid]
    while stack:
        p = stack.pop()
        total += rss.get(p, 0)
        stack += children.get(p, [])
    return total


def run_rss(args, cache, cwd) -> dict:
    """Run ``igavox ARGS`` with numba's cache in ``cache``: wall s, exit code, the
    child's own peak RSS (MB, from ``os.wait4``) and the peak of the sum over it and
    its worker processes (sampled every 0.1 s)."""
    import threading
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(IGAVOX + args, cwd=cwd, env=env, stdout=out, stderr=err,
                                text=True)
        peak = [0]
        stop = threading.Event()

        def sample():
            while not stop.wait(0.1):
                peak[0] = max(peak[0], _tree_rss_kb(proc.pid))
        th = threading.Thread(target=sample, daemon=True)
        th.start()
        _, status, usage = os.wait4(proc.pid, 0)
        stop.set()
        th.join()
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        text, etext = out.read(), err.read()
    rc = os.waitstatus_to_exitcode(status)
    return {"cmd": "igavox " + " ".join(args), "wall_s": round(wall, 3), "rc": rc,
            "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            "peak_tree_rss_mb": round(max(peak[0], usage.ru_maxrss) / 1024, 1),
            "stdout": text, "stderr_tail": etext[-400:]}


def _installed() -> dict:
    """Which igavox the commands ran: a README user's ``pip install .`` (site-packages,
    byte-compiled, no SciPy) or a development checkout (``src/``; a checkout under
    ``PYTHONDONTWRITEBYTECODE`` compiles every module's source at each start)."""
    code = ("import importlib.util as u, json, os, sys, igavox; print(json.dumps({"
            "'path': os.path.dirname(igavox.__file__), 'version': igavox.__version__, "
            "'scipy_installed': u.find_spec('scipy') is not None, "
            "'writes_bytecode': not sys.dont_write_bytecode}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    info = json.loads(out.stdout or "{}")
    info["site_packages"] = "site-packages" in info.get("path", "")
    return info


def main() -> None:
    work = tempfile.mkdtemp(prefix="igavox-coldstart-")
    try:
        cache_a = os.path.join(work, "cache-warmup")
        cache_b = os.path.join(work, "cache-voxelize")
        res = {}
        res["warmup_cold"] = run_rss(["warmup", "--json", "--quiet"], cache_a, work)
        res["warmup_warm"] = run_rss(["warmup", "--json", "--quiet"], cache_a, work)
        vox96 = ["voxelize", "demo:heart", "-r", "96", "--frames", "0:1", "--quiet", "-o"]
        res["voxelize96_cold"] = run_rss(vox96 + ["cold.zarr"], cache_b, work)
        res["voxelize96_warm"] = run_rss(vox96 + ["warm.zarr"], cache_b, work)
        # the 2 s target is a single command's wall time: the median of three runs of it
        w32 = [run_rss(["voxelize", "demo:heart", "-r", "32", "--frames", "0:1", "--quiet",
                        "-o", f"w32-{k}.zarr"], cache_b, work) for k in range(3)]
        res["voxelize32_warm"] = sorted(w32, key=lambda r: r["wall_s"])[1]
        res["voxelize32_warm"]["all_wall_s"] = [r["wall_s"] for r in w32]
        helps = [run_rss(["--help"], cache_b, work) for _ in range(3)]
        res["help"] = min(helps, key=lambda r: r["wall_s"])
        if os.path.exists(SMALL_FILE):
            infos = [run_rss(["info", SMALL_FILE], cache_a, work) for _ in range(2)]
            res["info_small_warm"] = min(infos, key=lambda r: r["wall_s"])
        cold = json.loads(res["warmup_cold"]["stdout"] or "{}")
        warm = json.loads(res["warmup_warm"]["stdout"] or "{}")
        for r in res.values():
            r.pop("stdout", None)
        par = cold.get("parallel") or {}
        summary = {
            "warmup_cold_wall_s": res["warmup_cold"]["wall_s"],
            "warmup_cold_parallel_compile_wall_s": par.get("wall_s"),
            "warmup_cold_parallel_jobs": par.get("jobs"),
            "warmup_cold_compile_cpu_s": round(sum((par.get("kernels") or {}).values())
                                               + (cold.get("compile_s") or 0), 1),
            "warmup_cold_peak_rss_mb": res["warmup_cold"]["peak_rss_mb"],
            "warmup_cold_peak_tree_rss_mb": res["warmup_cold"]["peak_tree_rss_mb"],
            "warmup_warm_wall_s": res["warmup_warm"]["wall_s"],
            "voxelize96_cold_wall_s": res["voxelize96_cold"]["wall_s"],
            "voxelize96_cold_peak_rss_mb": res["voxelize96_cold"]["peak_rss_mb"],
            "voxelize96_cold_peak_tree_rss_mb": res["voxelize96_cold"]["peak_tree_rss_mb"],
            "voxelize96_warm_wall_s": res["voxelize96_warm"]["wall_s"],
            "voxelize32_warm_wall_s": res["voxelize32_warm"]["wall_s"],
            "help_wall_s": res["help"]["wall_s"],
            "info_small_warm_wall_s": res.get("info_small_warm", {}).get("wall_s"),
            "cold_over_warm_voxelize96": round(res["voxelize96_cold"]["wall_s"]
                                               / res["voxelize96_warm"]["wall_s"], 1),
        }
        # the compile's wall time: the cold voxelize less its warm run
        summary["voxelize96_cold_compile_wall_s"] = round(
            res["voxelize96_cold"]["wall_s"] - res["voxelize96_warm"]["wall_s"], 1)
        targets = {"cold compile of what voxelize needs <= 60 s (wall)":
                       summary["voxelize96_cold_compile_wall_s"] <= 60,
                   "warm voxelize -r 32 <= 2 s": summary["voxelize32_warm_wall_s"] <= 2,
                   "--help <= 0.5 s": summary["help_wall_s"] <= 0.5,
                   "info small file < 2 s": (summary["info_small_warm_wall_s"] or 1e9) < 2,
                   "peak RSS while compiling < 1 GB (all processes)":
                       summary["voxelize96_cold_peak_tree_rss_mb"] < 1024}
        print(json.dumps({"benchmark": "coldstart", **describe(), "igavox": _installed(),
                          "summary": summary,
                          "targets_met": targets, "runs": res,
                          "compile_s_by_kernel_cold": {
                              **(par.get("kernels") or {}),
                              **(cold.get("compile_s_by_kernel") or {})},
                          "warmup_steps_cold": cold.get("steps"),
                          "warmup_steps_warm": warm.get("steps")}, indent=1))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
