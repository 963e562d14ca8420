"""``igavox voxelize MODEL -r 256 -o out.zarr [options]``."""

from __future__ import annotations

from ._common import add_load_options, input_files, load_model, model_record
from .progress import Progress


def add_parser(sub) -> None:
    p = sub.add_parser(
        "voxelize", help="voxelize a model's frames into a resumable Zarr store",
        description="Voxelize the frames of a model (owner labels, fields) into a Zarr v3 "
        "store (docs/store.md). Running the same command again resumes from the frames "
        "already written.")
    p.add_argument("models", nargs="+", metavar="MODEL",
                   help="model file, glob, several files with --series, or demo:NAME")
    p.add_argument("-o", "--output", required=True, metavar="STORE", help="output .zarr")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-r", "--resolution", type=int, default=None, metavar="N",
                   help="voxels along the longest side of the bounding box (default 256)")
    g.add_argument("--voxel-size", type=float, default=None, metavar="H")
    p.add_argument("--padding", type=int, default=1, help="empty voxels on every side")
    p.add_argument("--ray-axis", choices=("x", "y", "z"), default="z",
                   help="direction of the ray grid (default z)")
    p.add_argument("--intersect", choices=("watertight", "newton"), default="watertight",
                   help="ray/face intersection method (default watertight)")
    p.add_argument("--interp", choices=("exact", "shepard", "nearest"), default="exact",
                   help="field values per voxel (default exact)")
    p.add_argument("--field", dest="fields", action="append", default=None,
                   metavar="NAME[:QUANTITY]",
                   help="field to store, e.g. strain:von_mises or velocity:magnitude; "
                   "repeatable (default: every field with its default quantity)")
    p.add_argument("--shepard-power", type=float, default=None,
                   help="inverse-distance exponent of --interp shepard (default 2)")
    p.add_argument("--tolerance", type=float, default=1e-6,
                   help="intersection tolerance relative to the model size")
    p.add_argument("--seed", type=int, default=0, help="seed of Newton re-initialisations")
    p.add_argument("--frames", default=None, metavar="START:STOP:STEP")
    p.add_argument("--mode", choices=("sequential", "batch"), default="sequential")
    p.add_argument("--memory-limit", default=None, metavar="SIZE",
                   help="memory for frames in flight in batch mode (e.g. 500MB, 512M, 4G, "
                   "2GiB or bytes; default 2G)")
    p.add_argument("--slab-rows", type=int, default=None, metavar="N",
                   help="compute each frame in slabs of N rows of rays (0: never; default: "
                   "when a whole frame does not fit the memory or, in batch mode, "
                   "--memory-limit; as thick as fit); bit-identical either way")
    p.add_argument("--time-unit", default=None, metavar="UNIT",
                   help="unit of the model's frame times (s, ms, ...) when its file does "
                   "not say; recorded in the store (OME axes, exports, viewer)")
    p.add_argument("--dtype", choices=("float32", "float16"), default="float32")
    p.add_argument("--store-xi", action="store_true",
                   help="keep parametric coordinates (lets `igavox fields add` work later)")
    p.add_argument("--levels", default=None, metavar="N|auto",
                   help="resolution levels of the labels and fields, each 2x coarser "
                   "(default auto: down to 33-64 voxels on the longest side; 1: no pyramid; "
                   "a resumed store keeps its own unless this is given)")
    p.add_argument("--shards", choices=("auto", "frame", "none"), default=None,
                   help="one shard per frame of --chunks bricks: auto (the default: frames "
                   "over 64 MiB), frame (always) or none (one chunk per frame up to 1 GiB)")
    p.add_argument("--chunks", type=int, default=None, metavar="N",
                   help="edge of a shard's inner chunks in voxels (default 128)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing store made with other settings (one with the "
                   "same settings is resumed, not replaced)")
    p.add_argument("--wait", action="store_true",
                   help="wait for another process writing the same store to finish "
                   "(default: fail at once, naming its pid)")
    p.add_argument("--dask", default=None, metavar="ADDRESS|local:N",
                   help="spread the frames over a Dask cluster: a scheduler address "
                   "(tcp://host:8786) or local:N worker processes; workers write into the "
                   "same store, which every worker must see (needs igavox[dask])")
    p.add_argument("--backend", choices=("cpu", "cuda", "auto"), default="cpu",
                   help="where infill, inversion and fields run: cpu, cuda (an NVIDIA GPU, "
                   "needs igavox[cuda]) or auto (the GPU when one is usable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_load_options(p)
    p.set_defaults(run=run)


def _store_layout(args) -> dict:
    """The ``--levels``, ``--shards``, ``--chunks`` given, as :class:`~igavox.store.StoreSpec`
    keys (those not given: the defaults, or a resumed store's own)."""
    from ..errors import IgavoxError
    out = {}
    if args.levels is not None:
        levels = None
        if args.levels != "auto":
            try:
                levels = int(args.levels)
            except ValueError:
                levels = 0
            if levels < 1:
                raise IgavoxError(f"--levels {args.levels!r}: expected a positive integer "
                                  "or auto")
        out["levels"] = levels
    if args.chunks is not None:
        if not 8 <= args.chunks <= 1024:
            raise IgavoxError(f"--chunks {args.chunks}: expected 8 to 1024 voxels")
        out["chunks"] = args.chunks
    if args.shards is not None:
        out["shards"] = args.shards
    return out


def _slab_rows(n: int | None) -> int | None:
    from ..errors import IgavoxError
    if n is not None and n < 0:
        raise IgavoxError(f"--slab-rows {n}: expected 0 (no slabs) or a positive number "
                          "of rows")
    return n


def parse_bytes(text: str) -> int:
    """``--memory-limit`` in bytes (:func:`igavox.sizes.parse_size`; at least 1 MB)."""
    from ..sizes import parse_size
    return parse_size(text, option="--memory-limit", minimum=10 ** 6)


def _time_unit(text: str, model) -> str:
    """``--time-unit``: a unit name; refused where the model's file gives another."""
    from ..errors import IgavoxError
    unit = text.strip()
    if not unit or not unit.isprintable() or len(unit) > 40:
        raise IgavoxError(f"--time-unit {text!r}: expected a unit name such as s or ms")
    known = str(model.metadata.get("time_unit") or "")
    if known and known != unit:
        raise IgavoxError(f"--time-unit {unit}: the model gives its times in {known}")
    return unit


def format_table(report) -> str:
    """Per-phase timing table like the paper's Tables 3 and 4."""
    n = max(report.frames_written, 1)
    rows = [("phase", "total s", "s/frame")]
    for k, v in report.seconds_per_phase.items():
        rows.append((k.replace("_", " "), f"{v:.3f}", f"{v / n:.4f}"))
    total = sum(report.seconds_per_phase.values())
    rows.append(("total", f"{total:.3f}", f"{total / n:.4f}"))
    # what the user waited: less than the total when the store writes ran beside the
    # compute (or, with --dask, the workers ran side by side)
    wall = report.wall_seconds
    if wall > 0:
        rows.append(("wall", f"{wall:.3f}", f"{wall / n:.4f}"))
        if report.hidden_seconds > 0:
            h = report.hidden_seconds
            rows.append(("hidden (overlap)" if not report.dask else "hidden (parallel)",
                         f"{h:.3f}", f"{h / n:.4f}"))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"{a:<{w}}  {b:>10}  {c:>10}" for a, b, c in rows)


