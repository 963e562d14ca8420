"""The writer lock of a store on object storage: a lock object with an owner and a heartbeat.

Object storage has no file lock and no rename.  The writer of a store at a
URL holds ``STORE/igavox/lock``, a small JSON object: a random token, the
holder's pid, host and command, and a heartbeat time that a thread of the
holder rewrites every :data:`HEARTBEAT_S` seconds.  A lock is *stale*, and
may be taken over, when its heartbeat is older than :data:`STALE_S` seconds
(``IGAVOX_LOCK_STALE_S``; the hosts' clocks must agree to well within it),
or at once when its holder ran on this host and that process is gone (a
writer killed with SIGKILL here resumes at once).

On S3 every write of the lock is one conditional request the server
decides: taking a free lock writes it only where there is none
(``If-None-Match: *``), taking over a stale one and every heartbeat write it
only where it is still the object last read or written (``If-Match`` its
ETag).  So two writers never both hold it, and a holder whose lock was
taken over learns it at its next heartbeat.  Other protocols (``gs://``,
...) create the lock with fsspec's ``mode="create"`` and read it back after
a pause: the writer whose token is read back holds it (sound where the
backend's create is exclusive, a best effort elsewhere).  Before every
commit the holder writes a heartbeat (S3: conditional) and stops with one
line if the lock is no longer its own, so a writer that lost its lock (e.g.
suspended longer than :data:`STALE_S`) commits nothing.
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
from .lock import StoreLock, StoreLockedError

__all__ = ["RemoteLock", "HEARTBEAT_S", "STALE_S", "stale_after", "lock_url", "lock_for"]

HEARTBEAT_S = 10.0
STALE_S = 60.0
_NODE = "igavox"                  # igavox.store.document.RECORDS_NODE


def stale_after() -> float:
    """Seconds after its last heartbeat that a lock may be taken over."""
    try:
        return max(1.0, float(os.environ.get("IGAVOX_LOCK_STALE_S", STALE_S)))
    except ValueError:
        return STALE_S


def lock_for(directory: str):
    """The writer lock of the store ``directory``: :class:`~.lock.StoreLock` for a local
    path, :class:`RemoteLock` for a URL (object storage)."""
    return RemoteLock(directory) if fsio.is_url(directory) else StoreLock(directory)


def lock_url(store: str) -> str:
    """The URL of the lock object of the store at URL ``store``."""
    return fsio.join(store, _NODE, "lock")


def _conditional(url: str) -> bool:
    """Whether the lock's writes can be conditional on its ETag (S3)."""
    return fsio.protocol(url) in ("s3", "s3a")


def _precondition(exc: BaseException) -> bool:
    text = f"{type(exc).__name__} {exc}".lower()
    return (isinstance(exc, FileExistsError) or "precondition" in text
            or "pre-condition" in text or "412" in text)


def _read(url: str) -> tuple[dict | None, str | None]:
    """``(lock record or None, its ETag or None)``; the ETag is read first, so that a
    write conditional on it fails if the lock changed after it was read."""
    fs, p = fsio.filesystem(url)
    etag = None
    if _conditional(url):
        try:
            fs.invalidate_cache(p)
            etag = fs.info(p).get("ETag")
        except FileNotFoundError:
            return None, None
        except Exception as exc:  # noqa: BLE001 - one line, whatever the backend raises
            raise fsio.remote_errors(url, "read the writer lock", exc) from None
    try:
        data = fsio.read_bytes(url)
    except FileNotFoundError:
        return None, None
    try:
        rec = json.loads(data)
    except ValueError:
        rec = {}
    return (rec if isinstance(rec, dict) else {}), etag


def _write(url: str, data: bytes, **kw) -> tuple[bool, str | None]:
    """Write the lock object; ``(False, None)`` when a condition of ``kw`` failed,
    else ``(True, its new ETag or None)``."""
    fs, p = fsio.filesystem(url)
    try:
        out = fs.pipe_file(p, data, **kw)
    except Exception as exc:  # noqa: BLE001 - one line, whatever the backend raises
        if _precondition(exc):
            return False, None
        raise fsio.remote_errors(url, "write the writer lock", exc) from None
    etag = out.get("ETag") if isinstance(out, dict) else None
    return True, etag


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


