"""Every writer through the fault harness: complete output or none, never exit 0 with a broken file.

Each writer (every export format, export-mesh, render's PNG, mp4, GIF and
folder, convert's native model) runs in a child process into a folder that
is full at several points (a small tmpfs, else a file-size limit; see
``tests/_disk.py``), read-only, missing, killed with SIGKILL at a random time
or stopped with SIGINT or SIGTERM.  After each fault: a non-zero exit with one
line naming the output and the reason, every file under a final name decodes
(``tests/_outputs.py``), and the same command run again (with room) exits 0
with an output equal to a clean run's, leaving no temporary behind.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
import zlib

import numpy as np
import pytest

from _cli import igavox_command
from _disk import FULL_REASONS, MOUNT, read_only, small_disk
from _outputs import contents, temporaries

MODEL = "demo:twisted_bar"

#: writer -> (arguments with {store} and {out}, the final file that completes the output)
WRITERS = {
    "export vti": (["export", "{store}", "--format", "vti", "-o", "{out}/e"], "e.pvd"),
    "export vtkhdf": (["export", "{store}", "--format", "vtkhdf", "-o", "{out}/e.vtkhdf"],
                      "e.vtkhdf"),
    "export nrrd": (["export", "{store}", "--format", "nrrd", "-o", "{out}/n"],
                    "n/labels_00007.nrrd"),
    "export nrrd 4d": (["export", "{store}", "--format", "nrrd", "--layout", "4d",
                        "-o", "{out}/n"], "n/labels.nrrd"),
    "export raw": (["export", "{store}", "--format", "raw", "-o", "{out}/r"], "r.json"),
    "export-mesh vtu": (["export-mesh", MODEL, "-o", "{out}/m.vtu"], "m.pvd"),
    "export-mesh vtkhdf": (["export-mesh", MODEL, "-o", "{out}/m.vtkhdf"], "m.vtkhdf"),
    "render png": (["render", "{store}", "--size", "96x64", "-o", "{out}/i.png"], "i.png"),
    "render mp4": (["render", "{store}", "--size", "96x64", "-o", "{out}/i.mp4"], "i.mp4"),
    "render gif": (["render", "{store}", "--size", "96x64", "-o", "{out}/i.gif"], "i.gif"),
    "render folder": (["render", "{store}", "--size", "96x64", "-o", "{out}/f/"],
                      "f/frame_00007.png"),
    "convert": (["convert", MODEL, "-o", "{out}/m.igv"], "m.igv"),
}


def _argv(writer: str, store: str, out: str) -> list[str]:
    args, _ = WRITERS[writer]
    argv = [a.format(store=store, out=out) for a in args]
    return igavox_command(*argv, *(["--quiet"] if argv[0] not in ("convert",) else []))


def _run(argv, preexec=None, timeout=300):
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout,
                          preexec_fn=preexec)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    d = tmp_path_factory.mktemp("store")
    s = str(d / "s.zarr")
    r = _run(igavox_command("voxelize", MODEL, "-r", "32", "-o", s, "--quiet"))
    assert r.returncode == 0, r.stderr
    return s


@pytest.fixture(scope="module")
def clean(store, tmp_path_factory):
    """Each writer's output from an uninterrupted run: its contents and its wall time."""
    out = {}
    for w in WRITERS:
        d = str(tmp_path_factory.mktemp("clean"))
        t0 = time.perf_counter()
        r = _run(_argv(w, store, d))
        assert r.returncode == 0, (w, r.stderr)
        out[w] = (contents(d), time.perf_counter() - t0, _size(d))
    return out


def _size(folder: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(folder) for f in fs)


