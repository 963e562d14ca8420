"""``igavox view STORE [--port 0] [--host 127.0.0.1] [--open] [--view view.json] [--model MODEL]``."""

from __future__ import annotations

import os
import sys
import threading

from ._common import add_load_options, load_model

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def add_parser(sub) -> None:
    p = sub.add_parser("view", help="open the WebGL2 viewer of a voxel store in the browser",
                       description="Serve the interactive viewer of a voxel store on a local "
                       "web server and print its URL; Ctrl-C stops it. The server reads only "
                       "inside STORE and listens on loopback unless --host says otherwise.")
    p.add_argument("store", metavar="STORE", help="voxel store (.zarr) written by igavox "
                   "voxelize")
    p.add_argument("--port", type=int, default=0, help="TCP port (default 0: a free one)")
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on (default "
                   "127.0.0.1; 0.0.0.0 exposes the store to the network)")
    p.add_argument("--open", action="store_true", help="open the URL in the default browser")
    p.add_argument("--view", default=None, metavar="VIEW.json",
                   help="initial view spec (as saved by the viewer's 'save view')")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="the model the store was voxelized from (file or demo:NAME; checked "
                   "against the store's input checksum): probes give exact values "
                   "(default: the input the store records, when it is still there unchanged)")
    p.add_argument("--no-model", action="store_true",
                   help="no exact values: do not look for the store's recorded input")
    add_load_options(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from ..errors import IgavoxError
    if not args.host.strip():
        raise IgavoxError("--host '': give an interface such as 127.0.0.1 (the default)")
    if not 0 <= args.port <= 65535:
        raise IgavoxError(f"--port {args.port}: must be 0..65535")
    try:
        from ..viewer.server import ViewerServer
    except ImportError as exc:   # aiohttp missing from a partial install
        raise IgavoxError(f"the viewer server needs aiohttp ({exc})") from None
    view = None
    if args.view is not None:
        from ..view.spec import ViewSpec
        view = ViewSpec.from_json(args.view)
    if args.no_model and args.model is not None:
        raise IgavoxError("--model and --no-model: give one")
    model = load_model(args.model, args) if args.model is not None else None
    if model is None and not args.no_model:
        model = _recorded(args.store)
    try:
        server = ViewerServer(args.store, host=args.host, port=args.port, view=view,
                              model=model).start()
    except IgavoxError as exc:
        if args.view is None or args.view in str(exc):
            raise
        raise IgavoxError(f"{args.view}: {exc}") from None    # the view does not fit the store
    print(f"igavox view: serving {args.store} at {server.url}  (Ctrl-C stops)", flush=True)
    if args.host not in LOOPBACK:
        print(f"igavox view: listening on {args.host}, not only on loopback: anyone who can "
              "reach this machine and has the URL's token can read the store", file=sys.stderr,
              flush=True)
    if args.open:
        import webbrowser
        webbrowser.open(server.url)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    # the interpreter's exit joins the server's worker threads, and one may be decoding a
    # frame or loading kernels for seconds more; the view writes nothing, so end now
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _recorded(path):
    """The model of the store's recorded input, or None (a note on stderr says why)."""
    from ..io.recorded import recorded_model
    from ..store import VoxelStore
    store = VoxelStore.open(path)
    try:
        model, note = recorded_model(store)
    finally:
        store.close()
    if note:
        print(f"igavox view: note: {note}", file=sys.stderr, flush=True)
    return model
