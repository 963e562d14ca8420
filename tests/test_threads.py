"""igavox.threads.run_chunks: every chunk once; an error stops the hand-out and waits."""

from __future__ import annotations

import threading
import time

import pytest

from igavox import threads


def test_every_chunk_runs_once():
    seen, lock = [], threading.Lock()

    def fn(a, b):
        with lock:
            seen.append((a, b))
    threads.run_chunks(fn, 103, 10)
    assert sorted(seen) == [(a, min(a + 10, 103)) for a in range(0, 103, 10)]


def test_an_error_waits_for_the_running_calls_and_starts_no_more(monkeypatch):
    monkeypatch.setattr(threads, "n_threads", lambda: 2)
    state = {"finished": [], "started": []}

    def fn(a, b):
        state["started"].append(a)
        if a == 1:
            time.sleep(0.05)
            raise KeyboardInterrupt   # as Ctrl-C in a kernel's caller
        time.sleep(0.3)                # a kernel still writing into the caller's arrays
        state["finished"].append(a)
    with pytest.raises(KeyboardInterrupt):
        threads.run_chunks(fn, 50, 1)
    # the call that was running when the error came had finished before it propagated,
    # and no chunk started after the error was seen
    assert 0 in state["finished"]
    assert len(state["started"]) <= 3
