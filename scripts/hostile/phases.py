"""Cases in two steps: a run that is cut short (a signal, a full disk), what it left at
the final names, then the same command again, which must finish the job.

The outcome is the worse of the two steps: a traceback or hang in either;
``data lost`` when an input store is broken; ``silent wrong`` when an output
at its final name is incomplete or the finished output is wrong; a rerun
that fails counts as a clear error flagged "the rerun failed".  A full-disk
case whose steps all behave ends as the clear error its first run gave.
"""

from __future__ import annotations

import signal

import core
import engine
from core import Outcome, worst


def judge_cut(case, r1, expect, what) -> Outcome | None:
    """The interrupted run's own outcome, or None when it behaved."""
    if r1.timed_out:
        return Outcome("hang", f"{what}: no exit within 20 s after it", None,
                       core.first_lines(r1.err), "", r1.cmd)
    if core.has_traceback(r1):
        return Outcome("traceback", f"{what}: " + core.traceback_summary(r1.err), r1.rc,
                       core.first_lines(r1.err), core.error_line(r1.err), r1.cmd)
    if r1.rc is not None and r1.rc < 0 and -r1.rc not in (signal.SIGKILL, signal.SIGTERM):
        return Outcome("traceback", f"{what}: died of signal {-r1.rc}", r1.rc, "", "", r1.cmd)
    if expect == "sigint" and r1.rc not in (130, 0):
        return Outcome("silent wrong", f"{what}: exit {r1.rc} (expected 130)", r1.rc,
                       core.first_lines(r1.err), core.error_line(r1.err), r1.cmd)
    return None


def run(case, cwd, first, inspect, rerun_argv, final, expect="error", what="interrupted",
        env=None, before_rerun=None, exists_ok=False) -> Outcome:
    """``first()`` -> Run; ``inspect(run1)`` / ``final(run2)`` -> (kind, text) or None.

    ``exists_ok``: the rerun may refuse because the output exists, when it is complete.
    """
    r1 = first()
    outs = []
    bad = judge_cut(case, r1, expect, what)
    if bad:
        outs.append(bad)
    note = f"{what} after {getattr(r1, 'sent', None) or 0:.2f} s" \
        if getattr(r1, "sent", None) is not None else what
    if r1.rc == 0 and expect in ("sigint", "kill"):
        note += " (it had already finished)"
    p = _safe(inspect, r1, "what it left at the final name")
    if p:
        kind, text = p
        outs.append(Outcome("data lost" if kind == "lost" else "silent wrong",
                            f"{note}: {text}", r1.rc, core.first_lines(r1.err),
                            core.error_line(r1.err), r1.cmd))
    if expect == "error" and r1.rc == 0:
        note += " (it did not fail)"
    if before_rerun:
        before_rerun()
    r2 = core.run_process(core.igavox_cmd(rerun_argv), cwd, timeout=120, env=core.base_env(env))
    r2.cmd = "then again: igavox " + core.show(rerun_argv)
    if r2.timed_out:
        outs.append(Outcome("hang", "the rerun did not finish within 120 s", None, "", "",
                            r1.cmd + "; " + r2.cmd))
    elif core.has_traceback(r2):
        outs.append(Outcome("traceback", "the rerun: " + core.traceback_summary(r2.err), r2.rc,
                            core.first_lines(r2.err), "", r1.cmd + "; " + r2.cmd))
    elif r2.rc != 0 and exists_ok and "exists" in core.error_line(r2.err) and \
            not _safe(final, r2, "the output"):
        pass
    elif r2.rc != 0:
        msg = core.error_line(r2.err)
        outs.append(Outcome("clear error", "the rerun failed: " + msg, r2.rc,
                            core.first_lines(r2.err), msg, r1.cmd + "; " + r2.cmd,
                            ["the rerun failed"]))
    else:
        p = _safe(final, r2, "the output")
        if p:
            kind, text = p
            outs.append(Outcome("data lost" if kind == "lost" else "silent wrong",
                                f"after the rerun: {text}", 0, "", "", r1.cmd + "; " + r2.cmd))
    if outs:
        out = worst(outs)
        out.cmd = out.cmd or r1.cmd
        return out
    if expect == "error" and r1.rc != 0:
        # the refusal on the full disk is judged like any error message
        o = engine.judge_error(case, r1)
        o.detail = "; ".join(x for x in (note + ", then the rerun finished", o.detail) if x)
        o.cmd = r1.cmd + "; then the same command"
        return o
    return Outcome("ok", note, r1.rc, core.first_lines(r1.err), core.error_line(r1.err),
                   r1.cmd + "; then the same command")


def _safe(fn, run, what):
    """A validator's verdict; one that cannot even read the file says so."""
    try:
        return fn(run)
    except Exception as exc:
        return "wrong", f"{what} is unreadable ({type(exc).__name__}: {str(exc)[:150]})"
