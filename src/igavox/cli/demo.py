"""``igavox demo NAME``: build a built-in demo model and report or save it."""

from __future__ import annotations

import argparse
import textwrap

from ..demos import DEMOS

#: ``demo -o`` compresses by default: the aorta is 1.3 GB of float64 without
#: (about 0.6 GB with lzf, at a fraction of gzip's time; docs/demos.md)
DEFAULT_COMPRESSION = "lzf"


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="build a built-in demo model (" + ", ".join(DEMOS) + ")",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Build a deterministic demo model. Without -o it prints "
                       "the model's summary (as `igavox info`).\n\ndemos:\n"
                       + "\n".join(textwrap.fill(v[1], 79, initial_indent=f"  {k:15s} ",
                                                  subsequent_indent=" " * 18)
                                    for k, v in DEMOS.items()))
    p.add_argument("name", choices=list(DEMOS), metavar="NAME",
                   help="one of: " + ", ".join(DEMOS))
    p.add_argument("-o", "--output", default=None, help="save the model as .igv")
    p.add_argument("--compression", choices=("lzf", "gzip", "none"),
                   default=DEFAULT_COMPRESSION,
                   help=f"HDF5 filter of the saved frames (default: {DEFAULT_COMPRESSION})")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the -o file if it exists (only an igavox model file)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=run)


def run(args) -> int:
    import json
    import sys

    from ..demos.cache import build_cached
    from ..info import format_summary, summarize
    from ..io import save
    from ._common import check_output
    if args.output:   # before building: the aorta takes a while
        check_output(args.output, [], overwrite=args.overwrite)
    model = build_cached(args.name)     # the later `voxelize demo:NAME` loads it
    if args.output:
        save(model, args.output,
             compression=None if args.compression == "none" else args.compression)
        print(f"wrote {args.output}")
    s = summarize(model)
    if args.json:
        json.dump(s.to_dict(), sys.stdout, indent=1)
        print()
    else:
        print(format_summary(s))
    return 0
