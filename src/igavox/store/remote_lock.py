"""The writer lock of a store on object storage: a lock object with an owner and a heartbeat.

Object storage has no file lock and no rename.  The writer of a store at a
URL holds ``STORE/igavox/lock``, a small JSON object: a random token, the
holder's pid, host and command, and a heartbeat time that a thread of the
holder rewrites every :data:`HEARTBEAT_S` seconds.  A lock is *stale*, and
may be taken over, when its heartbeat is older than :data:`STALE_S` seconds
(``IGAVOX_LOCK_STALE_S``), or at once when its holder ran on this host and
that process is gone (a writer killed with SIGKILL here resumes at once).

Taking the lock writes the object only where it is absent (S3: a
conditional ``If-None-Match: *`` PUT) or, over a stale lock, only where it
is still the stale one (``If-Match`` its ETag); both are one request the
server decides, so two writers never both win.  On protocols without
conditional writes the lock is written, then read back after a pause:
the one whose token is read back holds it.  Before every commit the
holder reads the lock again and stops with one line if its token is no
longer there (it was taken over as stale: e.g. the holder was suspended
longer than :data:`STALE_S`), so a writer that lost its lock commits nothing.
"""

from __future__ import annotations

import json
import os
import secrets
import socket
import sys
import threading
import time

from ..errors import IgavoxError
from ..output.atomic import process_alive
from . import fsio

__all__ = ["RemoteLock", "HEARTBEAT_S", "STALE_S", "stale_after"]

HEARTBEAT_S = 10.0
STALE_S = 60.0
_NODE = "igavox"                  # igavox.store.document.RECORDS_NODE


def stale_after() -> float:
    """Seconds after its last heartbeat that a lock may be taken over."""
    try:
        return float(os.environ.get("IGAVOX_LOCK_STALE_S", STALE_S))
    except ValueError:
        return STALE_S


def lock_url(store: str) -> str:
    return fsio.join(store, _NODE, "lock")


def _read(url: str) -> tuple[dict | None, str | None]:
    """``(lock record or None, its ETag or None)``."""
    fs, p = fsio.filesystem(url)
    try:
        data = fsio.read_bytes(url)
    except FileNotFoundError:
        return None, None
    try:
        rec = json.loads(data)
    except ValueError:
        rec = {}
    etag = None
    try:
        info = fs.info(p)
        etag = info.get("ETag") or info.get("etag")
    except Exception:  # noqa: BLE001 - no ETag: the read-back fallback decides
        pass
    return (rec if isinstance(rec, dict) else {}), etag


def _stale(rec: dict) -> bool:
    try:
        beat = float(rec.get("heartbeat", 0))
    except (TypeError, ValueError):
        return True
    if time.time() - beat > stale_after():
        return True
    try:
        pid = int(rec.get("pid"))
    except (TypeError, ValueError):
        return False
    return rec.get("host") == socket.gethostname() and not process_alive(pid)


def _owner_text(rec: dict) -> str:
    pid, host = rec.get("pid"), str(rec.get("host", ""))
    where = "" if host == socket.gethostname() else f" on {host}"
    cmd = str(rec.get("command", ""))[:80]
    age = time.time() - float(rec.get("heartbeat", 0) or 0)
    return (f"pid {pid}{where}" + (f" ({cmd})" if cmd else "")
            + f", heartbeat {age:.0f} s ago")


class RemoteLock:
    """The writer lock of the store at URL ``directory`` (same interface as
    :class:`~igavox.store.lock.StoreLock`)."""

    def __init__(self, directory: str):
        self.directory = directory
        self._token: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lost = False

    @property
    def url(self) -> str:
        return lock_url(self.directory)

    def _record(self) -> bytes:
        return json.dumps({
            "token": self._token, "pid": os.getpid(), "host": socket.gethostname(),
            "command": " ".join(os.path.basename(a) if i == 0 else a
                                for i, a in enumerate(sys.argv))[:200],
            "since": self._since, "heartbeat": time.time()}).encode()

    def _try(self, name: str) -> str | None:
        """Take the lock if free or stale; ``None`` when taken, else who holds it."""
        rec, etag = _read(self.url)
        if rec is not None and not _stale(rec):
            return _owner_text(rec)
        s3 = fsio.protocol(self.url) in ("s3", "s3a")
        try:
            if s3 and rec is None:
                fsio.write_bytes(self.url, self._record(), mode="create")
            elif s3 and etag:
                fsio.write_bytes(self.url, self._record(), IfMatch=etag)
            else:
                fsio.write_bytes(self.url, self._record())
                time.sleep(0.2)       # a writer racing us writes within this pause
                got, _ = _read(self.url)
                if (got or {}).get("token") != self._token:
                    return _owner_text(got or {})
        except (FileExistsError, IgavoxError) as exc:
            if isinstance(exc, IgavoxError) and "Precondition" not in str(exc) \
                    and "412" not in str(exc):
                raise
            got, _ = _read(self.url)          # another writer won the race
            return _owner_text(got or {})
        return None

    def acquire(self, *, wait: bool | float = False, name: str | None = None) -> "RemoteLock":
        """Take the lock, or fail naming its holder (``wait``: block, or seconds).

        Raises
        ------
        StoreLockedError
            Another writer holds it (its heartbeat is fresh).
        """
        from .lock import StoreLockedError
        self._token, self._since = secrets.token_hex(16), time.strftime("%Y-%m-%dT%H:%M:%S")
        deadline = None if wait is True else time.monotonic() + (0 if wait is False
                                                                  else float(wait))
        while True:
            held_by = self._try(name or self.directory)
            if held_by is None:
                break
            if deadline is not None and time.monotonic() >= deadline:
                waited = "" if wait is False else f" (waited {float(wait):g} s)"
                raise StoreLockedError(
                    f"{name or self.directory}: is being written by {held_by}{waited}; one "
                    "writer at a time: wait for it to finish, or pass --wait (a lock "
                    f"whose heartbeat stopped is taken over after {stale_after():g} s)")
            time.sleep(0.5)
        self.lost = False
        self._stop.clear()
        self._thread = threading.Thread(target=self._beat, daemon=True,
                                        name="igavox-lock-heartbeat")
        self._thread.start()
        return self

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self.verify()
                fsio.write_bytes(self.url, self._record())
            except IgavoxError:
                if self.lost:
                    return
                # a failed heartbeat (network): the next one tries again

    def verify(self) -> None:
        """Raise when the lock is no longer ours (taken over as stale)."""
        if self._token is None:
            return
        rec, _ = _read(self.url)
        if (rec or {}).get("token") != self._token:
            self.lost = True
            raise IgavoxError(f"{self.directory}: lost the writer lock (another writer took "
                              f"it over after {stale_after():g} s without a heartbeat); "
                              "nothing more is committed")

    @property
    def held(self) -> bool:
        return self._token is not None and not self.lost

    def release(self) -> None:
        """Stop the heartbeat and remove the lock object if it is still ours."""
        if self._token is None:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        try:
            rec, _ = _read(self.url)
            if (rec or {}).get("token") == self._token:
                fsio.remove(self.url)
        except IgavoxError:
            pass                 # unreachable now: the lock goes stale by itself
        self._token = None
