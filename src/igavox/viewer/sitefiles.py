"""The files of a site being published, written on worker threads.

:class:`SiteWriter` writes into the temporary site folder.  Arrays are gzip-compressed
and written by a pool of threads (zlib and the file writes release the GIL) while the
caller quantizes the next volume: at 512R a frame's payloads are some 800 MB before
compression, and compressing them on the calling thread took half of a publish.  The
bytes of every file are those of a sequential write (gzip level 6, no timestamp).
"""

from __future__ import annotations

import collections
import gzip
import json
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

import numpy as np

from ..output.atomic import fsync_path

__all__ = ["SiteWriter", "GZIP_LEVEL"]

GZIP_LEVEL = 6
#: uncompressed bytes handed to the threads and not yet written, at most (the
#: caller waits beyond it): two 512R level-0 payloads
MAX_PENDING_BYTES = 1 << 29


class SiteWriter:
    """Files into the temporary site folder; bytes written counted.

    Each file is flushed to the disk, and each folder by :meth:`sync`, before the
    site is renamed into place: a power cut after the rename leaves no empty file
    in it.  :meth:`array` returns before its file is written; :meth:`finish` waits
    for them all and raises the first error of a thread (an ``OSError``: a full
    disk), :meth:`abort` drops what is still queued and waits for the rest.
    """

    def __init__(self, root: str, *, threads: int | None = None):
        self.root, self.nbytes, self.files = root, 0, 0
        self.folders: set[str] = {root}
        n = threads or min(4, os.cpu_count() or 1)
        self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="igavox-site")
        # (job, bytes) or (None, callback): a callback runs once the jobs before it end
        self._pending: collections.deque[tuple[Future | None, Any]] = collections.deque()
        self._pending_bytes = 0
        self._lock = threading.Lock()

    def _folder(self, rel: str) -> str:
        path = os.path.join(self.root, *rel.split("/"))
        folder = os.path.dirname(path)
        if folder not in self.folders:      # made by the calling thread only
            os.makedirs(folder, exist_ok=True)
            while folder not in self.folders:        # it and the folders made above it
                self.folders.add(folder)
                folder = os.path.dirname(folder)
        return path

    def _put(self, path: str, data) -> None:
        with open(path, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        with self._lock:
            self.nbytes += len(data)
            self.files += 1

    def write(self, rel: str, data: bytes) -> None:
        """``data`` to ``rel``, now."""
        self._put(self._folder(rel), data)

    def array(self, rel: str, arr: np.ndarray) -> None:
        """``arr``'s bytes (C order), gzip, to ``rel`` on a thread."""
        path = self._folder(rel)
        flat = np.ascontiguousarray(arr).reshape(-1).view(np.uint8)
        # gzip's trailer takes len(data): a flat byte view, not the array itself
        job = self._pool.submit(
            lambda: self._put(path, gzip.compress(memoryview(flat), GZIP_LEVEL, mtime=0)))
        self._pending.append((job, flat.nbytes))
        self._pending_bytes += flat.nbytes
        self._collect()

    def after_written(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` (on this thread) once every file asked for so far is
        written: from a later :meth:`array` or :meth:`finish`."""
        self._pending.append((None, callback))
        self._collect()

    def _collect(self) -> None:
        while self._pending and (self._pending_bytes > MAX_PENDING_BYTES
                                 or self._pending[0][0] is None
                                 or self._pending[0][0].done()):
            self._wait_oldest()

    def _wait_oldest(self) -> None:
        job, n = self._pending.popleft()
        if job is None:
            n()
            return
        self._pending_bytes -= n
        job.result()

    def json(self, rel: str, obj) -> None:
        self.write(rel, json.dumps(obj, separators=(",", ":"), allow_nan=False).encode())

    def finish(self) -> None:
        """Wait for every queued file (raising a thread's error) and stop the threads."""
        try:
            while self._pending:
                self._wait_oldest()
        finally:
            self.abort()

    def abort(self) -> None:
        """Drop the files not started, wait for those being written, stop the threads."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pending.clear()
        self._pending_bytes = 0

    def sync(self) -> None:
        """Flush every folder's entries (the deepest first)."""
        for folder in sorted(self.folders, key=len, reverse=True):
            fsync_path(folder)