def _assert_one_line(err: str, *needles: str) -> str:
    lines = [x for x in err.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert any(n in lines[0] for n in needles), lines[0]
    return lines[0]


def _assert_complete_or_absent(d: str, final: str, clean_contents: dict) -> None:
    got = contents(d)            # raises Broken for any file under a final name that is not
    for rel, digest in got.items():
        if rel in clean_contents and not rel.endswith(".json"):
            assert digest == clean_contents[rel], f"{rel} differs from a clean run's"
    if os.path.exists(os.path.join(d, final)):
        assert got == clean_contents, "the output is there but not complete"


def _rerun_equals_clean(writer, store, d, clean_contents):
    r = _run(_argv(writer, store, d))
    assert r.returncode == 0, (writer, r.stderr)
    assert contents(d) == clean_contents
    assert temporaries(d) == []


@pytest.mark.parametrize("writer", list(WRITERS))
def test_full_disk_leaves_complete_output_or_none(writer, store, clean, tmp_path):
    clean_contents, _, total = clean[writer]
    final = WRITERS[writer][1]
    for k, fraction in enumerate((0.2, 0.7)):
        d = str(tmp_path / f"disk{k}")
        with small_disk(d, int(total * fraction) + 4096 * (not MOUNT)) as preexec:
            r = _run(_argv(writer, store, d), preexec=preexec)
            if r.returncode == 0:          # it fitted: then it is complete
                assert contents(d) == clean_contents
            else:
                assert r.returncode == 2, r.stderr
                _assert_one_line(r.stderr, *FULL_REASONS)
                _assert_complete_or_absent(d, final, clean_contents)
            if MOUNT:
                subprocess.run(["mount", "-o", "remount,size=256m", d], check=True)
            _rerun_equals_clean(writer, store, d, clean_contents)


@pytest.mark.parametrize("writer", list(WRITERS))
def test_read_only_and_missing_folders_give_one_line(writer, store, tmp_path):
    ro = str(tmp_path / "ro")
    with read_only(ro) as effective:
        if effective:
            r = _run(_argv(writer, store, ro))
            assert r.returncode == 2
            _assert_one_line(r.stderr, "Read-only file system", "Permission denied")
            assert os.listdir(ro) == []
    missing = str(tmp_path / "no" / "such")
    r = _run(_argv(writer, store, missing))
    assert r.returncode == 2
    _assert_one_line(r.stderr, "does not exist")
    assert not os.path.exists(tmp_path / "no")


@pytest.mark.parametrize("writer", list(WRITERS))
def test_kill9_and_ctrl_c_then_the_same_command_completes(writer, store, clean, tmp_path):
    clean_contents, wall, _ = clean[writer]
    final = WRITERS[writer][1]
    rng = np.random.default_rng(zlib.crc32(writer.encode()))
    # SIGKILL for every writer; Ctrl-C and SIGTERM take the same path: one each, alternating
    other = (signal.SIGINT, signal.SIGTERM)[list(WRITERS).index(writer) % 2]
    for sig in (signal.SIGKILL, other):
        d = str(tmp_path / sig.name)
        os.makedirs(d)
        p = subprocess.Popen(_argv(writer, store, d), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        delay = rng.uniform(0.0, max(0.1, wall))
        if sig != signal.SIGKILL:
            # Ctrl-C and SIGTERM once igavox writes (its lock or a first file is there):
            # before, the interpreter is still starting and Python's own handling applies
            t0 = time.perf_counter()
            while not os.listdir(d) and p.poll() is None and time.perf_counter() - t0 < 60:
                time.sleep(0.01)
            delay *= 0.5
        time.sleep(delay)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        if p.returncode == -sig and sig != signal.SIGKILL:
            # the signal came after the command had finished, while the interpreter ended
            assert contents(d) == clean_contents, err
        elif p.returncode != 0 and sig != signal.SIGKILL:
            # stopped: exit 130 (Ctrl-C) or 143 (SIGTERM) with one line
            assert p.returncode in (130, 143), err
            _assert_one_line(err, "run the same command again")
        _assert_complete_or_absent(d, final, clean_contents)
        if writer == "convert" and os.path.exists(os.path.join(d, final)):
            continue        # finished before the signal: convert never replaces a model
        _rerun_equals_clean(writer, store, d, clean_contents)


#: the writers whose files HDF5 writes through igavox's guarded file object
HDF5_WRITERS = ["export vtkhdf", "export-mesh vtkhdf", "convert"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.parametrize("writer", HDF5_WRITERS)
def test_a_stop_inside_hdf5s_write_callback_waits_until_hdf5_returns(
        writer, sig, store, clean, tmp_path):
    """Ctrl-C or SIGTERM that lands while HDF5 writes through its file driver's Python
    callback as h5py drops an object (a dataset closed, its chunk cache flushed:
    an exception there leaves HDF5 mid-write and the process crashed) still stops
    the command with its one line once HDF5 has returned; the same command then
    completes."""
    d = str(tmp_path / "out")
    os.makedirs(d)
    argv = _argv(writer, store, d)[3:]             # after "python -m igavox"
    script = f"""if True:
        import os, signal, sys
        signal.signal(signal.SIGINT, signal.default_int_handler)   # as in a terminal
        from igavox.cli import main
        from igavox.output import GuardedFile
        callbacks = {{GuardedFile.seek.__code__, GuardedFile.write.__code__}}
        calls = 0
        def profile(frame, event, arg):
            global calls
            # called by HDF5 straight from igavox's line (no h5py method between):
            # h5py is releasing an object
            if (event == "call" and frame.f_code in callbacks
                    and "igavox" in frame.f_back.f_code.co_filename):
                calls += 1
                if calls == 3:
                    os.kill(os.getpid(), {int(sig)})
        sys.setprofile(profile)
        code = main({argv!r})
        sys.setprofile(None)
        print("callbacks", calls)
        sys.exit(code)
    """
    import sys
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=300)
    assert "callbacks" in r.stdout and int(r.stdout.split()[-1]) >= 3, r.stdout
    assert r.returncode == (143 if sig == signal.SIGTERM else 130), r.stderr
    _assert_one_line(r.stderr, "terminated (SIGTERM)" if sig == signal.SIGTERM
                     else "interrupted")
    _assert_complete_or_absent(d, WRITERS[writer][1], clean[writer][0])
    if writer == "convert" and os.path.exists(os.path.join(d, WRITERS[writer][1])):
        return          # HDF5 wrote its last block: convert never replaces a model
    _rerun_equals_clean(writer, store, d, clean[writer][0])
