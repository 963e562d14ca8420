"""``igavox check STORE [--repair]``: verify a voxel store's done frames."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    p = sub.add_parser(
        "check", help="verify a voxel store (missing or corrupt chunks); --repair",
        description="Verify every done frame of a voxel store: each recorded chunk is on "
        "disk, decodes and passes its crc32c checksum, and each field agrees with the "
        "statistics recorded when it was written. Exit 0: sound; 1: damaged (each problem "
        "on one line naming the frame and array). --repair marks the damaged frames not "
        "done, so that the same voxelize command rewrites them (docs/store.md).")
    p.add_argument("store", metavar="STORE")
    p.add_argument("--repair", action="store_true",
                   help="mark damaged frames not done (takes the store's writer lock)")
    p.add_argument("--wait", action="store_true",
                   help="with --repair: wait for another writer instead of failing")
    p.add_argument("--json", action="store_true", help="print the problems as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..store import VoxelStore
    from ..store.integrity import describe_repair, repair, verify
    store = VoxelStore.open(args.store, mode="r+" if args.repair else "r", wait=args.wait)
    try:
        problems = verify(store)
        done = repair(store, problems) if args.repair and problems else None
    finally:
        store.close()
    n_done = int(store.done_frames().sum())
    if args.json:
        print(json.dumps({"store": args.store, "frames_checked": n_done,
                          "problems": [p.to_dict() for p in problems],
                          "repaired": done}, indent=1))
    else:
        for p in problems:
            print(f"{args.store}: frame {p.frame}, array '{p.array}': {p.what}")
        if not problems:
            print(f"{args.store}: {n_done} of {store.n_frames} frames done, all sound "
                  f"(layout {store.layout_version}"
                  + (", no checksums: written before igavox stored them)"
                     if store.layout_version < 2 else ", checksums verified)"))
        elif done is not None:
            print(describe_repair(args.store, done))
        else:
            frames = sorted({p.frame for p in problems})
            print(f"{args.store}: {len(problems)} problems in {len(frames)} frames; "
                  "`igavox check --repair` marks them not done so that a rerun rewrites "
                  "them", file=sys.stderr)
    return 1 if problems and done is None else 0
