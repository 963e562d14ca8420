"""``voxelize --dask``: frames over a Dask LocalCluster of worker processes.

The truth is a single-process run of the same command: every array of every
frame must be bit-identical (NaN patterns included), and so must every frame
record apart from its timings.  One test kills a worker process right after it
wrote a frame's chunks and before its result reached the driver; one
interrupts a run and resumes it; one runs the CLI.
"""

import functools
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from igavox.demos import build  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402
from igavox.store import VoxelStore  # noqa: E402
from igavox.store.integrity import verify  # noqa: E402
from igavox.voxelize.jobs.distributed import local_cluster, worker_cache_info  # noqa: E402
from igavox.voxelize.options import VoxelizeOptions  # noqa: E402
from igavox.voxelize.jobs.run import run_voxelize  # noqa: E402

from _stores import store_arrays  # noqa: E402

# the store's lock files sit beside the zarr hierarchy; zarr's listing warns about them

FRAMES = list(range(6))
OPTIONS = VoxelizeOptions(resolution=20, store_xi=True)
# the driver and the workers load the model with this one function
LOADER = functools.partial(build, "heart")


@pytest.fixture(scope="module")
def heart():
    return LOADER()


@pytest.fixture(scope="module")
def reference(heart, tmp_path_factory):
    """The single-process store: heart at 20R, frames 0..5, with xi and flags."""
    path = str(tmp_path_factory.mktemp("ref") / "ref.zarr")
    run_voxelize(heart, path, options=OPTIONS, frames=FRAMES)
    return path


@pytest.fixture(scope="module")
def client():
    cluster = local_cluster(2)          # the workers of `voxelize --dask local:2`
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


def assert_identical(path, ref):
    got, meta = store_arrays(path)
    want, ref_meta = store_arrays(ref)
    assert sorted(got) == sorted(want)
    assert {"labels/patches/0", "xi", "flags", "fields/strain_von_mises"} <= set(got)
    for name, a in want.items():
        b = got[name]
        assert a.shape == b.shape and a.dtype == b.dtype, name
        # bytes, not values: NaN == NaN and -0.0 != 0.0
        assert np.array_equal(np.ascontiguousarray(a).view(np.uint8),
                              np.ascontiguousarray(b).view(np.uint8)), name
    assert meta["complete"] and ref_meta["complete"]
    for i, (r, q) in enumerate(zip(meta["frames"], ref_meta["frames"])):
        assert r is not None, f"frame {i} not done"
        for key in ("stats", "frame", "chunks"):
            assert r[key] == q[key], (i, key)
    assert meta["field_stats"] == ref_meta["field_stats"]
    assert meta["spec"] == ref_meta["spec"]
    inside = want["labels/patches/0"] > 0
    assert 0 < inside.sum() < inside.size            # the heart is really in the frames
    with VoxelStore.open(path) as s:
        assert verify(s) == []                       # igavox check: nothing stale or broken


def test_two_workers_bit_identical(heart, reference, client, tmp_path):
    client.wait_for_workers(2)
    path = str(tmp_path / "d.zarr")
    rep = run_voxelize(heart, path, options=OPTIONS, frames=FRAMES, dask=client,
                       loader=LOADER)
    assert rep.frames_written == 6 and rep.frames_resumed == 0
    assert sum(rep.dask["workers"].values()) == 6
    assert rep.dask["model"] == "loader"
    assert_identical(path, reference)
    # the per-topology setup ran once per worker, not once per frame
    caches = client.run(worker_cache_info)
    assert sum(n for c in caches.values() for n in c.values()) >= 6
    assert all(len(c) <= 1 for c in caches.values())
    assert len(rep.dask["setup_seconds"]) <= len(caches)
    # the phase totals are those the store recorded
    with VoxelStore.open(path) as s:
        assert rep.seconds_per_phase == pytest.approx(s.timings)


def test_scattered_model_bit_identical(heart, reference, client, tmp_path):
    """Without a loader the model itself is sent to the workers (Python API)."""
    client.wait_for_workers(2)
    path = str(tmp_path / "s.zarr")
    rep = run_voxelize(heart, path, options=OPTIONS, frames=FRAMES[:3], dask=client)
    assert rep.dask["model"] == "scattered"
    got, _ = store_arrays(path)
    want, _ = store_arrays(reference)
    for name in want:
        assert np.array_equal(got[name].view(np.uint8), want[name][:3].view(np.uint8)), name


class KillAfterChunks(distributed.WorkerPlugin):
    """Kills its worker process (SIGKILL) once, when a frame task has written its
    chunks and returned, before the result reaches the scheduler."""

    def __init__(self, marker):
        self.marker = marker

    def transition(self, key, start, finish, **kwargs):
        if start != "executing" or finish != "memory" or "igavox-frame-" not in str(key):
            return
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.write(fd, f"{os.getpid()} {key}".encode())
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)


def test_killed_worker_is_retried(heart, reference, client, tmp_path):
    client.wait_for_workers(2)
    marker = str(tmp_path / "killed")
    client.register_plugin(KillAfterChunks(marker), name="igavox-kill")
    try:
        path = str(tmp_path / "k.zarr")
        rep = run_voxelize(heart, path, options=OPTIONS, frames=FRAMES, dask=client,
                           loader=LOADER)
    finally:
        client.unregister_worker_plugin("igavox-kill")
    pid, key = open(marker).read().split()
    frame = int(key.split("-")[2])
    # the killed worker's record never reached the driver: another worker rewrote it
    assert not any(w.endswith(f":{pid}") for w in rep.dask["workers"])
    assert rep.frames_written == 6 and sum(rep.dask["workers"].values()) == 6
    assert VoxelStore.open(path).done_frames()[frame]
    assert_identical(path, reference)
    client.wait_for_workers(2)            # the nanny restarted the killed one


