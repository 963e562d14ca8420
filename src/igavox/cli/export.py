"""``igavox export STORE --format vti|vtkhdf|nrrd|raw -o PATH [options]``."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "export", help="export a voxel store for ParaView, 3D Slicer or a GPU renderer",
        description="Export frames of a voxel store: vti (one .vti per frame and a .pvd "
        "with the times), vtkhdf (one transient VTKHDF file), nrrd (per frame or 4-D), "
        "raw (flat frame arrays and a JSON header). Run the same command again to finish "
        "an interrupted export. See docs/ecosystem.md.")
    p.add_argument("store", metavar="STORE", help="voxel store (.zarr)")
    p.add_argument("--format", required=True, choices=("vti", "vtkhdf", "nrrd", "raw"))
    p.add_argument("-o", "--output", required=True, metavar="PATH",
                   help="vti: PATH.pvd and folder PATH/; vtkhdf: file; nrrd: folder; "
                   "raw: PATH.<array>.raw and PATH.json")
    p.add_argument("--field", dest="fields", action="append", default=None, metavar="F",
                   help="field to export; repeatable (default: every field and the labels)")
    p.add_argument("--labels", action="store_true", default=None,
                   help="export the patch labels (alone: only the labels)")
    p.add_argument("--frames", default=None, metavar="START:STOP:STEP",
                   help="stored frames to export (default: all)")
    p.add_argument("--layout", choices=("frames", "4d"), default=None,
                   help="nrrd: one file per frame (default) or one 4-D file per array")
    p.add_argument("--no-compress", dest="compress", action="store_const", const=False,
                   default=None, help="vti/vtkhdf: store the data uncompressed")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an export made with other settings")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..export import export_store
    from .progress import Progress
    from ..errors import IgavoxError
    options = {}
    if args.layout is not None and args.format != "nrrd":
        raise IgavoxError(f"--layout applies to --format nrrd, not {args.format}")
    if args.compress is not None and args.format not in ("vti", "vtkhdf"):
        raise IgavoxError(f"--no-compress applies to --format vti and vtkhdf, not "
                          f"{args.format}")
    if args.format in ("vti", "vtkhdf"):
        options["compress"] = args.compress is not False
    if args.format == "nrrd":
        options["layout"] = args.layout or "frames"
    rep = export_store(args.store, args.output, format=args.format, fields=args.fields,
                       labels=args.labels, frames=args.frames, overwrite=args.overwrite,
                       progress=Progress(args.quiet), **options)
    print(f"{rep.path}: {rep.format}, {rep.frames_written + rep.frames_skipped} frames "
          f"({rep.frames_skipped} already exported, {rep.frames_written} now), "
          f"{len(rep.files)} files, {rep.seconds:.2f} s")
    return 0
