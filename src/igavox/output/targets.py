"""Where an output may go: an existing folder, never an input, one writer at a time."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
from typing import Iterable, Iterator

from ..errors import IgavoxError

__all__ = ["prepare_target", "refuse_inside", "refuse_inside_store", "target_lock"]

_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def _real(path: str) -> str:
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def refuse_inside(outputs: Iterable[str], inputs: Iterable[str]) -> None:
    """Raise when an output is, or lies inside, an input (file or folder).

    Symlinks are resolved on both sides, so ``-o link-to-store/x`` is refused
    as ``-o store/x`` is, with or without ``--overwrite``.
    """
    ins = [(p, _real(p)) for p in inputs if p and not str(p).startswith("demo:")]
    for out in outputs:
        r = _real(out)
        for given, real in ins:
            if r == real or r.startswith(real.rstrip(os.sep) + os.sep):
                where = "is" if r == real else "is inside"
                raise IgavoxError(f"{out}: {where} the input {given}; igavox never writes "
                                  "into its inputs: choose an output outside it")


def prepare_target(path: str, *, inputs: Iterable[str] = (), what: str = "output") -> str:
    """Check that ``path`` can be written before any work starts; return it absolute.

    Refused with one line: an output inside an input or inside any Zarr store
    (its ``zarr.json`` in a folder above), a missing folder, a
    folder where a file is expected in the way, an existing non-regular file
    (a FIFO, a device) at the name.
    """
    path = os.fspath(path)
    if not path.strip():
        raise IgavoxError(f"-o {path!r}: empty; give an output path")
    if _URL.match(path):      # (only stores live at URLs: docs/store.md, Object storage)
        raise IgavoxError(f"{path}: this {what} is written to local files, not to a URL; "
                          "give a local path")
    refuse_inside([path], inputs)
    full = os.path.abspath(path.rstrip(os.sep) or os.sep)
    parent = os.path.dirname(full)
    refuse_inside_store(path)
    if not os.path.isdir(parent):
        why = "is a file" if os.path.exists(parent) else "does not exist"
        raise IgavoxError(f"{path}: the folder {parent} {why}; create it first or choose "
                          f"another {what} path")
    if os.path.isfile(os.path.join(full, "zarr.json")):
        raise IgavoxError(f"{path}: is a Zarr store; igavox writes no other output into "
                          "one: choose another path")
    if os.path.lexists(full) and not (os.path.isfile(full) or os.path.isdir(full)):
        raise IgavoxError(f"{path}: exists and is not a regular file or folder (a FIFO, a "
                          "device or a broken link); igavox will not replace it")
    return full


def refuse_inside_store(path: str) -> None:
    """Raise when ``path`` lies inside a Zarr store (a folder above it holds ``zarr.json``):
    files written there would be taken for parts of that store."""
    full = os.path.abspath(os.fspath(path).rstrip(os.sep) or os.sep)
    store = _enclosing_zarr(os.path.dirname(full))
    if store is not None:
        raise IgavoxError(f"{path}: is inside the Zarr store {store}; files written there "
                          f"would be taken for parts of it: choose an output outside it")


def _enclosing_zarr(folder: str) -> str | None:
    """The Zarr store (a folder with ``zarr.json``) that ``folder`` is or lies in."""
    d = _real(folder)
    while True:
        if os.path.isfile(os.path.join(d, "zarr.json")):
            return d
        up = os.path.dirname(d)
        if up == d:
            return None
        d = up


@contextlib.contextmanager
def target_lock(final: str) -> Iterator[None]:
    """Hold ``.<name>.lock`` beside ``final`` while writing it (one igavox writer).

    The lock is ``flock`` on a small file holding the writer's pid; it is
    removed when the writer ends.  A second writer of the same target fails at
    once with the first one's pid.
    """
    d, base = os.path.split(os.path.abspath(final))
    lock = os.path.join(d, f".{base}.lock")
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            from .atomic import write_error
            raise write_error(final, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            try:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            finally:
                os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise IgavoxError(f"{final}: another igavox process (pid {pid}) is writing "
                                  "it; wait for it to finish or choose another path") from None
            raise IgavoxError(f"{final}: cannot lock {lock} ({exc.strerror})") from None
        try:                  # the holder before us may have removed the file we opened
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.remove(lock)
        os.close(fd)
