"""``igavox check STORE [--deep] [--repair]``: verify a voxel store's metadata and done frames."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    p = sub.add_parser(
        "check", help="verify a voxel store (metadata, missing or replaced chunks); --repair",
        description="Verify a voxel store: its metadata (the frame records, the spec "
        "against the digests recorded when the store was created and each frame was "
        "written, the totals, the arrays' zarr.json) and every done frame's chunks: each "
        "is on disk with the digest its frame record holds. --deep also decodes every "
        "chunk and recomputes each frame's statistics. Exit 0: sound; 1: damaged (each "
        "problem on one line naming the frame and array, or the metadata key). --repair "
        "rebuilds the metadata the spec determines and marks damaged frames not done, so "
        "that the same voxelize command rewrites them (docs/store.md).")
    p.add_argument("store", metavar="STORE")
    p.add_argument("--deep", action="store_true",
                   help="also decode every chunk and recompute each frame's statistics")
    p.add_argument("--repair", action="store_true",
                   help="rebuild broken metadata, mark damaged frames not done (takes the "
                   "store's writer lock)")
    p.add_argument("--wait", action="store_true",
                   help="with --repair: wait for another writer instead of failing")
    p.add_argument("--json", action="store_true", help="print the problems as JSON")
    p.set_defaults(run=run)


def _summary(rep) -> str:
    if rep.not_verified:
        return f"chunks not checked: {rep.not_verified}"
    how = {"all": "chunk digests verified",
           "some": "chunk digests verified where recorded, the other chunks decoded and "
                   "checked against their statistics",
           "none": "chunks decoded and checked against their statistics (no digests: "
                   "written before igavox recorded them)"}[rep.digests]
    if rep.deep:
        how = "every chunk decoded and its statistics recomputed"
    if rep.layout is not None and rep.layout < 2:
        how += "; no checksums: written before igavox stored them"
    return f"{rep.frames_checked} of {rep.n_frames} frames done, layout {rep.layout}, {how}"


def run(args) -> int:
    from ..store.verify import check_store, describe
    rep = check_store(args.store, deep=args.deep, repair=args.repair, wait=args.wait)
    if args.json:
        print(json.dumps({"store": args.store, "frames_checked": rep.frames_checked,
                          "deep": rep.deep, "not_verified": rep.not_verified,
                          "problems": [p.to_dict() for p in rep.problems],
                          "repaired": rep.repaired,
                          "unrepaired": [p.to_dict() for p in rep.unrepaired]}, indent=1))
    else:
        for p in rep.problems:
            print(f"{args.store}: {p.line()}")
        if not rep.problems:
            print(f"{args.store}: all sound ({_summary(rep)})")
        elif rep.repaired is not None:
            for line in describe(rep):
                print(line)
        else:
            frames = sorted({p.frame for p in rep.problems if p.frame is not None})
            print(f"{args.store}: {len(rep.problems)} problems"
                  + (f" in {len(frames)} frames" if frames else "")
                  + f" ({_summary(rep)}); `igavox check --repair` rebuilds the metadata it "
                  "can and marks damaged frames not done so that a rerun rewrites them",
                  file=sys.stderr)
    if not rep.problems:
        return 0
    return 1 if rep.repaired is None or rep.unrepaired else 0
