"""Model readers and writers: one module per format, a small registry.

Each format module exposes ``read(path, **options) -> Model`` and, where it
can, ``write(model, path, **options)``, plus ``sniff(path, head: bytes) ->
bool`` that recognizes its files by content.  Formats never import each
other.  :func:`load` picks the format by content first, extension second.

``"demo:NAME"`` builds a built-in demo (:mod:`igavox.demos`), as on the
command line.  A *path* may also be a glob pattern (``"run/step_*.xml"``) or a list of paths:
formats that read time series (G+Smo, CMISS) take the sorted sequence as
frames.
"""

from __future__ import annotations

import glob as _glob
import importlib
import inspect
import os
from dataclasses import dataclass
from typing import Callable, Sequence

from ..errors import FormatError, IgavoxError

__all__ = ["load", "save", "FORMATS", "Format", "resolve_paths", "reader_options"]


@dataclass(frozen=True, kw_only=True)
class Format:
    """A registered file format."""

    name: str
    module: str
    extensions: tuple[str, ...]
    description: str

    def load_module(self):
        return importlib.import_module(self.module, __name__)


FORMATS: dict[str, Format] = {
    "igavox": Format(name="igavox", module=".native", extensions=(".igv", ".h5", ".hdf5"),
                     description="igavox native HDF5 model (docs/native-format.md)"),
    "gismo": Format(name="gismo", module=".gismo", extensions=(".xml",),
                    description="G+Smo XML: TensorBSpline3, TensorNurbs3, MultiPatch"),
    "cmiss": Format(name="cmiss", module=".cmiss",
                    extensions=(".exnode", ".exelem", ".ex2", ".exf", ".ex"),
                    description="CMISS EX v1/v2/v3 through cmlibs.zinc (igavox[cmiss])"),
}


def resolve_paths(path) -> list[str]:
    """Expand a path, glob pattern or list of paths to a sorted list of files.

    Raises
    ------
    FormatError
        When nothing matches or a file does not exist.
    """
    if isinstance(path, (list, tuple)):
        paths = [os.fspath(p) for p in path]
    else:
        p = os.fspath(path)
        if any(ch in p for ch in "*?["):
            paths = _natural_sorted(_glob.glob(p))
            if not paths:
                raise FormatError(f"{p}: no file matches this pattern")
        else:
            paths = [p]
    for p in paths:
        if not os.path.exists(p):
            raise FormatError(f"{p}: no such file")
        if os.path.isdir(p) and not p.endswith((".igv", ".zarr")):
            raise FormatError(f"{p}: is a directory, expected a model file")
        if not os.path.isdir(p) and not os.path.isfile(p):
            # reading a FIFO or a device never ends (or blocks until a writer comes)
            raise FormatError(f"{p}: is not a regular file (a FIFO, a device or a socket); "
                              "give a model file")
    return paths


def _natural_sorted(paths: Sequence[str]) -> list[str]:
    import re

    def key(s):
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]
    return sorted(paths, key=key)


def _detect(path: str, fmt: str | None) -> Format:
    if fmt is not None:
        if fmt not in FORMATS:
            raise FormatError(f"{path}: unknown format {fmt!r}; known: {sorted(FORMATS)}")
        return FORMATS[fmt]
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    for f in FORMATS.values():
        try:
            mod = f.load_module()
        except ImportError:
            continue
        if mod.sniff(path, head):
            return f
    ext = os.path.splitext(path)[1].lower()
    for f in FORMATS.values():
        if ext in f.extensions:
            return f
    raise FormatError(f"{path}: unrecognized model format (known: "
                      + ", ".join(f"{f.name} {'/'.join(f.extensions)}" for f in FORMATS.values())
                      + ")")


def load(path, *, format: str | None = None, **options):
    """Read a model.

    Parameters
    ----------
    path : str, path-like, glob pattern or list of paths
        A list or a pattern is a time series: one file per frame.
        ``"demo:NAME"`` builds demo ``NAME`` (``igavox demo --list``), from the
        user's demo cache when it was built before, like ``igavox ... demo:NAME``.
    format : str, optional
        Force a format from :data:`FORMATS`.
    **options
        Passed to the format's ``read`` (e.g. ``fields=`` for G+Smo), or to the
        demo's builder.

    Returns
    -------
    Model
    """
    if isinstance(path, str) and path.startswith("demo:"):
        if format is not None:
            raise FormatError(f"{path}: format= does not apply to a demo (it reads no file)")
        from ..demos.cache import build_cached
        return build_cached(path[5:], **options)
    paths = resolve_paths(path)
    f = _detect(paths[0], format)
    mod = f.load_module()
    accepted = reader_options(f.name, mod)
    unknown = [k for k in options if k not in accepted]
    if unknown:
        raise FormatError(f"{paths[0]}: unknown option {unknown[0]!r} for the {f.name} "
                          f"format; it accepts: {', '.join(accepted) or 'none'}")
    try:
        return mod.read(paths if len(paths) > 1 else paths[0], **options)
    except (TypeError, ValueError) as exc:
        # a user's option of the wrong type reaches the reader unchecked; without
        # options the same exception is a bug and keeps its traceback
        if isinstance(exc, IgavoxError) or not options:
            raise
        raise FormatError(f"{paths[0]}: the {f.name} reader rejects the options "
                          f"{', '.join(f'{k}={v!r}' for k, v in options.items())} "
                          f"({exc})") from None


def reader_options(name: str, module=None) -> list[str]:
    """Keyword options that format ``name``'s ``read`` accepts, in signature order."""
    mod = module if module is not None else FORMATS[name].load_module()
    params = list(inspect.signature(mod.read).parameters.values())[1:]   # after path
    return [p.name for p in params
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]


def save(model, path, *, format: str = "igavox", **options) -> None:
    """Write a model; only formats with a ``write`` function can be targets."""
    f = FORMATS.get(format)
    if f is None:
        raise FormatError(f"{path}: unknown format {format!r}")
    mod = f.load_module()
    writer: Callable | None = getattr(mod, "write", None)
    if writer is None:
        raise FormatError(f"{path}: format {format!r} cannot be written")
    writer(model, os.fspath(path), **options)
