"""``igavox info MODEL... [--json]``."""

from __future__ import annotations

import json
import sys

from ._common import add_load_options, load_model


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="summarize models: patches, elements, frames, fields, "
                       "bounding box, volumes, folds",
                       description="Summarize one or more models. Several paths, or a glob "
                       "pattern, that form one time series are read as frames with "
                       "--series; otherwise each path is reported on its own.")
    p.add_argument("models", nargs="+", metavar="MODEL",
                   help="model file (G+Smo XML, CMISS EX, igavox .igv), a glob, or demo:NAME")
    add_load_options(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--jacobian-order", type=int, default=None, metavar="N",
                   help="fold check: besides the element corners, sample det J at N^3 "
                   "Gauss points per element (default: 1, the centre, up to 20,000 "
                   "elements; 0, corners only, above)")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..info import format_summary, summarize
    groups = [args.models] if args.series else [[m] for m in args.models]
    reports = []
    for paths in groups:
        model = load_model(paths if len(paths) > 1 else paths[0], args)
        s = summarize(model, jacobian_order=args.jacobian_order)
        reports.append(s)
        if not args.json:
            if len(reports) > 1:
                print()
            print(format_summary(s))
    if args.json:
        out = [r.to_dict() for r in reports]
        json.dump(out[0] if len(out) == 1 else out, sys.stdout, indent=1)
        print()
    return 0
