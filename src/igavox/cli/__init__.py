"""``igavox`` command line: ``main(argv=None)`` with subcommands.

Every user error (bad file, bad option) ends as one line on stderr and exit
code 2, without a traceback.  Subcommands live in their own modules and
register through :data:`COMMANDS`; each exposes ``add_parser(subparsers)``
and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import codecs
import contextlib
import importlib
import os
import sys

from ..errors import IgavoxError
from ..output.h5guard import inside_hdf5_callback   # here: no import in a signal handler

__all__ = ["main", "COMMANDS"]

#: subcommand -> module (inside this package)
COMMANDS = {
    "info": ".info",
    "convert": ".convert",
    "demo": ".demo",
    "voxelize": ".voxelize",
    "fields": ".fields",
    "export": ".export",
    "export-mesh": ".export_mesh",
    "check": ".check",
    "view": ".view",
    "publish": ".publish",
    "render": ".render",
    "probe": ".probe",
    "warmup": ".warmup",
}


#: commands that write frames and resume where a stopped run left off
_RESUMABLE = {"voxelize", "fields", "export", "export-mesh", "render", "check", "convert",
              "publish"}

#: commands whose kernels a cold cache compiles in parallel before they run
_PRECOMPILED = {"voxelize": "voxelize"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2: argparse's own convention
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from ..version import __version__
    parser = _Parser(prog="igavox", description="Isogeometric analysis results to "
                     "animated voxel volumes.")
    parser.add_argument("--version", action="version", version=f"igavox {__version__}")
    parser.add_argument("--storage-option", action="append", default=[], metavar="KEY=VALUE",
                        help="an fsspec option for stores at URLs (s3://, gs://, https://), "
                        "e.g. endpoint_url=http://127.0.0.1:9000 or anon=true; repeatable; "
                        "before the command (docs/store.md, Object storage)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, mod in COMMANDS.items():
        importlib.import_module(mod, __name__).add_parser(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be: every writer cleans up as for Ctrl-C."""


def _on_stop(signum, frame):
    """Ctrl-C and SIGTERM as exceptions, except inside a C library's callback into
    Python (HDF5 writing through :class:`~igavox.output.GuardedFile`), which an
    exception would leave half-done: there the signal is sent again a moment later,
    until it lands where it can stop the command."""
    global _held
    if _finished or _stopping:    # the command has ended or is reporting its stop:
        return                    # its outcome stands (a second Ctrl-C changes nothing)
    if inside_hdf5_callback(frame):
        _held = signum
        _send_later(signum, lambda: _held == signum and not _finished)
        return
    _held = None
    raise _stop_for(signum)


def _stop_for(signum) -> KeyboardInterrupt:
    import signal
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _send_later(signum, check=lambda: True) -> None:
    """Send ``signum`` to the main thread again in 10 ms (from a timer thread: a
    signal sent from a handler or hook would run there, where it is held or
    dropped), unless ``check()`` is then false."""
    import signal
    import threading

    def send():
        if check():
            if hasattr(signal, "pthread_kill"):    # wakes the main thread from a wait
                signal.pthread_kill(threading.main_thread().ident, signum)
            else:
                import _thread
                _thread.interrupt_main(signum)
    timer = threading.Timer(0.01, send)
    timer.daemon = True
    timer.start()


