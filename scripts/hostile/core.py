"""Cases, running one command under a timeout, digests, and the six outcomes.

Every case runs ``python -m igavox ...`` (or a custom function) in its own
working folder ``DIR/cases/<id>/`` and its own session, so that a hang, a
stray compile worker or a forgotten viewer server is killed with its whole
process group when the case ends.
"""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import signal
import stat
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

OUTCOMES = ("ok", "clear error", "traceback", "hang", "silent wrong", "data lost")
REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
LOCK_FILES = {"igavox.lock", "igavox.lock.owner"}   # a writer's lock, not the data
# address space of every command: a case that tries to allocate without bound (reading
# /dev/zero, a 1e200 grid) fails fast with MemoryError instead of taking a shared machine
MEMORY = 4 << 30
# stderr lines that are progress or compile notices, not the message of an error
NOISE = re.compile(r"^(frame \d+/\d+ |\[\d+/\d+\] |compiling: |igavox: compiling|"
                   r"igavox warmup: compiling|\s*$)")


@dataclass
class Run:
    """What one process did."""
    rc: int | None
    out: str
    err: str
    seconds: float
    timed_out: bool = False
    cmd: str = ""


@dataclass
class Outcome:
    outcome: str
    detail: str = ""
    rc: int | None = None
    first_line: str = ""
    message: str = ""
    cmd: str = ""
    flags: list = field(default_factory=list)


@dataclass
class Case:
    """One hostile case.

    ``argv`` are igavox's arguments (str, or bytes for names that are not
    UTF-8), relative to the case folder.  ``expected`` is ``ok`` (valid input,
    the output is checked), ``error`` (must be refused) or ``any`` (either,
    but an output must then be right).  ``check(ctx, run)`` returns a problem
    (``silent wrong``) or None; it is called whatever the exit code, so it can
    also look for half-written outputs after a refusal.  ``guard`` lists input
    paths that must come out unchanged (argv paths that exist before the run
    are added unless ``auto_guard`` is off); ``custom(ctx, case)`` replaces the
    whole run and returns an :class:`Outcome`.
    """
    id: str
    group: str
    argv: list = field(default_factory=list)
    expected: str = "ok"
    timeout: float = 60.0
    env: dict | None = None
    setup: Callable | None = None
    check: Callable | None = None
    guard: list = field(default_factory=list)
    auto_guard: bool = True
    names: list = field(default_factory=list)   # words a good error message names
    fsize: int | None = None                      # RLIMIT_FSIZE bytes (disk full)
    stdin: object = None
    custom: Callable | None = None
    prefix: list = field(default_factory=list)    # a wrapper's python argv instead of -m igavox
    note: str = ""                                 # how the command is run, for the report


SEVERITY = ("ok", "clear error", "silent wrong", "traceback", "data lost", "hang")


def worst(outs):
    """The most severe of several outcomes (a case made of several steps)."""
    return max(outs, key=lambda o: SEVERITY.index(o.outcome))


def show(argv) -> str:
    """A command line for people (bytes shown with surrogate escapes)."""
    return " ".join(shlex.quote(os.fsdecode(a) if isinstance(a, bytes) else str(a))
                    for a in argv)


def igavox_cmd(argv, prefix=()) -> list:
    """``python -m igavox ARGV``, or ``python PREFIX...`` (a wrapper that runs igavox)."""
    if prefix:
        return [PYTHON, *prefix]
    return [PYTHON, "-m", "igavox", *argv]


def base_env(extra=None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO / "src")
    env.pop("PYTHONWARNINGS", None)
    env["BROWSER"] = "true"             # `view --open` must not start a real browser
    for k, v in (extra or {}).items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def _limit(fsize):
    def pre():
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))
        if fsize is not None:
            # SIGXFSZ ignored: a write past the limit fails with EFBIG (what a
            # full disk looks like to the program) instead of killing it
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    return pre