def _owner_text(rec: dict | None) -> str:
    if not rec:
        return "another process"
    pid, host = rec.get("pid"), str(rec.get("host", ""))
    where = "" if host == socket.gethostname() else f" on {host}"
    cmd = str(rec.get("command", ""))[:80]
    try:
        age = f", heartbeat {time.time() - float(rec.get('heartbeat', 0)):.0f} s ago"
    except (TypeError, ValueError):
        age = ""
    return f"pid {pid}{where}" + (f" ({cmd})" if cmd else "") + age


class RemoteLock:
    """The writer lock of the store at URL ``directory`` (the interface of
    :class:`~igavox.store.lock.StoreLock`, plus :meth:`verify`)."""

    def __init__(self, directory: str):
        self.directory = directory
        self._token: str | None = None
        self._etag: str | None = None
        self._since = ""
        self._io = threading.Lock()          # the heartbeat thread and verify()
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

    def _try(self) -> str | None:
        """Take the lock if free or stale: ``None`` when taken, else who holds it."""
        rec, etag = _read(self.url)
        if rec is not None and not _stale(rec):
            return _owner_text(rec)
        if rec is None:
            ok, self._etag = _write(self.url, self._record(), mode="create")
        elif _conditional(self.url) and etag:
            ok, self._etag = _write(self.url, self._record(), IfMatch=etag)
        else:     # a stale lock where writes cannot be conditional: the read-back decides
            ok, self._etag = _write(self.url, self._record())
        if ok and not _conditional(self.url):
            time.sleep(0.2)           # a writer racing this one writes within the pause
            got, _ = _read(self.url)
            ok = (got or {}).get("token") == self._token
        if not ok:
            return _owner_text(_read(self.url)[0])
        return None

    def acquire(self, *, wait: bool | float = False, name: str | None = None) -> "RemoteLock":
        """Take the lock, or fail naming its holder (``wait``: block, or seconds).

        Raises
        ------
        StoreLockedError
            Another writer holds it (its heartbeat is fresh).
        IgavoxError
            The lock object cannot be read or written (no such bucket, no
            permission, read-only protocol).
        """
        self._token, self._since = secrets.token_hex(16), time.strftime("%Y-%m-%dT%H:%M:%S")
        deadline = None if wait is True else time.monotonic() + (0 if wait is False
                                                                  else float(wait))
        while True:
            held_by = self._try()
            if held_by is None:
                break
            if deadline is not None and time.monotonic() >= deadline:
                self._token = None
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

    def _heartbeat(self) -> None:
        """Rewrite the lock's heartbeat, only while the lock is still this writer's."""
        with self._io:
            if self._token is None or self.lost:
                raise self._lost()
            if _conditional(self.url) and self._etag:
                ok, etag = _write(self.url, self._record(), IfMatch=self._etag)
            else:
                rec, _ = _read(self.url)
                ok = (rec or {}).get("token") == self._token
                if ok:
                    ok, etag = _write(self.url, self._record())
            if not ok:
                self.lost = True
                raise self._lost()
            self._etag = etag

    def _lost(self) -> IgavoxError:
        return IgavoxError(f"{self.directory}: lost the writer lock (another writer took "
                           f"it over after {stale_after():g} s without a heartbeat); "
                           "nothing more is committed")

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self._heartbeat()
            except IgavoxError:
                if self.lost:
                    return
                # a failed heartbeat (network): the next one tries again

    def verify(self) -> None:
        """Refresh the heartbeat before a commit; raise when the lock is no longer ours.

        Raises
        ------
        IgavoxError
            The lock was taken over (stale), or it cannot be reached now.
        """
        if self._token is not None:
            self._heartbeat()

    @property
    def held(self) -> bool:
        return self._token is not None and not self.lost

    def release(self) -> None:
        """Stop the heartbeat and remove the lock object if it is still ours."""
        if self._token is None:
            return
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        with self._io:
            try:
                rec, _ = _read(self.url)
                if (rec or {}).get("token") == self._token:
                    fsio.remove(self.url)
            except IgavoxError:
                pass                 # unreachable now: the lock goes stale by itself
            self._token = None
