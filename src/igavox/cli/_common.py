"""Options and model loading shared by the subcommands."""

from __future__ import annotations

import json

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


def load_model(path, args):
    """Load ``path`` (``demo:NAME`` builds a demo) with the shared CLI options."""
    from .. import demos
    from ..io import load
    if isinstance(path, str) and path.startswith("demo:"):
        given = [o for o, v in (("--option", args.reader_options),
                                ("--field-files", args.field_files),
                                ("--format", args.format)) if v]
        if given:
            raise IgavoxError(f"{path}: {given[0]} does not apply to a demo (it reads no file)")
        return demos.build(path[5:])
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
    return load(path, format=args.format, **options)