def kill_group(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def spawn(cmd, cwd, env=None, fsize=None, stdin=None, out=None, err=None):
    """Start a process in its own session (its group id is its pid)."""
    return subprocess.Popen(cmd, cwd=cwd, env=env or base_env(), stdin=stdin or subprocess.DEVNULL,
                            stdout=out or subprocess.PIPE, stderr=err or subprocess.PIPE,
                            start_new_session=True, preexec_fn=_limit(fsize))


def run_process(cmd, cwd, *, timeout=60.0, env=None, fsize=None, stdin=None) -> Run:
    """Run to the end or the timeout; the whole group is killed afterwards.

    Output goes to unnamed temporary files outside ``cwd`` (a case folder may be a
    full disk, and a pipe could fill up while a hung process is waited for).
    """
    import tempfile
    cwd = Path(cwd)
    t0 = time.monotonic()
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        sin = open(stdin, "rb") if isinstance(stdin, (str, Path)) else None
        p = spawn(cmd, cwd, env, fsize, stdin=sin, out=fo, err=fe)
        timed_out = False
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
        kill_group(p.pid)
        p.wait()
        if sin:
            sin.close()
        rd = lambda f: (f.seek(0), f.read(1 << 20))[1].decode("utf-8", "replace")
        out, err = rd(fo), rd(fe)
    secs = time.monotonic() - t0
    return Run(None if timed_out else p.returncode, out, err, secs, timed_out, show(cmd))


# -- digests: what an input looked like before a command

def digest(path) -> dict | None:
    """relative path -> sha256 of every regular file under ``path`` (or of the file)."""
    p = Path(os.fsdecode(path)) if isinstance(path, bytes) else Path(path)
    if not os.path.lexists(p):
        return None
    if p.is_file() and not p.is_symlink():
        return {"": _sha(p)}
    if not p.is_dir():
        return {}
    out = {}
    for d, dirs, files in os.walk(p):
        for f in files:
            if f in LOCK_FILES:
                continue
            q = Path(d) / f
            rel = str(q.relative_to(p))
            try:
                st = os.lstat(q)
            except FileNotFoundError:
                continue
            if stat.S_ISREG(st.st_mode):
                out[rel] = _sha(q)
            else:
                out[rel] = "special"
    return out


def _sha(p) -> str:
    h = hashlib.sha256()
    try:
        with open(p, "rb") as f:
            for b in iter(lambda: f.read(1 << 20), b""):
                h.update(b)
    except OSError as exc:
        return f"unreadable {exc.errno}"
    return h.hexdigest()


def compare(before: dict | None, after: dict | None) -> tuple[str, str]:
    """('lost' | 'added' | '', what) between two digests."""
    if before is None:
        return "", ""
    if after is None:
        return "lost", "removed"
    gone = sorted(set(before) - set(after))
    changed = sorted(k for k in before if k in after and before[k] != after[k])
    added = sorted(set(after) - set(before))
    if gone or changed:
        what = [f"{len(changed)} changed ({', '.join(changed[:3]) or '-'})" if changed else "",
                f"{len(gone)} removed ({', '.join(gone[:3])})" if gone else ""]
        return "lost", "; ".join(w for w in what if w)
    if added:
        return "added", f"{len(added)} files written inside it ({', '.join(added[:3])})"
    return "", ""


def is_store(path) -> bool:
    return (Path(path) / "zarr.json").is_file() and (Path(path) / "labels").is_dir()


def store_sound(path, cwd) -> str | None:
    """None when ``igavox check`` passes on the store, else its first line."""
    r = run_process(igavox_cmd(["check", os.fspath(path)]), cwd, timeout=60)
    if r.rc == 0:
        return None
    # check lists each problem on stdout and sums them up on stderr
    return (first_lines(r.out) or first_lines(r.err) or f"exit {r.rc}")[:200]


# -- messages

def lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if not NOISE.match(ln)]


def first_lines(text: str) -> str:
    ls = [ln for ln in text.splitlines() if ln.strip()]
    return ls[0] if ls else ""


def error_line(text: str) -> str:
    """The line that says what went wrong (the one with 'error', else the last)."""
    ls = lines(text)
    for ln in ls:
        if "error" in ln.lower() or "traceback" in ln.lower():
            return ln
    return ls[-1] if ls else ""


def has_traceback(run: Run) -> bool:
    return "Traceback (most recent call last)" in run.err or \
        "Traceback (most recent call last)" in run.out


def traceback_summary(text: str) -> str:
    """The exception line of a traceback and the igavox frame it came from."""
    ls = text.splitlines()
    exc = ""
    where = ""
    for i, ln in enumerate(ls):
        if ln.startswith('  File "') and "/igavox/" in ln:
            where = ln.strip().split("/igavox/", 1)[1].replace('", line ', ":")
    for ln in reversed(ls):
        if ln and not ln.startswith(" ") and not ln.startswith("Traceback"):
            exc = ln
            break
    return f"{exc} (last igavox frame: {where})" if where else exc
