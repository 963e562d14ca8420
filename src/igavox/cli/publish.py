"""``igavox publish STORE -o SITE [--frames A:B:S] [--bits 8|16|8,16] [--levels N]
[--bricks auto|0|8|16|32|64] [--overwrite] [--quiet]``."""

from __future__ import annotations

import time


def add_parser(sub) -> None:
    p = sub.add_parser("publish", help="write the viewer of a store as a static web site",
                       description="Write a self-contained folder (index.html, the viewer's "
                       "modules and the store's frames pre-quantized for it) that any static "
                       "web host serves: the viewer then runs with no Python behind it. "
                       "SITE is written under a hidden name beside it (.SITE.publishing) and "
                       "renamed when complete; a publish stopped before resumes from the frames "
                       "it finished when run again; a site published before at SITE is replaced, any other folder refused (unless "
                       "--overwrite). Probes and the "
                       "section views need igavox view and are left out of the page.")
    p.add_argument("store", metavar="STORE", help="a complete voxel store (.zarr)")
    p.add_argument("-o", "--output", required=True, metavar="SITE", help="the site's folder")
    p.add_argument("--frames", default=None, metavar="START:STOP:STEP",
                   help="the store's frames to publish (default: all)")
    p.add_argument("--bits", default="8", metavar="8|16|8,16",
                   help="the quantizations published (default 8; 16 takes 3 to 7 times the "
                   "field's bytes)")
    p.add_argument("--levels", type=int, default=3, metavar="N",
                   help="field levels 0..N-1, each 2x coarser per axis: the first picture and "
                   "playback start on the coarser ones (1 to 3, default 3)")
    p.add_argument("--bricks", default="auto", metavar="auto|0|8|16|32|64",
                   help="also write the level-0 field as bricks of this edge, which the page "
                   "fetches for what is on screen (auto: 64 for grids of at least 256 voxels "
                   "on every axis, else none; 0: none)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a folder at SITE that is not a published site (with all "
                   "it holds)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..errors import IgavoxError
    from ..viewer.publish import publish
    from .progress import Progress
    try:
        bits = tuple(int(b) for b in args.bits.split(","))
    except ValueError:
        raise IgavoxError(f"--bits {args.bits!r}: give 8, 16 or 8,16") from None
    if args.bricks == "auto":
        bricks = None
    elif args.bricks in ("0", "8", "16", "32", "64"):
        bricks = int(args.bricks)
    else:
        raise IgavoxError(f"--bricks {args.bricks!r}: give auto, 0, 8, 16, 32 or 64")
    bar, t0 = Progress(args.quiet), time.monotonic()
    base = [t0, 0, 0]     # the rate's start (time, frames) and the last report's frames

    def progress(done, total):
        now = time.monotonic()
        if done - base[2] > 1:      # the frames a stopped run finished, reported at once
            base[:2] = now, done
        base[2] = done
        bar(done, total, (now - base[0]) / max(done - base[1], 1))
    out = publish(args.store, args.output, frames=args.frames, bits=bits, levels=args.levels,
                  overwrite=args.overwrite, bricks=bricks, progress=progress)
    if not args.quiet:
        again = (f" ({out['resumed']} published before, {out['frames'] - out['resumed']} now)"
                 if out["resumed"] else "")
        print(f"igavox publish: {out['site']}: {out['frames']} frames{again}, {out['files']} files, "
              f"{out['bytes'] / 1e6:.1f} MB; serve the folder with any static web server "
              "(python -m http.server -d SITE) and open index.html")
    return 0
