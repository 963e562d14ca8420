"""The one progress implementation of every command: terminal and log behaviour."""

from __future__ import annotations

import io

from igavox.cli.progress import Progress, StatusLine, compile_progress, step_progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_frames_off_a_terminal_one_line_per_tenth_and_the_last():
    out = io.StringIO()
    p = Progress(False, stream=out)
    for done in range(1, 101):
        p(done, 100, 0.5)
    lines = out.getvalue().splitlines()
    assert len(lines) == 11                    # tenths 0 .. 10, each once
    assert lines[0].startswith("frame 1/100 [") and "0.50 s/frame" in lines[0]
    assert lines[-1].startswith("frame 100/100 [" + "=" * 30 + "]")
    assert "ETA 00:00:00" in lines[-1]
    assert "\r" not in out.getvalue()


def test_frames_on_a_terminal_one_line_rewritten_then_ended():
    out = _Tty()
    p = Progress(False, stream=out)
    for done in range(1, 4):
        p(done, 3, 2.0)
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    assert "ETA 00:00:04" in text          # two frames left of 2 s after the first


def test_quiet_writes_nothing():
    out = _Tty()
    p = Progress(True, stream=out)
    p(1, 2, 1.0)
    p(2, 2, 1.0)
    step_progress(True, stream=out)("a step", 0, 2)
    assert out.getvalue() == ""


def test_log_lines_are_throttled_unless_forced():
    out = io.StringIO()
    line = StatusLine(stream=out, interval=3600)
    line.show("one")
    line.show("two")                 # within the interval: dropped
    line.show("three", force=True)
    line.show("four", final=True)
    assert out.getvalue().splitlines() == ["one", "three", "four"]


def test_compile_progress_a_line_per_finished_kernel_off_a_terminal():
    out = io.StringIO()
    progress = compile_progress(stream=out)
    progress(0, 2, ["igavox.a.b.kernel_one"])
    progress(0, 2, ["igavox.a.b.kernel_one"])        # nothing new: throttled
    progress(1, 2, ["igavox.a.b.kernel_two"])
    progress(2, 2, [])
    progress.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3
    assert lines[0].startswith("compiling: 0/2 kernels") and "b.kernel_one" in lines[0]
    assert lines[-1].startswith("compiling: 2/2 kernels") and lines[-1].endswith("(done)")


def test_steps_one_line_each_even_on_a_terminal():
    out = _Tty()
    progress = step_progress(False, extra=lambda: "compile 3 s", stream=out)
    progress("voxelize", 0, 2)
    progress("render", 1, 2)
    lines = out.getvalue().splitlines()
    assert [ln.split(" (")[0] for ln in lines] == ["[1/2] voxelize", "[2/2] render"]
    assert all(ln.endswith(", compile 3 s)") for ln in lines)
