"""Running a case and classifying what happened as exactly one outcome.

Precedence, most severe first: hang, data lost, traceback, silent wrong,
then clear error (exit != 0) or ok.  A command killed by a signal we did not
send counts as a traceback (a crash).  Files added inside an input (an
export written into a store) without changing anything there count as
silent wrong; a changed or removed file, or a store that no longer passes
``igavox check``, is data lost.
"""

from __future__ import annotations

import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import core
from core import Case, Outcome, Run


@dataclass
class Ctx:
    out: Path              # DIR
    fx: Path               # DIR/fixtures
    cases: Path            # DIR/cases
    info: dict             # facts about the fixtures (shapes, fields, frames)
    servers: dict          # long-lived helpers (the HTTP suite's server)

    def f(self, name: str) -> str:
        """Absolute path of a fixture."""
        return str(self.fx / name)

    def copy(self, name: str, dest: Path, as_name: str | None = None) -> Path:
        """A private copy of a fixture in the case folder (cases that damage it)."""
        src = self.fx / name
        dst = dest / (as_name or name)
        if src.is_dir():
            shutil.copytree(src, dst, symlinks=True,
                            ignore=shutil.ignore_patterns(*core.LOCK_FILES))
        else:
            shutil.copy2(src, dst)
        return dst


def _paths_in(argv, cwd: Path, output: str | None) -> list:
    """argv tokens that name existing files or folders (not the output)."""
    found = []
    for i, a in enumerate(argv):
        if isinstance(a, str) and (a.startswith("-") or a.startswith("demo:")):
            continue
        if i and argv[i - 1] in ("-o", "--output"):   # the output itself (an input may
            continue                                  # have the same name: -o STORE)
        p = a if isinstance(a, bytes) else str(a)
        full = os.path.join(os.fsencode(cwd), os.fsencode(p))
        try:
            st = os.stat(full)
        except (OSError, ValueError):
            continue
        import stat as _st
        if _st.S_ISREG(st.st_mode) or _st.S_ISDIR(st.st_mode):
            if full.startswith(b"/dev") or full.startswith(b"/proc"):
                continue
            found.append(full)
    return found


def _output_arg(argv):
    for i, a in enumerate(argv):
        if a in ("-o", "--output") and i + 1 < len(argv):
            return argv[i + 1]
    return None


def judge_error(case: Case, run: Run) -> Outcome:
    """An exit != 0 without a traceback: a clear error, with notes on its message."""
    msg = core.error_line(run.err) or core.error_line(run.out)
    body = core.lines(run.err)
    flags = []
    if not body:
        flags.append("no message")
    elif len(body) > 2 and case.group != "check":
        flags.append(f"long message ({len(body)} lines)")
    words = [w for w in case.names if w]
    norm = lambda t: str(t).lower().replace("-", " ").replace("_", " ").strip()
    if msg and words and not any(norm(w) in norm(msg) for w in words):
        flags.append("names none of: " + ", ".join(map(str, words[:4])))
    if case.expected == "ok":
        flags.append("refused a valid input")
    return Outcome("clear error", "; ".join(flags), run.rc, core.first_lines(run.err),
                   msg, run.cmd, flags)


def classify(case: Case, run: Run, lost: tuple, problem: str | None) -> Outcome:
    first = core.first_lines(run.err)
    msg = core.error_line(run.err) or core.error_line(run.out)
    if run.timed_out:
        return Outcome("hang", f"no exit within {case.timeout:.0f} s; killed", None, first,
                       msg, run.cmd)
    kind, what = lost
    if kind == "lost":
        tb = " (and a traceback: " + core.traceback_summary(run.err) + ")" \
            if core.has_traceback(run) else ""
        return Outcome("data lost", what + tb, run.rc, first, msg, run.cmd)
    if core.has_traceback(run):
        return Outcome("traceback", core.traceback_summary(run.err + run.out), run.rc, first,
                       msg, run.cmd)
    if run.rc is not None and run.rc < 0:
        return Outcome("traceback", f"killed by signal {-run.rc}", run.rc, first, msg, run.cmd)
    if run.rc == 0:
        if case.expected == "error":
            why = problem or (what if kind == "added" else "") or "exit 0"
            return Outcome("silent wrong", "accepted: " + why, 0, first, msg, run.cmd)
        if problem or kind == "added":
            return Outcome("silent wrong", problem or what, 0, first, msg, run.cmd)
        return Outcome("ok", "", 0, first, msg, run.cmd)
    if problem or kind == "added":
        return Outcome("silent wrong", f"exit {run.rc} ({msg[:120]}) but "
                       + (problem or what), run.rc, first, msg, run.cmd)
    return judge_error(case, run)


def folder_name(case_id: str) -> str:
    """The case's folder: its id with only safe characters (zarr and fsspec read ':' and
    '::' in paths as protocol syntax)."""
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in case_id)


def run_case(ctx: Ctx, case: Case) -> Outcome:
    cwd = ctx.cases / folder_name(case.id)
    if cwd.exists():
        _rmtree(cwd)
    cwd.mkdir(parents=True)
    try:
        subs = (case.setup(ctx, cwd) if case.setup else None) or {}
        # "@name" tokens of argv are what setup made (a file whose name it chose)
        case.argv = [subs.get(a[1:], a) if isinstance(a, str) and a.startswith("@") else a
                     for a in case.argv]
        if case.custom:
            return case.custom(ctx, case, cwd)
        output = _output_arg(case.argv)
        guards = [os.fsencode(os.path.join(cwd, g)) if not os.path.isabs(os.fsdecode(g))
                  else os.fsencode(g) for g in case.guard]
        if case.auto_guard:
            guards += [g for g in _paths_in(case.argv, cwd, output) if g not in guards]
        before = {g: core.digest(g) for g in guards}
        run = core.run_process(core.igavox_cmd(case.argv, case.prefix), cwd,
                               timeout=case.timeout, env=core.base_env(case.env),
                               fsize=case.fsize, stdin=case.stdin)
        run.cmd = "igavox " + core.show(case.argv) + (f"   [{case.note}]" if case.note else "")
        lost = ("", "")
        for g in guards:
            kind, what = core.compare(before[g], core.digest(g))
            name = os.path.relpath(os.fsdecode(g), cwd)
            if kind == "lost" or (kind == "added" and not lost[0]):
                lost = (kind, f"{name}: {what}")
            if core.is_store(os.fsdecode(g)) and kind:
                bad = core.store_sound(os.fsdecode(g), cwd)
                if bad:
                    lost = ("lost", f"{name} no longer passes igavox check: {bad}")
            if kind == "lost":
                break
        problem = None
        if case.check and not run.timed_out:
            try:
                problem = case.check(ctx, run, cwd)
            except Exception as exc:   # a validator that cannot read the output
                problem = f"output unreadable ({type(exc).__name__}: {str(exc)[:150]})"
        return classify(case, run, lost, problem)
    except Exception as exc:
        tb = traceback.format_exc(limit=3)
        return Outcome("traceback", f"HARNESS ERROR {type(exc).__name__}: {exc} {tb[-300:]}",
                       None, "", "", case.id, ["harness"])


def _rmtree(p: Path) -> None:
    for d, dirs, files in os.walk(p):
        for x in dirs:
            try:
                os.chmod(os.path.join(d, x), 0o755)
            except OSError:
                pass
    shutil.rmtree(p, ignore_errors=True)


def timed(ctx: Ctx, case: Case) -> tuple[Outcome, float]:
    t0 = time.monotonic()
    res = run_case(ctx, case)
    return res, time.monotonic() - t0