def test_interrupted_run_resumes(heart, reference, client, tmp_path):
    client.wait_for_workers(2)
    path = str(tmp_path / "r.zarr")

    def stop(done, total, per_frame):
        if done >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_voxelize(heart, path, options=OPTIONS, frames=FRAMES, dask=client, loader=LOADER,
                     progress=stop)
    with VoxelStore.open(path) as s:        # the lock was released; committed frames kept
        done = s.done_frames()
        assert 2 <= done.sum() < 6 and not s.complete
    rep = run_voxelize(heart, path, options=OPTIONS, frames=FRAMES, dask=client,
                       loader=LOADER)
    assert rep.frames_resumed == done.sum() and rep.frames_written == 6 - done.sum()
    assert_identical(path, reference)


def test_bad_options_are_one_line_errors(heart, tmp_path):
    path = str(tmp_path / "e.zarr")
    for dask, mode, what in (("local:0", "sequential", "local:N with N >= 1"),
                             ("local:x", "sequential", "local:N"),
                             ("local:2", "batch", "--mode batch does not apply")):
        with pytest.raises(IgavoxError, match=what):
            run_voxelize(heart, path, options=OPTIONS, frames=FRAMES, dask=dask, mode=mode)
    assert not os.path.exists(path)         # refused before anything was created


def test_cli_local_cluster(reference, tmp_path):
    path = str(tmp_path / "cli.zarr")
    r = subprocess.run([sys.executable, "-m", "igavox", "voxelize", "demo:heart", "-r", "20",
                        "--frames", "0:6", "--store-xi", "--dask", "local:2", "--quiet",
                        "-o", path], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "dask (local:2, tcp://127.0.0.1:" in r.stdout
    assert_identical(path, reference)
    bad = subprocess.run([sys.executable, "-m", "igavox", "voxelize", "demo:cube", "-r", "8",
                          "--dask", "local:zero", "-o", str(tmp_path / "x.zarr")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "local:N" in bad.stderr


def test_a_local_cluster_gets_the_model_in_memory_not_its_loader(heart, monkeypatch):
    """The workers of ``local:N`` receive the driver's model instead of each loading it
    (building the heart demo costs a worker more than receiving it); a scheduler's
    workers elsewhere, a model read frame by frame and a model too large to copy per
    worker keep the loader."""
    import igavox.voxelize.jobs.cluster_use as run
    from igavox.model import Model
    assert run.send_model_instead("local:2", heart)
    assert not run.send_model_instead("tcp://127.0.0.1:8786", heart)

    class Frames:                       # a frame source: each frame read when asked for
        def __init__(self, frames):
            self.frames = frames

        def __len__(self):
            return len(self.frames)

        def __getitem__(self, t):
            return self.frames[t]
    lazy = Model(patches=heart.patches, control_points=Frames(heart.frames),
                 times=heart.times, fields=list(heart.fields.values()), validate=False)
    assert not run.send_model_instead("local:2", lazy)
    size = heart.frames.nbytes + sum(f.values.nbytes for f in heart.fields.values())
    monkeypatch.setattr(run, "_SENT_MODEL_BYTES", size - 1)
    assert not run.send_model_instead("local:2", heart)


@pytest.mark.parametrize("after", [0.6, 1.5, 2.5, 3.5, 5.0])
def test_ctrl_c_to_the_process_group_is_one_line_and_exit_130(tmp_path, after):
    """A terminal's Ctrl-C reaches the driver and every worker (one process group), at
    any moment from the cluster's start to the frames: one line, exit code 130, no
    worker traceback or log, no worker left behind; then the run resumes to the end."""
    import re
    import time
    path = str(tmp_path / "c.zarr")
    cmd = [sys.executable, "-m", "igavox", "voxelize", "demo:heart", "-r", "40",
           "--frames", "0:8", "--dask", "local:2", "-o", path]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    time.sleep(after)
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=180)
    lines = [ln for ln in err.splitlines() if not ln.startswith("frame ")]
    if p.returncode == 0:          # the run was done before the Ctrl-C came
        assert "Traceback" not in err
        return
    assert p.returncode == 130, err
    # ("igavox: ..." when it came while the interpreter still started)
    assert len(lines) == 1 and re.fullmatch(
        r"igavox( voxelize)?: interrupted; finished frames are kept, run the same command "
        r"again to resume", lines[0]), err
    deadline = time.time() + 30
    while time.time() < deadline:   # the workers end with the driver
        try:
            os.killpg(p.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        raise AssertionError("processes of the interrupted run are still alive")
    r = subprocess.run(cmd + ["--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    with VoxelStore.open(path) as s:
        assert s.complete


def test_a_second_cluster_on_the_machine_prints_nothing(tmp_path):
    """Port 8787 taken (another Dask cluster, another igavox run): the run's scheduler
    listens elsewhere without a word about it."""
    import socket
    sock = socket.socket()
    try:
        sock.bind(("0.0.0.0", 8787))
        sock.listen()
    except OSError:
        pass                                  # already taken: the same situation
    try:
        r = subprocess.run([sys.executable, "-m", "igavox", "voxelize", "demo:heart", "-r",
                            "12", "--frames", "0:2", "--quiet", "--dask", "local:2", "-o",
                            str(tmp_path / "p.zarr")], capture_output=True, text=True,
                           timeout=300)
    finally:
        sock.close()
    assert r.returncode == 0 and r.stderr == "", r.stderr
