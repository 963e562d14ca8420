"""Progress of every long command: one implementation, one look.

:class:`StatusLine` writes a status on standard error: on a terminal one line
rewritten in place, elsewhere (a log, CI) a line at most every ``interval``
seconds or when the caller says it matters, so that logs stay short.  The
three kinds of progress igavox reports are built on it:

* :class:`Progress`: frames of voxelize, fields add, export, export-mesh and
  render (``frame 12/200 [====    ] 0.41 s/frame, ETA 00:01:22``);
* :func:`compile_progress`: numba kernels compiled by a cold first run;
* :func:`step_progress`: the steps of ``igavox warmup``.
"""

from __future__ import annotations

import sys
import time

__all__ = ["StatusLine", "Progress", "compile_progress", "step_progress"]


class StatusLine:
    """A status line on ``stream`` (default: standard error).

    Parameters
    ----------
    quiet : bool
        Write nothing.
    interval : float
        Off a terminal: seconds between lines unless :meth:`show` is told ``force``.
    """

    def __init__(self, quiet: bool = False, *, stream=None, interval: float = 10.0):
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval
        self._last = -float("inf")
        self._open = False          # a terminal line waiting for its newline

    def show(self, text: str, *, force: bool = False, final: bool = False) -> None:
        """Show ``text``; ``final`` ends a terminal's line, ``force`` writes it off one."""
        if self.quiet:
            return
        if self.tty:
            print("\r" + text + ("" if final else "\x1b[K"), end="\n" if final else "",
                  file=self.stream, flush=True)
            self._open = not final
            return
        now = time.monotonic()
        if force or final or now - self._last >= self.interval:
            self._last = now
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        """End a terminal's line left open."""
        if self._open and not self.quiet:
            print("", file=self.stream, flush=True)
            self._open = False


class Progress:
    """Frames done, seconds per frame and the time left: ``progress(done, total, per_frame)``.

    Off a terminal: one line per tenth of the frames (and the last).
    """

    def __init__(self, quiet: bool, *, stream=None):
        self.line = StatusLine(quiet, stream=stream, interval=float("inf"))
        self.tenth = -1

    @property
    def quiet(self) -> bool:
        return self.line.quiet

    def __call__(self, done: int, total: int, per_frame: float) -> None:
        eta = per_frame * (total - done)
        width = 30
        fill = int(width * done / total) if total else width
        text = (f"frame {done}/{total} [{'=' * fill}{' ' * (width - fill)}] "
                f"{per_frame:.2f} s/frame, ETA {time.strftime('%H:%M:%S', time.gmtime(eta))}")
        tenth = done * 10 // total if total else 10
        self.line.show(text, force=tenth != self.tenth, final=done >= total)
        self.tenth = tenth


def compile_progress(*, stream=None):
    """``progress(done, total, running)`` for kernels compiled by a cold first run.

    Off a terminal: a line per finished kernel, and at least every 10 s.
    """
    line = StatusLine(stream=stream, interval=10.0)
    t0 = time.perf_counter()
    state = {"done": -1}

    def progress(done, total, running):
        now = time.perf_counter() - t0
        what = ", ".join(r.rsplit(".", 2)[-2] + "." + r.rsplit(".", 1)[-1] for r in running)
        if line.tty:
            text = f"compiling: {done}/{total} kernels, {now:4.0f} s  {what:<50.50}"
        else:
            text = f"compiling: {done}/{total} kernels, {now:.0f} s ({what or 'done'})"
        line.show(text, force=done != state["done"])
        state["done"] = done

    progress.close = line.close
    return progress


def step_progress(quiet: bool, *, extra=None, stream=None):
    """``progress(label, i, n)`` for a command's steps: ``[i+1/n] label (12 s, EXTRA)``.

    ``extra()`` adds a note to each line (warmup: the compile seconds so far).
    """
    line = StatusLine(quiet, stream=stream)
    line.tty = False     # one line per step, on a terminal too: the steps are a log of what ran
    t0 = time.perf_counter()

    def progress(label, i, n):
        note = f", {extra()}" if extra is not None else ""
        line.show(f"[{i + 1}/{n}] {label} ({time.perf_counter() - t0:.0f} s{note})",
                  force=True)

    return progress