def _source(src, args, model) -> dict:
    """How this run loaded its input, absolute paths: recorded in the store (the exact
    values of `igavox probe` and `view` find the model by it) and loaded again by Dask
    workers (:func:`igavox.io.recorded.load_recorded`).  A demo's is its recipe, as
    a demo voxelized in Python records it."""
    from ..io.recorded import source_of
    record = source_of(model) or model_record(src, args, absolute=True)
    record["time_unit"] = args.time_unit
    return record


def run(args) -> int:
    from ..errors import IgavoxError
    from ..output import refuse_inside, refuse_inside_store
    if args.memory_limit is not None and args.mode != "batch":
        raise IgavoxError("--memory-limit applies to --mode batch (a sequential run holds "
                          "one frame)")
    if args.shepard_power is not None and args.interp != "shepard":
        raise IgavoxError(f"--shepard-power applies to --interp shepard, not --interp "
                          f"{args.interp}")
    from ..store import fsio
    src = args.models if len(args.models) > 1 else args.models[0]
    args.output = fsio.normalize(args.output)
    local = not fsio.is_url(args.output)     # (object storage: nothing to be inside of)
    if local:
        refuse_inside([args.output], input_files(args.models, args))
        refuse_inside_store(args.output)
    from ..demos import DEMOS
    from ..voxelize.options import VoxelizeOptions
    res = 256 if args.resolution is None else args.resolution
    options = VoxelizeOptions(
        resolution=None if args.voxel_size is not None else res, voxel_size=args.voxel_size,
        padding=args.padding, ray_axis=args.ray_axis, intersect=args.intersect,
        interp=args.interp, fields=None if args.fields is None else tuple(args.fields),
        shepard_power=2.0 if args.shepard_power is None else args.shepard_power,
        tolerance=args.tolerance, seed=args.seed, store_xi=args.store_xi)
    settings = {"options": options, "layout": _store_layout(args),
                "memory_limit": parse_bytes(args.memory_limit or "2G")}
    model_record(src, args)          # the options that do not apply to the input, refused
    cluster = None
    if isinstance(src, str) and src.startswith("demo:") and src[5:] in DEMOS:
        # a demo takes seconds to build and has no input to refuse: the local cluster
        # starts first, beside it (a model read from files is read first: a bad file
        # then fails at once, not after a cluster's start and shutdown)
        from ..voxelize.jobs.cluster_use import start_cluster_early
        cluster = start_cluster_early(args.dask, args.output, mode=args.mode,
                                      backend=args.backend, wait=args.wait)
    try:
        return _voxelize(args, src, local, cluster, **settings)
    except BaseException:
        # a bad model, found while the cluster was still starting, or Ctrl-C
        if cluster is not None:
            cluster.close(stopped=True)
        raise


