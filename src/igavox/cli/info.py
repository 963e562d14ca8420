"""``igavox info MODEL... [--json]``."""

from __future__ import annotations

import json
import sys

from ._common import add_load_options, load_model


def add_parser(sub) -> None:
    from ..info_options import CERTIFY_BUDGET, CERTIFY_CHOICES
    p = sub.add_parser("info", help="summarize models: patches, elements, frames, fields, "
                       "bounding box, volumes, folds",
                       description="Summarize one or more models. Several paths, or a glob "
                       "pattern, that form one time series are read as frames with "
                       "--series; otherwise each path is reported on its own (a CMISS "
                       ".exelem given with .exnode files goes with each of them).")
    p.add_argument("models", nargs="+", metavar="MODEL",
                   help="model file (G+Smo XML, CMISS EX, igavox .igv), a glob, or demo:NAME")
    add_load_options(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--jacobian-order", type=int, default=None, metavar="N",
                   help="det J samples (Jacobian range, fold check of frames not "
                   "certified): besides the element corners, N^3 Gauss points per element "
                   "(default: 1, the centre, up to 20,000 elements; 0, corners only, above)")
    p.add_argument("--certify", choices=CERTIFY_CHOICES, default="auto",
                   help="frames whose fold check is certified (Bernstein bounds of det J, "
                   "the check voxelize runs): all, the first, or auto: all up to "
                   f"{CERTIFY_BUDGET:,} elements x frames, else evenly spaced frames "
                   "from frame 0 within that budget (default)")
    p.set_defaults(run=run)


def _groups(models: list[str], series: bool) -> list[list[str]]:
    """The models to report: all paths as one series, or one per node/model file."""
    if series:
        return [models]
    elems = [m for m in models if m.lower().endswith(".exelem")]
    others = [m for m in models if not m.lower().endswith(".exelem")]
    if elems and others:  # element files are shared by the node files, not models
        return [[m] + elems for m in others]
    return [[m] for m in models]


def run(args) -> int:
    from ..info import format_summary, summarize
    reports = []
    for paths in _groups(args.models, args.series):
        model = load_model(paths if len(paths) > 1 else paths[0], args)
        s = summarize(model, jacobian_order=args.jacobian_order, certify=args.certify)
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
