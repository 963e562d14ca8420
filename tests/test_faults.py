"""The fault matrix (outcomes tabled in docs/reliability.md).

Malformed inputs, kill -9 of sequential and batch runs at random points,
SIGINT, SIGTERM, a full disk, two writers, a deleted and a corrupted chunk,
a run too large for the memory, a broken frame record: each ends in exit 0
or 2 with one line and no traceback, leaves no half-made store behind, and
the same command run again gives a store bit-identical to an uninterrupted
run (compared with :func:`assert_same_store`, array by array, bit by bit).
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from igavox.cli import main
from igavox.store import VoxelStore

from _cli import igavox_command as _cmd, one_line as _one_line
from _stores import edit_metadata

MODEL = "demo:twisted_bar"                     # 8 frames, 2 fields: ~3 s a run
ARGS = ["-r", "40", "--frames", "0:8", "--quiet", "--store-xi"]


def _run(*args, **kw):
    return subprocess.run(_cmd(*args), capture_output=True, text=True, timeout=300, **kw)


def assert_same_store(a: str, b: str) -> None:
    """Every frame of every array bit-identical (NaNs included), both complete."""
    sa, sb = VoxelStore.open(a), VoxelStore.open(b)
    assert sa.complete and sb.complete and sa.spec == sb.spec
    assert [f.name for f in sa.fields] == [f.name for f in sb.fields]
    for i in range(sa.n_frames):
        fa, fb = sa.read_frame(i), sb.read_frame(i)
        for key in ("labels", "xi", "flags"):
            assert (fa[key] is None) == (fb[key] is None)
            if fa[key] is not None:
                assert fa[key].tobytes() == fb[key].tobytes(), (key, i)
        for n in fa["fields"]:
            assert fa["fields"][n].tobytes() == fb["fields"][n].tobytes(), (n, i)
    assert sa.field_stats == sb.field_stats


def leftovers(folder) -> list[str]:
    """Temporaries of a store beside it (``.tmp-<pid>``, ``.old-<pid>``)."""
    return sorted(p for p in os.listdir(folder) if ".tmp-" in p or ".old-" in p)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted sequential run, and how long a whole run takes."""
    out = str(tmp_path_factory.mktemp("ref") / "ref.zarr")
    t0 = time.perf_counter()
    r = _run("voxelize", MODEL, "-o", out, *ARGS)
    assert r.returncode == 0, r.stderr
    return out, time.perf_counter() - t0


# ------------------------------------------------------------ malformed input
def _gshape(shared_data) -> str:
    return (shared_data / "gismo" / "head2024" / "GshapedVolume.xml").read_text()


