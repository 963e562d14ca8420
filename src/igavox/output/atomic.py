"""Temporaries beside the target, renamed when complete; OS errors as one line."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from typing import Callable, Iterator

from ..errors import IgavoxError

__all__ = ["atomic_output", "fsync_path", "remove_stale", "temporary_name", "write_error",
           "writing", "OutputError", "process_alive",
           "promote"]

#: what a temporary's name carries after the target's name: ``.<name>.tmp-<pid><suffix>``
TMP_TAG = ".tmp-"

_HINTS = {
    errno.ENOSPC: "free some space and run the same command again",
    errno.EDQUOT: "free some space and run the same command again",
    errno.EFBIG: "the file system or `ulimit -f` limits file sizes; write elsewhere",
    errno.EACCES: "choose a folder you may write to",
    errno.EPERM: "choose a folder you may write to",
    errno.EROFS: "the file system is read-only; choose another folder",
    errno.ENOENT: "a folder on the way is missing",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EISDIR: "it is a folder; give a file name",
}


class OutputError(IgavoxError):
    """An output could not be written; nothing was left at its name."""


def write_error(path: str, exc: OSError) -> OutputError:
    """One line: the path, the OS's reason, what to do, and that nothing was written."""
    # HDF5's and VTK's messages span lines (they embed times and source lines)
    reason = exc.strerror or " ".join(str(exc).split()) or type(exc).__name__
    hint = _HINTS.get(exc.errno or -1)
    return OutputError(f"{path}: cannot write: {reason}" + (f" ({hint})" if hint else "")
                       + "; nothing was left at that name")


@contextlib.contextmanager
def writing(path: str) -> Iterator[None]:
    """Turn an :class:`OSError` raised inside into :func:`write_error` for ``path``."""
    try:
        yield
    except OSError as exc:
        raise write_error(path, exc) from None


def temporary_name(final: str, suffix: str = "") -> str:
    """``.<name>.tmp-<pid><suffix>`` in the folder of ``final`` (the same file system,
    so the rename is atomic; hidden, so a half-written file is never mistaken for one)."""
    d, base = os.path.split(os.path.abspath(final))
    return os.path.join(d, f".{base}{TMP_TAG}{os.getpid()}{suffix}")


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _remove(path: str) -> None:
    """Remove a temporary; one that cannot be removed (a read-only folder) is left to
    the next run's :func:`remove_stale`."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            os.remove(path)


def remove_stale(final: str) -> list[str]:
    """Remove the temporaries of ``final`` whose writing process is gone; return them.

    A run killed with SIGKILL (or by a power cut) cannot clean up; the next run
    on the same target does.  Temporaries of a live process (another writer)
    are left alone.
    """
    d, base = os.path.split(os.path.abspath(final))
    prefix = f".{base}{TMP_TAG}"
    removed = []
    try:
        names = os.listdir(d)
    except OSError:
        return removed
    for name in names:
        if not name.startswith(prefix):
            continue
        digits = name[len(prefix):]
        n = len(digits) - len(digits.lstrip("0123456789"))
        if not n:
            continue
        pid = int(digits[:n])
        if pid != os.getpid() and not process_alive(pid):
            _remove(os.path.join(d, name))
            removed.append(os.path.join(d, name))
    return removed


def fsync_path(path: str) -> None:
    """Flush a file's data (or a folder's entries) to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP):   # e.g. some pseudo file systems
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(final: str, *, suffix: str = "",
                  check: Callable[[str], None] | None = None) -> Iterator[str]:
    """Yield a temporary name beside ``final``; on success check, flush and rename it.

    Parameters
    ----------
    final : str
        The output file.
    suffix : str
        Kept at the end of the temporary's name (writers that pick the format
        by extension: VTK, imageio, PIL).
    check : callable, optional
        ``check(tmp)`` after the writer returned: reads back what it wrote and
        raises (:class:`IgavoxError` or :class:`OSError`) when it is not
        complete.  Writers that report errors late (ffmpeg, HDF5's caches)
        are caught here.

    Raises
    ------
    OutputError
        For any :class:`OSError` on the way (a full disk, a read-only folder),
        naming ``final``.  The temporary is removed and ``final`` is left as it
        was, whatever the failure (Ctrl-C included).
    """
    final = os.path.abspath(final)
    remove_stale(final)
    tmp = temporary_name(final, suffix)
    try:
        yield tmp
        if not os.path.exists(tmp):
            raise OutputError(f"{final}: the writer produced no file; nothing was left at "
                              "that name")
        if check is not None:
            check(tmp)
        fsync_path(tmp)
        os.replace(tmp, final)
        fsync_path(os.path.dirname(final))
    except OSError as exc:
        _remove(tmp)
        raise write_error(final, exc) from None
    except BaseException:
        _remove(tmp)
        raise


def promote(partial: str, final: str) -> None:
    """Rename a finished, checked ``partial`` to ``final``, flushed to the disk first."""
    with writing(final):
        fsync_path(partial)
        os.replace(partial, final)
        fsync_path(os.path.dirname(os.path.abspath(final)))
