"""The writer lock of a voxel store: one exclusive OS file lock per store.

Every writer (``voxelize``, ``fields add``, ``check --repair``) holds
``STORE/igavox/lock`` (an ``flock`` through the ``filelock`` package) for as
long as it writes: inside the records node's directory, which Zarr never
lists (it warns about every file in a group's directory that is not a node).
Stores of layouts 1 and 2, which have no records node, keep
``STORE/igavox.lock``.  The OS drops the lock when the process ends, however it
ends (SIGKILL included), so a lock never outlives its writer and there is
nothing to clean up.  The holder's pid, host and command are written beside
it (``lock.owner``) so that a second writer can say who holds it.

A new store is built in a temporary directory whose lock is taken *before*
it is renamed into place: the lock moves with the directory (it is on the
inode), so no other writer can slip in between the rename and the lock.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time

import filelock

from ..errors import IgavoxError
from ..output.atomic import process_alive

__all__ = ["StoreLock", "LOCK_NAME", "OWNER_NAME", "StoreLockedError", "lock_paths"]

LOCK_NAME = "igavox.lock"          # layouts 1 and 2: in the store's directory
OWNER_NAME = "igavox.lock.owner"
NODE_LOCK_NAME = "lock"            # layout 3: in the records node's directory
NODE_OWNER_NAME = "lock.owner"
_NODE = "igavox"                   # igavox.store.document.RECORDS_NODE


def lock_paths(directory: str) -> tuple[str, str]:
    """``(lock file, owner record)`` of the store (or store being built) ``directory``."""
    node = os.path.join(directory, _NODE)
    if os.path.isdir(node):
        return os.path.join(node, NODE_LOCK_NAME), os.path.join(node, NODE_OWNER_NAME)
    return os.path.join(directory, LOCK_NAME), os.path.join(directory, OWNER_NAME)


class StoreLockedError(IgavoxError):
    """Another process holds the store's writer lock."""


def _owner_text(directory: str) -> str:
    """Who holds the lock, from the owner record ("another process" if it is stale)."""
    try:
        with open(lock_paths(directory)[1]) as fh:
            o = json.load(fh)
        pid, host = int(o["pid"]), str(o.get("host", ""))
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"
    local = host == socket.gethostname()
    if local and not process_alive(pid):   # left by an earlier writer; the holder has not yet written
        return "another process"
    where = "" if local else f" on {host}"
    cmd = str(o.get("command", ""))[:80]
    return f"pid {pid}{where}" + (f" ({cmd})" if cmd else "")


class StoreLock:
    """The exclusive writer lock of the store directory ``directory``.

    Parameters
    ----------
    directory : str
        The store (or the temporary directory a new store is built in).
    """

    def __init__(self, directory: str):
        self.directory = directory
        self._lock = filelock.FileLock(lock_paths(directory)[0], timeout=0)

    def acquire(self, *, wait: bool | float = False, name: str | None = None) -> "StoreLock":
        """Take the lock, or fail at once naming the holder (``wait``: block, or seconds).

        Parameters
        ----------
        wait : bool or float
            ``False``: fail at once; ``True``: wait as long as it takes; a
            number: wait that many seconds.
        name : str, optional
            The store path to name in messages (default ``directory``).

        Raises
        ------
        StoreLockedError
            Another writer holds the lock (the message names its pid).
        """
        timeout = 0 if wait is False else (-1 if wait is True else float(wait))
        try:
            self._lock.acquire(timeout=timeout, poll_interval=0.05)
        except filelock.Timeout:
            # the holder writes its owner record just after locking: give it a moment
            text = _owner_text(self.directory)
            for _ in range(10):
                if text != "another process":
                    break
                time.sleep(0.02)
                text = _owner_text(self.directory)
            waited = "" if timeout == 0 else f" (waited {timeout:g} s)"
            raise StoreLockedError(
                f"{name or self.directory}: is being written by {text}{waited}; one writer "
                "at a time: wait for it to finish, or pass --wait") from None
        except OSError as exc:
            raise IgavoxError(f"{name or self.directory}: cannot lock the store "
                              f"({type(exc).__name__}: {exc})") from None
        self._write_owner()
        return self

    def _write_owner(self) -> None:
        rec = {"pid": os.getpid(), "host": socket.gethostname(),
               "command": " ".join(os.path.basename(a) if i == 0 else a
                                   for i, a in enumerate(sys.argv))[:200],
               "since": time.strftime("%Y-%m-%dT%H:%M:%S")}
        owner = lock_paths(self.directory)[1]
        tmp = f"{owner}.tmp-{os.getpid()}"
        try:
            with open(tmp, "w") as fh:
                json.dump(rec, fh)
            os.replace(tmp, owner)
        except OSError:  # informational only (a full disk must not stop a reader of it)
            try:
                os.remove(tmp)
            except OSError:
                pass

    @property
    def held(self) -> bool:
        return bool(self._lock.is_locked)

    def release(self) -> None:
        """Release the lock (a no-op when not held)."""
        if self._lock.is_locked:
            self._lock.release(force=True)
