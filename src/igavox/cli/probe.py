"""``igavox probe STORE --at X,Y,Z [--frames A:B[:S]] [--model MODEL] [--follow] [--json]``."""

from __future__ import annotations

import json
import sys

from ._common import add_load_options, load_model


def add_parser(sub) -> None:
    p = sub.add_parser("probe", help="the values, patch and parametric coordinates at a point, "
                       "frame by frame",
                       description="Report what a voxel store holds at a world point in every "
                       "frame: the voxel values there, the patch and its parametric "
                       "coordinates; with --model (the model the store was voxelized from, "
                       "checked against the store's input checksum) the exact patch and xi "
                       "by point inversion and the model's exact field values; with --follow "
                       "the material point found in the first frame, tracked through the "
                       "frames.")
    p.add_argument("store", metavar="STORE", help="voxel store (.zarr) written by igavox "
                   "voxelize")
    p.add_argument("--at", required=True, metavar="X,Y,Z", help="world point (grid units)")
    p.add_argument("--frames", default=None, metavar="A:B[:S]",
                   help="stored frames (default: every written one)")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="the model the store was voxelized from (file or demo:NAME): exact "
                   "values and point inversion")
    add_load_options(p)
    p.add_argument("--field", dest="fields", action="append", default=None, metavar="NAME",
                   help="a field to report (repeatable; default: every field of the store)")
    p.add_argument("--follow", action="store_true",
                   help="track the material point found in the first frame")
    p.add_argument("--json", action="store_true",
                   help="print a JSON array, one record per frame and line")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..view.probe import Prober, parse_point, table
    point = parse_point(args.at)          # a bad point is refused before anything is read
    model = load_model(args.model, args) if args.model is not None else None
    records = Prober(args.store, model, fields=args.fields).records(point, args.frames,
                                                                    follow=args.follow)
    if args.json:
        sys.stdout.write("[\n" + ",\n".join(json.dumps(r, allow_nan=False) for r in records)
                         + "\n]\n")
    else:
        print(table(records))
    return 0
