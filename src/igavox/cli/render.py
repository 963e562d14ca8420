"""``igavox render STORE [--view view.json] [--frames a:b:s] [--size WxH] -o OUT``.

OUT is a ``.png`` (one frame), a movie (``.mp4`` through imageio-ffmpeg, ``.gif``)
or a folder (one PNG per frame, resumable: finished frames are skipped).
Every file is written under a temporary name in its folder and renamed.
"""

from __future__ import annotations

import shlex
import os
import time

from ..errors import IgavoxError
from ..render.files import MOVIES, Movie, prepare_folder, write_png
from ..selection import parse_frames


def add_parser(sub) -> None:
    p = sub.add_parser(
        "render", help="render a voxel store to PNG frames or a movie (offline ray caster)",
        description="Ray cast the frames of a voxel store with a view spec (docs/view.md) "
        "into a PNG, a movie (.mp4, .gif) or a folder of PNGs. Writing a folder resumes: "
        "frames already there are skipped.")
    p.add_argument("store", metavar="STORE", help="voxel store (.zarr)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="out.png (one frame), out.mp4, out.gif, or DIR/ (a PNG per frame)")
    p.add_argument("--view", default=None, metavar="VIEW.json",
                   help="view spec (default: the store's default view)")
    p.add_argument("--frames", default=None, metavar="START:STOP:STEP",
                   help="stored frames (default: the view's frames; for a .png its frame)")
    p.add_argument("--size", default=None, metavar="WxH",
                   help="image size (default: the view's size, else 1920x1080)")
    p.add_argument("--field", default=None, help="field shown (overrides the view's)")
    p.add_argument("--fps", type=float, default=None, help="movie frame rate (default: the "
                   "view's fps)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a folder's frames rendered with another view")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def parse_size(text: str | None):
    if text is None:
        return None
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = None
    if not sep or size is None or not (1 <= size[0] <= 16384 and 1 <= size[1] <= 16384):
        raise IgavoxError(f"--size {text!r}: expected WIDTHxHEIGHT such as 1920x1080 "
                          "(1 to 16384 each)")
    return size


def run(args) -> int:
    from ..output import prepare_target, target_lock, writing
    out = args.output
    ext = os.path.splitext(out.rstrip("/"))[1].lower()
    is_dir = out.endswith(("/", os.sep)) or os.path.isdir(out) or not ext
    if not is_dir and ext not in (".png",) + MOVIES:
        raise IgavoxError(f"-o {out!r}: expected a .png, .mp4, .gif or a folder (DIR/)")
    if args.fps is not None and not 0 < args.fps <= 1000:
        raise IgavoxError(f"--fps {args.fps}: expected a rate in (0, 1000]")
    if args.fps is not None and (is_dir or ext not in MOVIES):
        raise IgavoxError("--fps applies to a movie (.mp4, .gif), not to PNG frames")
    full = prepare_target(out, inputs=[args.store] + ([args.view] if args.view else []))
    if not is_dir and os.path.isdir(full):
        raise IgavoxError(f"-o {out!r}: is a folder; give a file name or end it with /")
    with target_lock(full), writing(out):
        return _render(args, out, ext, is_dir)


def _render(args, out: str, ext: str, is_dir: bool) -> int:
    from ..render import Renderer
    from ..store import VoxelStore
    from ..view import ViewSpec
    from .progress import Progress
    store = VoxelStore.open(args.store)
    spec = ViewSpec.from_json(args.view) if args.view else ViewSpec()
    if args.field is not None:
        spec = spec.replace(field=args.field)
    if not args.view:            # the viewer's first view: the frame and range that show most
        from ..view.defaults import first_view
        spec = first_view(store, spec)
    size = parse_size(args.size)
    n = store.n_frames
    if args.frames is not None:
        frames = parse_frames(args.frames, n, of="store")
    elif ext == ".png" and not is_dir:
        frames = [spec.frame]
    else:
        frames = spec.frames.indices(n)
        if not frames:
            raise IgavoxError(f"{args.view or 'view'}: frames select no frame of the store's "
                              f"{n}")
    if ext == ".png" and not is_dir and len(frames) != 1:
        raise IgavoxError(f"-o {out!r}: a .png holds one frame, --frames selects "
                          f"{len(frames)}; write a folder (DIR/) or a movie")
    if frames[0] >= n:
        raise IgavoxError(f"{args.view + ': ' if args.view else ''}{store.path}: frame "
                          f"{frames[0]} out of range ({n} frames)")
    done = store.done_frames()
    missing = [i for i in frames if not done[i]]
    if missing:
        raise IgavoxError(f"{store.path}: frames {missing[:10]} are not written yet "
                          "(finish voxelizing first)")
    try:
        renderer = Renderer(store, spec.replace(frame=frames[0]), size=size)
    except IgavoxError as exc:         # the view does not fit this store: say which view
        if args.view:
            raise IgavoxError(f"{args.view}: {exc}") from None
        raise
    fps = args.fps or renderer.spec.fps
    progress = Progress(args.quiet)
    todo = frames
    if is_dir:
        view_text = renderer.spec.replace(size=list(renderer.size)).to_json()
        prepare_folder(out, view_text, args.overwrite)
        todo = [i for i in frames if not os.path.exists(os.path.join(out,
                                                                      f"frame_{i:05d}.png"))]
    movie = Movie(out, fps) if ext in MOVIES and not is_dir else None
    t_start = time.perf_counter()
    try:
        for c, i in enumerate(todo):
            img = renderer.image(i)
            if movie is not None:
                movie.add(img)
            elif is_dir:
                write_png(img, os.path.join(out, f"frame_{i:05d}.png"))
            else:
                write_png(img, out)
            progress(c + 1, len(todo), (time.perf_counter() - t_start) / (c + 1))
    except BaseException as exc:
        if movie is not None:
            movie.abort(exc)
        raise
    if movie is not None:
        movie.finish()
    w, h = renderer.size
    skipped = len(frames) - len(todo)
    print(f"{out}: {len(todo)} frame{'s' if len(todo) != 1 else ''} of {w}x{h} rendered"
          + (f" ({skipped} already there)" if skipped else "")
          + (f" in {time.perf_counter() - t_start:.1f} s" if todo else ""))
    # the next step: the same store, interactive (rotate, slice, recolour while it plays)
    print(f"open it in the viewer: igavox view {shlex.quote(args.store)} --open")
    return 0
