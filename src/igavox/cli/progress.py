"""The progress bar of every long command (voxelize, export, export-mesh, render)."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """A progress bar with ETA on stderr (one line per tenth when not a terminal)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, done: int, total: int, per_frame: float) -> None:
        if self.quiet:
            return
        eta = per_frame * (total - done)
        width = 30
        fill = int(width * done / total)
        line = (f"frame {done}/{total} [{'=' * fill}{' ' * (width - fill)}] "
                f"{per_frame:.2f} s/frame, ETA {time.strftime('%H:%M:%S', time.gmtime(eta))}")
        if self.tty:
            print("\r" + line, end="" if done < total else "\n", file=sys.stderr, flush=True)
        elif done == total or done * 10 // total != self.last:
            self.last = done * 10 // total
            print(line, file=sys.stderr, flush=True)