_MUTATIONS = {
    "truncated": lambda s: s[: len(s) // 2],
    "garbage": lambda s: "\x00\xff garbage \x01" * 40,
    "nan": lambda s: s.replace("0.737", "nan", 1),
    "inf": lambda s: s.replace("0.737", "inf", 1),
    "knots": lambda s: s.replace("0.142857142857 0.285714285714", "0.285714285714 0.142857142857"),
    "degree": lambda s: s.replace('degree="2"', 'degree="-1"', 1),
    "count": lambda s: s.replace("0.698 0.746 0.0", "", 1),
    "laughs": lambda s: ('<?xml version="1.0"?><!DOCTYPE xml [<!ENTITY a0 "aaaaaaaaaa">'
                         + "".join(f'<!ENTITY a{i} "' + f"&a{i - 1};" * 10 + '">'
                                   for i in range(1, 10)) + "]><xml>&a9;</xml>"),
}


@pytest.mark.parametrize("case", sorted(_MUTATIONS))
def test_malformed_gismo_input_one_line_and_no_store(shared_data, tmp_path, capsys, case):
    bad = tmp_path / f"{case}.xml"
    bad.write_text(_MUTATIONS[case](_gshape(shared_data)))
    out = tmp_path / "o.zarr"
    assert main(["voxelize", str(bad), "-r", "8", "-o", str(out), "--quiet"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(bad) in line
    assert not out.exists() and sorted(os.listdir(tmp_path)) == [bad.name]


@pytest.mark.parametrize("case", ["truncated", "garbage", "empty"])
def test_malformed_native_input_one_line_and_no_store(tmp_path, capsys, case):
    igv = tmp_path / "cube.igv"
    assert main(["demo", "cube", "-o", str(igv)]) == 0
    data = igv.read_bytes()
    igv.write_bytes({"truncated": data[: len(data) // 3], "empty": b"",
                     "garbage": data[:64] + bytes(range(256)) * 8}[case])
    capsys.readouterr()
    out = tmp_path / "o.zarr"
    assert main(["voxelize", str(igv), "-r", "8", "-o", str(out), "--quiet"]) == 2
    assert str(igv) in _one_line(capsys.readouterr().err)
    assert not out.exists() and sorted(os.listdir(tmp_path)) == ["cube.igv"]


# ------------------------------------------------------------ signals
def _kill_at_random(out, sig, delays, mode, after_store=False):
    """Start the run, send ``sig`` after each delay (one run per delay), then finish it."""
    outcomes = []
    for d in delays:
        p = subprocess.Popen(_cmd("voxelize", MODEL, "-o", out, *ARGS, "--mode", mode),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if after_store:          # Ctrl-C lands in the frame loop, not in Python's start-up
            t_end = time.time() + 60
            while not os.path.exists(out) and p.poll() is None and time.time() < t_end:
                time.sleep(0.02)
        time.sleep(d)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        outcomes.append((p.returncode, err))
    r = _run("voxelize", MODEL, "-o", out, *ARGS, "--mode", mode)
    assert r.returncode == 0, r.stderr
    return outcomes


@pytest.mark.parametrize("mode", ["sequential", "batch"])
def test_kill9_at_random_points_resumes_bit_identical(tmp_path, reference, mode):
    ref, wall = reference
    rng = np.random.default_rng(13 if mode == "batch" else 31)
    out = str(tmp_path / "k.zarr")
    outcomes = _kill_at_random(out, signal.SIGKILL, rng.uniform(0.05, wall, 2), mode)
    assert all(rc in (-signal.SIGKILL, 0) for rc, _ in outcomes), outcomes
    assert_same_store(out, ref)
    assert leftovers(tmp_path) == []


_WRITE_STALLS = """
import os, sys, threading, time
import zarr.storage._local as local
from igavox.cli import main
real = local._put
def put(path, value, exclusive=False):
    if "/c/3/" in str(path).replace(os.sep, "/"):      # frame 3's first chunk
        with open(sys.argv[1] + ".tmp", "w") as f:
            f.write(" ".join(sorted(t.name for t in threading.enumerate())))
        os.replace(sys.argv[1] + ".tmp", sys.argv[1])
        time.sleep(120)                                  # killed here
    return real(path, value, exclusive)
local._put = put
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("mode", ["sequential", "batch"])
def test_kill9_while_the_writer_thread_writes_keeps_complete_frames(tmp_path, reference, mode):
    ref, _ = reference
    out, marker = str(tmp_path / "w.zarr"), str(tmp_path / "writing")
    p = subprocess.Popen([sys.executable, "-c", _WRITE_STALLS, marker, "voxelize", MODEL,
                          "-o", out, *ARGS, "--mode", mode],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.time() + 240
    while not os.path.exists(marker) and p.poll() is None and time.time() < t_end:
        time.sleep(0.02)
    assert os.path.exists(marker), p.communicate()[1]
    time.sleep(0.5)                       # the compute of the next frames goes on meanwhile
    p.kill()
    p.communicate(timeout=60)
    # the chunks were written from the writer thread, beside the compute
    assert "igavox-store-writer" in open(marker).read().split()
    assert list(np.flatnonzero(VoxelStore.open(out).done_frames())) == [0, 1, 2]
    r = _run("voxelize", MODEL, "-o", out, *ARGS, "--mode", mode)
    assert r.returncode == 0, r.stderr
    assert_same_store(out, ref)
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_resume_bit_identical(tmp_path, reference, sig):
    ref, wall = reference
    out = str(tmp_path / "s.zarr")
    mode = "batch" if sig == signal.SIGINT else "sequential"
    outcomes = _kill_at_random(out, sig, [0.3 if sig == signal.SIGINT else 0.5 * wall], mode,
                               after_store=sig == signal.SIGINT)
    (rc, err), = outcomes
    if rc != 0:                # Ctrl-C: exit 130, SIGTERM: 143; one line either way
        assert rc == (130 if sig == signal.SIGINT else 143), err
        assert "run the same command again" in _one_line(err)
    assert_same_store(out, ref)
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------ full disk
def test_full_disk_keeps_finished_frames_and_resumes(tmp_path, reference, capsys, monkeypatch):
    """ENOSPC injected into zarr's file writes after the 3rd frame's first chunk."""
    import zarr.storage._local as local
    ref, _ = reference
    out = str(tmp_path / "d.zarr")
    real, calls = local._put, {"n": 0}

    def put(path, value, exclusive=False):
        if "/c/3/" in str(path).replace(os.sep, "/"):
            calls["n"] += 1
            if calls["n"] > 1:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, value, exclusive)

    monkeypatch.setattr(local, "_put", put)
    assert main(["voxelize", MODEL, "-o", out, *ARGS]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "No space left on device" in line and "frame 3" in line
    monkeypatch.undo()
    s = VoxelStore.open(out)
    assert list(np.flatnonzero(s.done_frames())) == [0, 1, 2]       # finished frames kept
    assert main(["voxelize", MODEL, "-o", out, *ARGS]) == 0
    assert "3 already written, 5 now" in capsys.readouterr().out
    assert_same_store(out, ref)


# ------------------------------------------------------------ two writers
def test_second_writer_fails_at_once_naming_the_pid_or_waits(tmp_path, reference):
    ref, _ = reference
    out = str(tmp_path / "w.zarr")
    shutil.copytree(ref, out)
    holder = VoxelStore.open(out, mode="r+")          # this process holds the lock
    t0 = time.perf_counter()
    second = [subprocess.Popen(_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
              for args in (["fields", "add", out, MODEL, "--field", "position:y"],
                           ["voxelize", MODEL, "-o", out, *ARGS],
                           ["check", out, "--repair"])]
    for p in second:
        _, err = p.communicate(timeout=120)
        line = _one_line(err)
        assert p.returncode == 2 and f"is being written by pid {os.getpid()}" in line, line
    assert time.perf_counter() - t0 < 60               # at once (start-up aside)
    # --wait: both `fields add` queue behind the lock; both fields end up registered
    waiting = [subprocess.Popen(_cmd("fields", "add", out, MODEL, "--field", f, "--wait"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for f in ("position:y", "position:z")]
    time.sleep(1.0)
    assert all(p.poll() is None for p in waiting)       # still waiting
    holder.close()
    for p in waiting:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    s = VoxelStore.open(out)
    assert {"position_y", "position_z"} <= {f.name for f in s.fields}
    assert s.read_frame(5)["fields"]["position_z"].dtype == np.float32
    assert _run("check", out).returncode == 0


# ------------------------------------------------------------ damaged chunks
def _flip(path, lo=100, hi=300):
    b = bytearray(open(path, "rb").read())
    hi = min(hi, len(b) - 4)
    for k in range(lo, hi):
        b[k] ^= 0x5A
    open(path, "wb").write(bytes(b))


def test_deleted_and_corrupted_chunks_are_named_and_repaired(tmp_path, reference, capsys):
    ref, _ = reference
    out = str(tmp_path / "c.zarr")
    shutil.copytree(ref, out)
    os.remove(os.path.join(out, "labels", "patches", "0", "c", "3", "0", "0", "0"))
    assert main(["fields", "add", out, MODEL, "--field", "position:y"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "array 'labels/patches/0', frame 3: chunk c/3/0/0/0 is missing" in line
    shutil.rmtree(out)
    shutil.copytree(ref, out)
    xi_chunk = os.path.join(out, "xi", "c", "5", "0", "0", "0", "0")
    _flip(xi_chunk)
    assert main(["fields", "add", out, MODEL, "--field", "position:y"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "array 'xi', frame 5" in line and "checksum" in line
    os.remove(os.path.join(out, "fields", "height", "c", "2", "0", "0", "0"))
    assert main(["check", out]) == 1
    text = capsys.readouterr().out
    assert "frame 2, array 'fields/height': chunk c/2/0/0/0 is missing" in text
    assert "frame 5, array 'xi'" in text and "checksum" in text
    assert main(["check", out, "--repair"]) == 0
    text = capsys.readouterr().out
    # the interrupted `fields add` of position_y is named too: it is finished after the rerun
    assert "marked frames 2, 5 not done" in text and "again for position_y" in text
    assert list(np.flatnonzero(~VoxelStore.open(out).done_frames())) == [2, 5]
    assert main(["voxelize", MODEL, "-o", out, *ARGS]) == 0
    assert "6 already written, 2 now" in capsys.readouterr().out
    assert main(["fields", "add", out, MODEL, "--field", "position:y"]) == 0
    assert main(["check", out]) == 0
    clean = str(tmp_path / "clean.zarr")
    shutil.copytree(ref, clean)
    assert main(["fields", "add", clean, MODEL, "--field", "position:y"]) == 0
    assert_same_store(out, clean)


# ------------------------------------------------------------ smaller ones
def test_overwrite_with_the_same_settings_resumes(tmp_path, reference, capsys):
    ref, _ = reference
    out = str(tmp_path / "o.zarr")
    shutil.copytree(ref, out)
    assert main(["fields", "add", out, MODEL, "--field", "position:y"]) == 0
    capsys.readouterr()
    assert main(["voxelize", MODEL, "-o", out, *ARGS, "--overwrite"]) == 0
    text = capsys.readouterr().out
    assert "same settings, so it is resumed, not replaced" in text
    assert "8 already written, 0 now" in text
    assert "position_y" in {f.name for f in VoxelStore.open(out).fields}   # added field kept
    assert main(["voxelize", MODEL, "-o", out, "-r", "24", "--frames", "0:2", "--quiet",
                 "--overwrite"]) == 0                       # other settings: replaced
    assert "0 already written, 2 now" in capsys.readouterr().out
    assert VoxelStore.open(out).n_frames == 2 and leftovers(tmp_path) == []


def test_smaller_defects(tmp_path, reference, capsys):
    ref, _ = reference
    out = str(tmp_path / "s.zarr")
    shutil.copytree(ref, out)
    # a finished rerun prints the store's totals (not zeros), and nothing to do
    assert main(["voxelize", MODEL, "-o", out, *ARGS]) == 0
    text = capsys.readouterr().out
    recs = VoxelStore.open(out).attrs["frames"]
    inside = sum(r["frame"]["inside_voxels"] for r in recs)
    assert inside > 0 and f"store totals over 8 frames: inside voxels {inside}," in text
    assert "nothing to do" in text
    # fields add twice: the second exits 0 saying nothing was to do
    assert main(["fields", "add", out, MODEL, "--field", "position:y"]) == 0
    capsys.readouterr()
    assert main(["fields", "add", out, MODEL, "--field", "position:y"]) == 0
    assert "already added with the same settings; nothing to do" in capsys.readouterr().out
    # --frames past the model: refused in one line
    assert main(["voxelize", MODEL, "-o", str(tmp_path / "f.zarr"), "-r", "8",
                 "--frames", "0:100", "--quiet"]) == 2
    assert "stop 100 is past the model's 8 frames" in _one_line(capsys.readouterr().err)
    # a hand-broken frame record: one line naming the frame; check names it as a problem
    edit_metadata(out, lambda meta, _root: meta["frames"][4].pop("stats"))
    assert main(["voxelize", MODEL, "-o", out, *ARGS]) == 2
    assert "the record of frame 4" in _one_line(capsys.readouterr().err)
    assert main(["check", out]) == 1
    assert (f"{out}: frame 4, metadata 'igavox.frames[4].stats': is missing"
            in capsys.readouterr().out.splitlines())


def test_store_write_time_is_the_tables(tmp_path, capsys):
    out = str(tmp_path / "t.zarr")
    assert main(["voxelize", "demo:cube", "-r", "24", "--frames", "0:3", "-o", out,
                 "--quiet"]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines()
               if ln.startswith("store write"))
    table = float(row.split()[2])
    stored = VoxelStore.open(out).timings["store_write"]
    assert stored > 0 and abs(stored - table) < 1e-3 + 1e-6 * table


def test_a_second_ctrl_c_while_a_stopped_run_removes_its_new_store_leaves_none(tmp_path):
    """A run stopped before its first frame removes the store it created; a second
    Ctrl-C in the middle of that removal leaves no part of a store at the path (which
    the next run would refuse as not igavox's), and the next run completes."""
    out = str(tmp_path / "s.zarr")
    script = f"""if True:
        import os, shutil, sys
        from igavox.cli import main
        from igavox.voxelize.voxelizer import Voxelizer
        stopped = []
        def frame(self, t):
            stopped.append(t)
            raise KeyboardInterrupt          # the first Ctrl-C, in the first frame
        Voxelizer.frame = frame
        real = shutil.rmtree
        def cut_short(p, *args, **kw):
            if stopped and os.path.isdir(p):   # the removal of the new store
                first = sorted(os.listdir(p))[0]
                real(os.path.join(p, first), ignore_errors=True)
                raise KeyboardInterrupt      # the second Ctrl-C
            return real(p, *args, **kw)
        shutil.rmtree = cut_short
        sys.exit(main(["voxelize", {MODEL!r}, "-o", {out!r}, *{ARGS!r}]))
    """
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 130, r.stderr
    assert "run the same command again" in _one_line(r.stderr)
    assert not os.path.lexists(out), sorted(os.listdir(out))
    r = _run("voxelize", MODEL, "-o", out, *ARGS)
    assert r.returncode == 0, r.stderr
    assert VoxelStore.open(out).complete
    assert leftovers(tmp_path) == []
