"""Benchmark: the store's blosc codec at zstd levels 1-3 (and lz4) on a real frame.

    python benchmarks/codecs.py [--resolution 256] [--repeats 2]

Voxelizes frame 0 of the heart demo (its labels and three fields) once, then
encodes each array with ``numcodecs.Blosc`` on one thread, as the store does
(byte shuffle, blocksize = the chunk up to 16 MiB), for every codec with the
fields in float16 and in float32.  Prints one JSON document: per codec and
dtype the seconds (the least of ``--repeats``) and bytes, and the ratios
against zstd level 3 (the level the store used before level 2) measured in
the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import describe  # noqa: E402

CODECS = [("zstd", 3), ("zstd", 2), ("zstd", 1), ("lz4", 5)]


def frame_arrays(resolution: int) -> dict[str, np.ndarray]:
    """Frame 0 of the heart at ``resolution``: array path -> (Z, Y, X) array."""
    import zarr
    from igavox.demos import build
    from igavox.voxelize.jobs.run import run_voxelize
    from igavox.voxelize.options import VoxelizeOptions
    path = os.path.join(tempfile.mkdtemp(prefix="igavox-codecs-"), "h.zarr")
    run_voxelize(build("heart"), path, options=VoxelizeOptions(resolution=resolution),
                 frames=[0], dtype="float32")
    g = zarr.open_group(path, mode="r")
    names = ["labels/patches/0"] + [f"fields/{k}" for k in sorted(g["fields"].array_keys())]
    return {n: np.ascontiguousarray(g[n][0]) for n in names}


def encode_seconds(arrays, cname: str, clevel: int, repeats: int) -> tuple[float, int]:
    from numcodecs import Blosc
    best, nbytes = float("inf"), 0
    for _ in range(repeats):
        t0, total = time.perf_counter(), 0
        for a in arrays.values():
            block = min(a.nbytes, 16 << 20) // a.itemsize * a.itemsize
            c = Blosc(cname=cname, clevel=clevel, shuffle=Blosc.SHUFFLE, blocksize=block)
            total += len(c.encode(a))
        best, nbytes = min(best, time.perf_counter() - t0), total
    return best, nbytes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    import numcodecs.blosc
    numcodecs.blosc.set_nthreads(1)
    f32 = frame_arrays(args.resolution)
    f16 = {n: a.astype(np.float16) if a.dtype == np.float32 else a for n, a in f32.items()}
    results = []
    for dtype, arrays in (("float16", f16), ("float32", f32)):
        for cname, clevel in CODECS:
            s, b = encode_seconds(arrays, cname, clevel, args.repeats)
            results.append({"fields": dtype, "codec": f"{cname}-{clevel}", "seconds": s,
                            "bytes": b, "raw_bytes": sum(a.nbytes for a in arrays.values())})
    for r in results:
        base = next(q for q in results if q["fields"] == r["fields"] and q["codec"] == "zstd-3")
        r["seconds_over_zstd3"] = r["seconds"] / base["seconds"]
        r["bytes_over_zstd3"] = r["bytes"] / base["bytes"]
    print(json.dumps({"benchmark": "codecs", **describe(), "load_average": os.getloadavg(),
                      "resolution": args.resolution, "arrays": list(f32),
                      "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
