"""Small and read-only file systems for the fault tests.

Where this process may mount (root, or a user namespace), the faults are real:
a tmpfs of a given size (writes fail with ENOSPC wherever they happen: Python,
HDF5, VTK, ffmpeg) and a read-only tmpfs.  Elsewhere a full disk is a file-size
limit (``RLIMIT_FSIZE``: EFBIG for any write past it, in the command and its
children alike) and a read-only folder is ``chmod 0555``.
"""

from __future__ import annotations

import contextlib
import os
import resource
import signal
import subprocess
import uuid


def can_mount() -> bool:
    probe = f"/tmp/igavox-mount-probe-{uuid.uuid4().hex[:8]}"
    os.makedirs(probe)
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", probe],
                           capture_output=True)
        if r.returncode == 0:
            subprocess.run(["umount", probe], capture_output=True)
            return True
        return False
    except OSError:
        return False
    finally:
        os.rmdir(probe)


MOUNT = can_mount()
#: what the OS says when the disk is full, for each way of filling it
FULL_REASONS = ("No space left on device", "File too large")


@contextlib.contextmanager
def small_disk(folder: str, nbytes: int):
    """``folder`` with room for about ``nbytes``; yields ``preexec`` for the child (or None).

    With a tmpfs the folder is the mount point; without, the child gets a
    file-size limit of ``nbytes`` (SIGXFSZ ignored, so the write fails instead).
    """
    os.makedirs(folder, exist_ok=True)
    if MOUNT:
        kb = max(8, nbytes // 1024)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={kb}k", "tmpfs", folder],
                       check=True)
        try:
            yield None
        finally:
            subprocess.run(["umount", "-l", folder], check=True)
        return

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    yield limit


@contextlib.contextmanager
def read_only(folder: str):
    """``folder`` that cannot be written (a read-only tmpfs; else ``chmod 0555``)."""
    os.makedirs(folder, exist_ok=True)
    if MOUNT:
        subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", folder],
                       check=True)
        try:
            yield True
        finally:
            subprocess.run(["umount", "-l", folder], check=True)
        return
    if os.geteuid() == 0:         # root writes into a 0555 folder: no fault to make
        yield False
        return
    os.chmod(folder, 0o555)
    try:
        yield True
    finally:
        os.chmod(folder, 0o755)
