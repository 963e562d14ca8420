"""``igavox fields add STORE MODEL --field F``: add a field without voxelizing again."""

from __future__ import annotations

from ._common import add_load_options, load_model


def add_parser(sub) -> None:
    p = sub.add_parser("fields", help="add fields to an existing store (needs --store-xi)",
                       description="Evaluate more fields of the model at the parametric "
                       "coordinates kept in a store (voxelized with --store-xi).")
    fsub = p.add_subparsers(dest="action", metavar="ACTION")
    fsub.required = True
    a = fsub.add_parser("add", help="add fields")
    a.add_argument("store", metavar="STORE")
    a.add_argument("models", nargs="+", metavar="MODEL")
    a.add_argument("--field", dest="fields", action="append", required=True,
                   metavar="NAME[:QUANTITY]")
    a.add_argument("--dtype", choices=("float32", "float16"), default="float32")
    a.add_argument("--overwrite", action="store_true",
                   help="recompute a field added before (even with the same settings)")
    a.add_argument("--wait", action="store_true",
                   help="wait for another writer of the store instead of failing")
    add_load_options(a)
    a.set_defaults(run=run)


def run(args) -> int:
    from ..voxelize.jobs.add_fields import add_fields
    src = args.models if len(args.models) > 1 else args.models[0]
    model = load_model(src, args)
    added, kept = add_fields(args.store, model, args.fields, dtype=args.dtype,
                             overwrite=args.overwrite, wait=args.wait)
    if added:
        print(f"{args.store}: added {', '.join(added)}")
    if kept:
        print(f"{args.store}: {', '.join(kept)} already added with the same settings; "
              "nothing to do")
    return 0
