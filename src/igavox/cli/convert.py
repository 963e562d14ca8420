"""``igavox convert IN -o OUT``: any readable model to igavox's native HDF5 format."""

from __future__ import annotations

from ._common import add_load_options, check_output, input_files, load_model


def add_parser(sub) -> None:
    p = sub.add_parser("convert", help="convert a model (or a time series) to the native "
                       "igavox HDF5 format",
                       description="Read a model in any supported format and write it as "
                       "igavox's native HDF5 model (docs/native-format.md), frame by frame. "
                       "OUT is never one of the inputs; an existing OUT is replaced only "
                       "with --overwrite and only when it is an igavox model.")
    p.add_argument("models", nargs="+", metavar="IN",
                   help="input file(s), a glob pattern, or demo:NAME")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output .igv file")
    p.add_argument("--compression", choices=("gzip", "lzf"), default=None)
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT if it exists (only an igavox model file)")
    add_load_options(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from ..io import save
    src = args.models if len(args.models) > 1 else args.models[0]
    # before reading (fast), and again with the files the reader found itself
    check_output(args.output, input_files(src, args), overwrite=args.overwrite)
    model = load_model(src, args)
    check_output(args.output, input_files(src, args, model), overwrite=args.overwrite)
    save(model, args.output, compression=args.compression)
    print(f"wrote {args.output}: {model.n_patches} patches, {model.n_control_points} control "
          f"points, {model.n_frames} frames, fields {', '.join(model.fields) or 'none'}")
    return 0