def printable(text: str) -> str:
    """``text`` with the undecodable bytes of file names (surrogate escapes) as ``\\xNN``."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def _say(text: str) -> None:
    print(printable(text), file=sys.stderr)


def _escape_names(exc: UnicodeEncodeError):
    # a byte of a file name that was not UTF-8 arrives as a lone surrogate U+DC80..DCFF
    bad = exc.object[exc.start:exc.end]
    return "".join(f"\\x{ord(c) - 0xDC00:02x}" if 0xDC80 <= ord(c) <= 0xDCFF
                   else c.encode("ascii", "backslashreplace").decode() for c in bad), exc.end


codecs.register_error("igavox-names", _escape_names)


@contextlib.contextmanager
def _safe_streams():
    """Print file names that are not valid in the terminal's encoding escaped (a
    non-UTF-8 name under a strict UTF-8 locale), instead of failing on them."""
    saved = []
    for stream in (sys.stdout, sys.stderr):
        errors = getattr(stream, "errors", None)
        if errors is not None and hasattr(stream, "reconfigure"):
            with contextlib.suppress(ValueError, OSError):
                stream.reconfigure(errors="igavox-names")
                saved.append((stream, errors))
    try:
        yield
    finally:
        for stream, errors in saved:
            with contextlib.suppress(ValueError, OSError):
                stream.reconfigure(errors=errors)


def main(argv=None, *, _restore_handlers: bool = True) -> int:
    """Run the command line; returns the exit code (0 ok, 2 user error, 130/143 stopped).

    (The console script keeps igavox's signal handlers until the process ends, so that
    a Ctrl-C after the command is over changes nothing.)
    """
    import signal
    previous = {}
    if threading_main():
        previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, _on_stop)
        # Ctrl-C only where Python's own handler is in place (not where it is ignored,
        # as for a command started in the background)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, _on_stop)
    global _stopping, _finished, _held
    _stopping = _finished = False
    _held = None
    hook = sys.unraisablehook
    sys.unraisablehook = _stop_not_dropped(hook)
    try:
        with _safe_streams():
            return _main(argv)
    finally:
        _finished = True      # a stop still held (timer pending) is not sent any more
        sys.unraisablehook = hook
        if _restore_handlers:
            for signum, handler in previous.items():
                signal.signal(signum, handler)


_stopping = False     # set once a stop is being reported
_finished = False     # set once the command has run to its end (or stopped)
_held = None          # a stop held while HDF5 was inside a callback, not yet raised


def _stop_not_dropped(previous):
    """An unraisable-exception hook under which a Ctrl-C or SIGTERM is never lost.

    A stop that lands in a finalizer or a gc callback (h5py closing a file, a
    zarr coroutine collected) cannot propagate: Python would print "Exception
    ignored in ..." with a traceback and go on as if no signal had come.  Here
    the signal is sent to the main thread again instead, a moment later (sent from
    the hook itself, its handler would run inside the hook and be dropped again),
    where it stops the command with its one line.  Once the command is stopping,
    or after the hook is taken down, a further one is dropped.
    """
    import signal

    def hook(info):
        if not isinstance(info.exc_value, KeyboardInterrupt):
            previous(info)
            return
        signum = signal.SIGTERM if isinstance(info.exc_value, Terminated) else signal.SIGINT
        _send_later(signum, lambda: not _stopping and sys.unraisablehook is hook)
    return hook


def _main(argv) -> int:
    global _finished
    command = "igavox"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = f"igavox {args.command}"
        if args.storage_option:
            _storage_options(args.storage_option)
        if args.command == "warmup":
            return int(args.run(args) or 0)
        if args.command in _PRECOMPILED:   # a cold cache: compile in parallel first
            from ._common import precompile
            precompile(_PRECOMPILED[args.command])
        from ..jit import compile_notice
        with compile_notice():  # a first run on this machine compiles the kernels: say so
            code = int(args.run(args) or 0)
        _finished = True
        if _held is not None:   # a stop came during the last write: report it
            return _stopped(command, _stop_for(_held))
        if sys.stdout is not None:     # a full standard output fails here, not at exit
            sys.stdout.flush()
        return code
    except IgavoxError as exc:
        _say(f"{command}: error: {exc}")
        return 2
    except MemoryError:
        _say(f"{command}: error: out of memory (the input is too large for this machine, or "
             "`ulimit -v` is too small)")
        return 2
    except BrokenPipeError:  # e.g. `igavox info ... | head`
        _drop_stdout()
        return 0
    except OSError as exc:     # the environment, not igavox: a full or closed output...
        where = exc.filename or "standard output"
        _drop_stdout()
        _say(f"{command}: error: {where}: {exc.strerror or exc}")
        return 2
    except Exception as exc:
        # Ctrl-C while a C extension was being imported (numba's) surfaces as its
        # ImportError, with the KeyboardInterrupt as its context: still a Ctrl-C
        stop = _interruption(exc)
        if stop is None:
            raise
        return _stopped(command, stop)
    except KeyboardInterrupt as exc:
        return _stopped(command, exc)


def _storage_options(items) -> None:
    """``--storage-option KEY=VALUE``s into the environment (JSON values where they
    parse: ``anon=true``, ``default_block_size=1000``), where every store path of this
    process and its workers (Dask) finds them."""
    import json
    import os
    from ..store.fsio import OPTIONS_ENV, storage_options
    opts = storage_options()
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise IgavoxError(f"--storage-option {item!r}: expected KEY=VALUE")
        try:
            opts[key.strip()] = json.loads(value)
        except ValueError:
            opts[key.strip()] = value
    os.environ[OPTIONS_ENV] = json.dumps(opts)


def _interruption(exc: BaseException) -> KeyboardInterrupt | None:
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, KeyboardInterrupt):
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


def _stopped(command: str, exc: KeyboardInterrupt) -> int:
    """The line of a command stopped by Ctrl-C or SIGTERM, and its exit code."""
    import logging
    import warnings
    global _stopping
    _stopping = True
    # a stop that lands inside zarr's synchronous wrapper leaves the coroutine it had
    # made unawaited, and Python warns when it is collected (here, or at exit): noise
    # after the one line that says what happened
    warnings.filterwarnings("ignore", message="coroutine .* was never awaited",
                            category=RuntimeWarning)
    # and the tasks it left pending on zarr's event loop log "Task was destroyed but it
    # is pending!" with their coroutines when they are collected
    logging.getLogger("asyncio").addFilter(_no_pending_task_report)
    what = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
    # stopped before the command was known (while starting): say it all the same
    writes = command == "igavox" or command.split(" ")[-1] in _RESUMABLE
    _say(f"{command}: {what}" + ("; finished frames are kept, run the same command "
                                 "again to resume" if writes else ""))
    return 143 if isinstance(exc, Terminated) else 130


def _no_pending_task_report(record) -> bool:
    return not str(record.msg).startswith("Task was destroyed but it is pending")


def _drop_stdout() -> None:
    """Point standard output at /dev/null, so that the interpreter's final flush of
    what could not be written does not fail a second time."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def threading_main() -> bool:
    """Whether this is the main thread (only it may install signal handlers)."""
    import threading
    return threading.current_thread() is threading.main_thread()


def _entry() -> None:  # pragma: no cover - console script
    code = main(_restore_handlers=False)
    # The interpreter's shutdown runs full garbage collections over everything the
    # command imported and built (numba's typing tables, the model): 0.3-0.5 s of a
    # 2 s warm run.  Every output is written and closed by now, so freeze those
    # objects and let the process end without traversing them.  (So objects in
    # reference cycles are not finalized: a writer must close what it writes, as
    # every igavox writer does, never leave it to the garbage collector.)
    import gc
    gc.freeze()
    if code in (130, 143):
        # A Ctrl-C that passed through code an extension ran with PyRun_* (an import
        # under way, VTK's or HDF5's callbacks) leaves the interpreter's own "unhandled
        # KeyboardInterrupt" mark set, and Python then ends by SIGINT whatever the exit
        # status: a stopped command has cleaned up by now, so it ends here, with its
        # status.
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)
    sys.exit(code)
