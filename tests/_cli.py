"""Helpers of the tests that run igavox's command line in a child process."""

from __future__ import annotations

import sys


def igavox_command(*args) -> list[str]:
    """``python -m igavox ARGS...`` with this interpreter."""
    return [sys.executable, "-m", "igavox", *args]


def one_line(err: str) -> str:
    """The one line of a user error on stderr (and no traceback)."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]
