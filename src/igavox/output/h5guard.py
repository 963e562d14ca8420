"""A raw file for h5py's file-object driver that survives a full disk."""

from __future__ import annotations

import contextlib
import os

from .atomic import write_error

__all__ = ["GuardedFile", "inside_hdf5_callback"]


class GuardedFile:
    """Unbuffered file for h5py's file-object driver that keeps the first OSError.

    On a full disk HDF5 cannot close a file it failed to write: the metadata
    flush at close fails again, the file stays open inside the library, and
    h5py crashes at interpreter exit (segfault, hundreds of tracebacks).  After
    the first failed write this object discards further writes and reports
    success, so HDF5 closes cleanly; :func:`write` then removes the temporary
    file and raises the kept error as one line.
    """

    def __init__(self, path: str, mode: str = "w+b"):
        # "w+b": a new file; "r+b": a partial file being resumed
        self.raw = open(path, mode, buffering=0)
        self.error: OSError | None = None

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        if self.error is None:
            try:
                done = 0
                while done < len(view):          # raw writes may be partial
                    done += self.raw.write(view[done:])
            except OSError as exc:
                self.error = exc
        return len(view)

    def readinto(self, buf) -> int:
        return self.raw.readinto(buf)

    def read(self, n: int = -1) -> bytes:
        return self.raw.read(n)

    def seek(self, pos: int, whence: int = 0) -> int:
        return self.raw.seek(pos, whence)

    def tell(self) -> int:
        return self.raw.tell()

    def truncate(self, size: int | None = None) -> int:
        if self.error is None:
            try:
                return self.raw.truncate(size)
            except OSError as exc:
                self.error = exc
        return self.raw.tell() if size is None else size

    def flush(self) -> None:
        pass                                       # unbuffered: nothing to flush

    def discard_on_error(self, partial: str, path: str) -> None:
        """After a failed write remove ``partial`` and raise: HDF5 may have lost any
        block it wrote since the failure (metadata included), so the file cannot be
        trusted and the next run starts it again."""
        if self.error is not None:
            with contextlib.suppress(OSError):
                os.remove(partial)
            self.check(path)

    def check(self, path: str) -> None:
        """Raise the first write error as one line naming ``path``."""
        if self.error is not None:
            raise write_error(path, self.error)

    def close(self) -> None:
        self.raw.close()


def inside_hdf5_callback(frame) -> bool:
    """Whether ``frame`` (or a caller) runs a :class:`GuardedFile` method, which only
    HDF5's file driver calls.

    An exception raised there (a Ctrl-C or SIGTERM handler's) unwinds into HDF5
    mid-write: the file is left in a state HDF5 cannot close, and the process may
    crash.  A signal handler asks this first and holds its stop until HDF5 has
    returned.
    """
    while frame is not None:
        if frame.f_code in _CALLBACKS:
            return True
        frame = frame.f_back
    return False


_CALLBACKS = frozenset(getattr(GuardedFile, name).__code__ for name, value
                       in vars(GuardedFile).items() if callable(value)
                       and hasattr(value, "__code__"))
