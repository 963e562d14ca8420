"""Options and model loading shared by the subcommands."""

from __future__ import annotations

import contextlib
import json
import os
import sys

from ..errors import IgavoxError


def add_load_options(p) -> None:
    p.add_argument("--series", action="store_true",
                   help="read all MODEL paths as the frames of one time series")
    p.add_argument("--format", default=None, help="force the input format (igavox, gismo, "
                   "cmiss)")
    p.add_argument("--field-files", dest="field_files", action="append", default=[],
                   metavar="NAME=PATTERN",
                   help="G+Smo field files (one per frame) for field NAME; repeatable")
    p.add_argument("--option", dest="reader_options", action="append", default=[],
                   metavar="KEY=JSON", help="extra reader option, e.g. deformed='\"Dependent\"'")


def model_record(path, args, *, absolute: bool = False) -> dict:
    """How ``path`` loads with the shared CLI options: a record of
    :mod:`igavox.io.recorded` (``absolute``: file paths made absolute, as a store
    keeps it)."""
    from ..io.recorded import source_record
    if isinstance(path, str) and path.startswith("demo:"):
        given = [o for o, v in (("--option", args.reader_options),
                                ("--field-files", args.field_files),
                                ("--format", args.format)) if v]
        if given:
            raise IgavoxError(f"{path}: {given[0]} does not apply to a demo (it reads no file)")
        return source_record(path, absolute=absolute)
    options = {}
    fields = {}
    for spec in args.field_files:
        name, sep, pattern = spec.partition("=")
        if not sep or not name:
            raise IgavoxError(f"--field-files {spec!r}: expected NAME=PATTERN")
        fields[name] = pattern
    if fields:
        options["fields"] = fields
    for spec in args.reader_options:
        key, sep, value = spec.partition("=")
        if not sep:
            raise IgavoxError(f"--option {spec!r}: expected KEY=JSON")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return source_record(path, format=args.format, options=options, absolute=absolute)


def load_model(path, args):
    """Load ``path`` (``demo:NAME`` builds a demo, from the user's cache once built)
    with the shared CLI options."""
    from ..io.recorded import load_recorded
    return load_recorded(model_record(path, args))


def input_files(specs, args, model=None) -> list[str]:
    """Every file a command reads: its MODEL paths and globs, the --field-files,
    and the files the reader reports in ``model.metadata["files"]`` (e.g. the
    .exelem found beside an .exnode)."""
    from ..io import resolve_paths
    out = []
    for spec in ([specs] if isinstance(specs, str) else list(specs)):
        if not str(spec).startswith("demo:"):
            out += resolve_paths(spec)
    for spec in args.field_files:
        pattern = spec.partition("=")[2]
        if pattern:
            with contextlib.suppress(IgavoxError):
                out += resolve_paths(pattern)
    if model is not None:
        for key in ("files", "original_files"):
            files = model.metadata.get(key)
            if isinstance(files, (list, tuple)):
                out += [str(f) for f in files]
    return out


def check_output(path: str, inputs, *, overwrite: bool) -> None:
    """Refuse to write a model file over an input or over a file not to replace.

    An existing ``path`` is replaced only with ``overwrite`` and only when it
    is an igavox model (a text file, a G+Smo XML or a store never is); never
    when it is one of ``inputs`` (e.g. ``convert self.xml -o self.xml``).
    """
    from ..io import native
    from ..output import prepare_target
    prepare_target(path, inputs=inputs, what="model")
    for p in inputs:
        with contextlib.suppress(OSError):
            if os.path.exists(path) and os.path.samefile(p, path):
                raise IgavoxError(f"{path}: is an input of this command; write to "
                                  "another file")
        if os.path.abspath(p) == os.path.abspath(path):
            raise IgavoxError(f"{path}: is an input of this command; write to another file")
    if not os.path.lexists(path):
        return
    if os.path.isdir(path):
        raise IgavoxError(f"{path}: is a directory")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(native.SIGNATURE))
    except OSError as exc:
        raise IgavoxError(f"{path}: exists and cannot be read ({exc.strerror or exc})") \
            from None
    if not native.sniff(path, head):
        raise IgavoxError(f"{path}: exists and is not an igavox model; igavox will not "
                          "replace it (remove it yourself or choose another name)")
    if not overwrite:
        raise IgavoxError(f"{path}: exists; pass --overwrite to replace it")


def precompile(group: str, *, stream=None) -> dict | None:
    """Compile a command group's cold kernels in parallel first, saying so on ``stream``.

    One line before (what, that it happens once, where the cache is), then a line per
    finished kernel and at least every 10 s (on a terminal, one updating line).
    """
    from ..jit import cache_dir
    from ..precompile import ensure_compiled
    from .progress import compile_progress
    stream = stream or sys.stderr

    def notice(n, jobs):
        print(f"igavox: compiling {n} numba kernels in {jobs} processes (once per machine "
              f"and Python version, one to three minutes on 2 cores; `igavox warmup` does it "
              f"ahead); cached in {cache_dir()}", file=stream, flush=True)

    progress = compile_progress(stream=stream)
    try:
        return ensure_compiled(group, notice=notice, progress=progress)
    finally:
        progress.close()