def _voxelize(args, src, local: bool, cluster, *, options, layout, memory_limit) -> int:
    import functools
    from ..io.recorded import load_recorded
    from ..output import refuse_inside
    from ..selection import parse_frames
    from ..voxelize.jobs.run import run_voxelize
    model = load_model(src, args)
    if local:
        refuse_inside([args.output], input_files(args.models, args, model))
    if args.time_unit is not None:
        model.metadata["time_unit"] = _time_unit(args.time_unit, model)
    frames = parse_frames(args.frames, model.n_frames)
    source = _source(src, args, model)
    report = run_voxelize(model, args.output, options=options, frames=frames, mode=args.mode,
                          memory_limit=memory_limit,
                          dtype=args.dtype,
                          overwrite=args.overwrite, wait=args.wait,
                          progress=Progress(args.quiet), dask=args.dask,
                          loader=(functools.partial(load_recorded, source) if args.dask
                                  else None), source=source,
                          backend=args.backend, store_layout=layout, cluster=cluster,
                          slab_rows=_slab_rows(args.slab_rows))
    g = report.grid
    if report.how == "kept":
        print(f"{report.store}: --overwrite: the store has the same settings, so it is "
              "resumed, not replaced")
    print(f"{report.store}: {report.frames_total} frames "
          f"({report.frames_resumed} already written, {report.frames_written} now), grid "
          f"{g['shape'][0]}x{g['shape'][1]}x{g['shape'][2]} voxels of {g['spacing']:.4g}, "
          f"rays along {g['ray_axis']}")
    if not report.frames_written:
        print(f"{report.store}: nothing to do, every frame is written")
    s = report.stats
    # totals over every done frame of the store, not only those written now
    print(f"store totals over {s['frames']} frames: "
          f"inside voxels {s['inside_voxels']}, parity defects {s['parity_defects']}, "
          f"overlapping voxels {s['overlap_voxels']}, inversion failures "
          f"{s['inversion_failures']} (NaN in the fields, status in flags; and "
          f"{s['extended_voxels']} centres just outside their patch, on its extension)")
    if s["folded_frames"]:
        frames = sorted(s["folded_frames"])
        patches = sorted({p for v in s["folded_frames"].values() for p in v})
        print(f"FOLDED patches {', '.join(map(str, patches))} (det J changes sign) in frames "
              f"{', '.join(map(str, frames[:12]))}{' ...' if len(frames) > 12 else ''}: "
              "their voxels are not trustworthy")
    for o in s["overlapping_patches"][:12]:
        frames = o["frames"]
        print(f"OVERLAPPING patches {o['patches'][0]} and {o['patches'][1]}: {o['voxels']} "
              f"voxels in {len(frames)} frames ({', '.join(map(str, frames[:12]))}"
              f"{' ...' if len(frames) > 12 else ''}); each such voxel keeps one of the "
              "two labels")
    if len(s["overlapping_patches"]) > 12:
        print(f"... and {len(s['overlapping_patches']) - 12} more overlapping patch pairs")
    if report.dask:
        d = report.dask
        setup = d["setup_seconds"].values()
        print(f"dask ({d['cluster']}, {d['address']}): {len(d['workers'])} workers wrote "
              f"frames ({', '.join(f'{w} {n}' for w, n in sorted(d['workers'].items()))}); "
              f"setup once per worker {min(setup, default=0):.2f}-{max(setup, default=0):.2f} s")
    slabs = (report.memory or {}).get("slab_rows")
    if slabs and report.frames_written:
        beside = ("each written beside the next one's compute"
                  if report.memory.get("slab_overlap") else "one at a time")
        print(f"frames in slabs: written {slabs[0]} rows at a time, computed {slabs[1]}, "
              f"{beside} (a whole frame does not fit the memory or --memory-limit, or "
              "--slab-rows)")
    if report.frames_written:
        print(f"backend: {report.backend}")
        print(format_table(report))
    return 0
