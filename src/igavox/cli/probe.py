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
                   "values and point inversion (default: the input the store records, "
                   "when it is still there unchanged)")
    p.add_argument("--no-model", action="store_true",
                   help="no exact values: do not look for the store's recorded input")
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
    from ..errors import IgavoxError
    point = parse_point(args.at)          # a bad point is refused before anything is read
    if args.no_model and args.model is not None:
        raise IgavoxError("--model and --no-model: give one")
    model = load_model(args.model, args) if args.model is not None else None
    prober, note = Prober(args.store, model, fields=args.fields), None
    if model is None and not args.no_model:
        prober, note = _recorded(prober)
    records = prober.records(point, args.frames, follow=args.follow)
    if note:        # after the records: a refused request says only what is wrong
        print(f"igavox probe: note: {note}", file=sys.stderr)
    if args.json:
        sys.stdout.write("[\n" + ",\n".join(json.dumps(r, allow_nan=False) for r in records)
                         + "\n]\n")
    else:
        print(table(records))
    return 0


def _recorded(prober):
    """``(prober, note)``: the prober with the model of the store's recorded input when
    it can be had, else as it is and a note saying why."""
    from ..io.recorded import recorded_model
    model, note = recorded_model(prober.store)
    if model is None:
        return prober, note
    from ..view.probe import Prober
    return Prober(prober.store, model, fields=prober.names), None
