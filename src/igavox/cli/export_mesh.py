"""``igavox export-mesh MODEL -o out.vtu|out.vtkhdf [--frames a:b:s]``."""

from __future__ import annotations

import sys

from ._common import add_load_options, input_files, load_model


def add_parser(sub) -> None:
    p = sub.add_parser(
        "export-mesh", help="write the model's Bézier elements as VTK Bézier hexahedra",
        description="Write the Bézier extraction of a model as VTK_BEZIER_HEXAHEDRON cells "
        "(HigherOrderDegrees, RationalWeights) with its fields at the cell points, over "
        "time: out.vtu (one .vtu per frame and a .pvd) or out.vtkhdf (one transient "
        "file). ParaView then shows the exact geometry. See docs/ecosystem.md.")
    p.add_argument("models", nargs="+", metavar="MODEL",
                   help="model file, glob, several files with --series, or demo:NAME")
    p.add_argument("-o", "--output", required=True, metavar="PATH",
                   help="out.vtu (writes out.pvd and out/) or out.vtkhdf")
    p.add_argument("--frames", default=None, metavar="START:STOP:STEP")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_load_options(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from ..export.mesh_write import write_mesh
    from ..selection import parse_frames
    from .progress import Progress
    from ..output import prepare_target
    src = args.models if len(args.models) > 1 else args.models[0]
    prepare_target(args.output, inputs=input_files(args.models, args))
    model = load_model(src, args)
    frames = parse_frames(args.frames, model.n_frames)
    rep = write_mesh(model, args.output, frames=frames, overwrite=args.overwrite,
                     progress=Progress(args.quiet), inputs=input_files(args.models, args, model))
    print(f"{rep.path}: {rep.frames_written + rep.frames_skipped} frames "
          f"({rep.frames_skipped} already written, {rep.frames_written} now), "
          f"{model.n_elements} Bézier hexahedra, {rep.seconds:.2f} s")
    for note in rep.notes:
        print(f"field {note}: not exported (not exact on the cells)", file=sys.stderr)
    if rep.format == "vtkhdf" and model.rational:
        print("note: vtkHDFReader (VTK 9.7) does not mark 'RationalWeights' as the rational "
              "weights; for this rational model use .vtu, or assign them after reading "
              "(docs/ecosystem.md)", file=sys.stderr)
    return 0
