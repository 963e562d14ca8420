"""Processes interrupted on purpose, run side by side, or on a full disk.

A full disk is a real one when the harness may mount: a small tmpfs per
case (``mount -t tmpfs -o size=N``), grown with ``remount`` for the rerun
that must then finish the job.  Where mounting is not permitted, the same
cases run under ``RLIMIT_FSIZE`` instead (writes past the limit fail with
EFBIG; SIGXFSZ is ignored so the process sees the error); the case's detail
says which one was used.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import core


def interrupt(argv, cwd, sig, ready=None, at=None, timeout=60.0, env=None) -> core.Run:
    """Run igavox and send ``sig`` once ``ready()`` is true (or ``at`` seconds passed).

    SIGINT goes to the whole process group, as a terminal's Ctrl-C does; other
    signals to the process itself, as ``kill PID`` does.
    """
    import tempfile
    cwd = Path(cwd)
    o, e = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    t0 = time.monotonic()
    p = core.spawn(core.igavox_cmd(argv), cwd, core.base_env(env), out=o, err=e)
    sent = None
    while p.poll() is None and time.monotonic() - t0 < timeout:
        if (ready is not None and _safe(ready)) or (at is not None and time.monotonic() - t0 >= at):
            sent = time.monotonic() - t0
            if sig == signal.SIGINT:
                os.killpg(p.pid, sig)
            else:
                os.kill(p.pid, sig)
            break
        time.sleep(0.002)     # fine enough to land inside one frame's write now and then
    timed_out = False
    try:
        p.wait(20)
    except subprocess.TimeoutExpired:
        timed_out = True
    core.kill_group(p.pid)
    p.wait()
    out, err = [(f.seek(0), f.read())[1].decode("utf-8", "replace") for f in (o, e)]
    o.close()
    e.close()
    r = core.Run(None if timed_out else p.returncode, out, err, time.monotonic() - t0,
                 timed_out, "igavox " + core.show(argv))
    r.sent = sent
    return r


def _safe(fn) -> bool:
    try:
        return bool(fn())
    except Exception:
        return False


def done_frames(store) -> int:
    """Frames marked done in a store's metadata (0 while it does not exist)."""
    doc = json.loads((Path(store) / "zarr.json").read_text())
    return sum(r is not None for r in doc["attributes"]["igavox"]["frames"])


def count(folder, pattern) -> int:
    return len(list(Path(folder).glob(pattern)))


def together(argvs, cwd, delays=None, timeout=90.0, env=None) -> list[core.Run]:
    """Start several igavox commands (each after its delay or condition) and wait for all."""
    cwd = Path(cwd)
    procs = []
    t0 = time.monotonic()
    for i, argv in enumerate(argvs):
        wait = delays[i] if delays else 0
        # a number: seconds after the start; a callable: until it holds (30 s at most)
        while (time.monotonic() - t0 < wait) if not callable(wait) else \
                (not _safe(wait) and time.monotonic() - t0 < 30):
            time.sleep(0.01)
        o, e = open(cwd / f".p{i}.out", "wb"), open(cwd / f".p{i}.err", "wb")
        procs.append((core.spawn(core.igavox_cmd(argv), cwd, core.base_env(env), out=o, err=e),
                      o, e, argv))
    runs = []
    for i, (p, o, e, argv) in enumerate(procs):
        left = max(1.0, timeout - (time.monotonic() - t0))
        timed = False
        try:
            p.wait(left)
        except subprocess.TimeoutExpired:
            timed = True
        core.kill_group(p.pid)
        p.wait()
        o.close()
        e.close()
        runs.append(core.Run(None if timed else p.returncode,
                             (cwd / f".p{i}.out").read_text("utf-8", "replace"),
                             (cwd / f".p{i}.err").read_text("utf-8", "replace"),
                             time.monotonic() - t0, timed, "igavox " + core.show(argv)))
    return runs


class Disk:
    """A small file system at ``path``: tmpfs when mounting works, else an RLIMIT_FSIZE."""

    def __init__(self, path, size):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.size = size
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                            str(self.path)], capture_output=True)
        self.mounted = r.returncode == 0
        self.method = "tmpfs of %d KiB (ENOSPC)" % (size // 1024) if self.mounted else \
            "RLIMIT_FSIZE %d bytes (EFBIG)" % size
        self.fsize = None if self.mounted else size

    def fill(self, leave: int) -> None:
        """Take all but ``leave`` bytes of the file system."""
        if not self.mounted:
            return
        st = os.statvfs(self.path)
        free = st.f_bavail * st.f_frsize - leave
        if free > 0:
            with open(self.path / ".filler", "wb") as f:
                try:
                    f.write(b"\0" * free)
                except OSError:
                    pass

    def grow(self) -> None:
        """Room for the rerun: a bigger tmpfs, the filler gone, no file size limit."""
        if self.mounted:
            subprocess.run(["mount", "-o", "remount,size=512m", str(self.path)],
                           capture_output=True)
        try:
            (self.path / ".filler").unlink()
        except FileNotFoundError:
            pass
        self.fsize = None

    def close(self) -> None:
        if self.mounted:
            subprocess.run(["umount", "-l", str(self.path)], capture_output=True)
            self.mounted = False
