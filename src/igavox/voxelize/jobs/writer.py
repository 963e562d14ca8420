"""The store write behind the compute: a thread writes finished frames while the next are computed.

The caller computes frames on its thread and hands each to
:meth:`FrameWriter.submit`; one writer thread validates, compresses and
writes them (zstd, crc32c and file writes release the GIL) and commits each
frame's record.  At most ``slots`` frames are alive at once (the one being
computed, those queued, the one being written): :meth:`reserve` waits for a
free slot before the caller computes the next frame, which is also what makes
reused output buffers safe: a frame's arrays are not overwritten before its
write is over.

Whatever stops the run (an error in the writer, Ctrl-C or SIGTERM in the
caller), the frame being written is finished or, killed outright, left
uncommitted; frames only queued are dropped.  Either way the store holds only
complete frames (its commit rule), and the next run computes the rest.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any, Callable

__all__ = ["FrameWriter"]


class FrameWriter:
    """Write frames on a thread of their own; see the module docstring.

    Parameters
    ----------
    write : callable
        ``write(i, frame)``: writes and commits stored frame ``i``; runs on
        the writer thread only, so the store is used from one thread.
    slots : int
        Frames alive at once (at least 2: one computed while one is written).
    done : callable, optional
        ``done()`` after each frame is written (the progress bar), on the writer
        thread.
    """

    def __init__(self, write: Callable[[int, Any], None], *, slots: int,
                 done: Callable[[], None] | None = None):
        if slots < 2:
            raise ValueError("a frame writer needs 2 slots at least")
        self._write = write
        self._done = done
        self._free = threading.Semaphore(slots)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._failure: BaseException | None = None
        self._stop = threading.Event()
        #: seconds the writer thread spent writing (what the overlap may hide)
        self.write_seconds = 0.0
        self._thread = threading.Thread(target=self._loop, name="igavox-store-writer",
                                        daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                if self._failure is None and not self._stop.is_set():
                    t0 = time.perf_counter()
                    self._write(*item)
                    self.write_seconds += time.perf_counter() - t0
                    if self._done is not None:
                        self._done()
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
                self._failure = exc
            finally:
                del item                     # the frame's arrays go with its slot
                self._free.release()

    def _raise_failure(self) -> None:
        if self._failure is not None:
            raise self._failure

    def reserve(self) -> None:
        """Wait until a frame may be computed (a slot is free); raise what the writer
        raised, if it failed."""
        while not self._free.acquire(timeout=0.05):
            self._raise_failure()
        if self._failure is not None:
            self._free.release()
            self._raise_failure()

    def submit(self, i: int, frame) -> None:
        """Queue stored frame ``i`` (computed into the slot :meth:`reserve` gave)."""
        self._queue.put((i, frame))

    def close(self) -> None:
        """Wait until every submitted frame is written; raise what the writer raised."""
        self._queue.put(None)
        try:
            self._join()
        except BaseException:
            self.abandon()       # Ctrl-C while waiting: the frame being written ends it
            raise
        self._raise_failure()

    def abandon(self) -> None:
        """Stop: finish the frame being written, drop those queued, wait for the thread."""
        self._stop.set()
        self._queue.put(None)
        self._join()

    def _join(self) -> None:
        # in short waits, so that Ctrl-C reaches the caller's thread meanwhile
        while self._thread.is_alive():
            self._thread.join(timeout=0.1)

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()
