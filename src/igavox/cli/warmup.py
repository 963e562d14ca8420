"""``igavox warmup``: compile every kernel ahead of time (once per machine and Python)."""

from __future__ import annotations

import json
import os
import sys


def add_parser(sub) -> None:
    p = sub.add_parser(
        "warmup", help="compile igavox's numba kernels now (once per machine and Python)",
        description="Compile (or load from the cache) every numba kernel that igavox's "
        "commands run, on tiny built-in inputs, so that the first real run starts at once. "
        "The cache folder is printed; NUMBA_CACHE_DIR overrides it.")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(run=run)


def run(args) -> int:
    import time

    from ..jit import COMPILE_ESTIMATE, cache_dir, compile_seconds
    from ..warmup import warmup
    t0 = time.perf_counter()

    from .progress import step_progress
    progress = step_progress(args.quiet, extra=lambda: f"compile {compile_seconds():.0f} s")

    if not args.quiet:
        print(f"igavox warmup: compiling the numba kernels into {cache_dir()} ({COMPILE_ESTIMATE} "
              "on 2 cores when the cache is empty, a few seconds when it is warm)",
              file=sys.stderr, flush=True)
    from ._common import precompile
    parallel = precompile("all", stream=open(os.devnull, "w") if args.quiet else None)
    report = warmup(progress=progress)
    if parallel is not None:   # the workers' compile (the steps above then load)
        report["parallel"] = parallel
        report["wall_s"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"warmup: {len(report['kernels'])} kernels ready in {report['wall_s']:.1f} s "
              f"({report['compile_s']:.1f} s of it compiling), cache {report['cache']}")
    return 0
