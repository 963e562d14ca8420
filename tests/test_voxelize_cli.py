"""``igavox voxelize``: the store it writes, resuming after a kill, one-line errors."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from igavox.cli import main
from igavox.store import VoxelStore


def _run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "igavox", *args], capture_output=True,
                          text=True, **kw)


def test_voxelize_writes_a_complete_store(tmp_path, capsys):
    out = str(tmp_path / "cube.zarr")
    assert main(["voxelize", "demo:cube", "-r", "16", "-o", out, "--frames", "0:8:2",
                 "--quiet", "--dtype", "float16"]) == 0
    text = capsys.readouterr().out
    for phase in ("extraction", "intersection", "infill", "inversion", "fields",
                  "store write"):
        assert phase in text
    s = VoxelStore.open(out)
    assert s.complete and s.spec.frame_indices == (0, 2, 4, 6)
    fr = s.read_frame(1)
    assert fr["labels"].max() == 1 and set(fr["fields"]) == {"position_magnitude", "height"}
    assert fr["fields"]["height"].dtype == np.float16
    # running it again writes nothing and succeeds
    assert main(["voxelize", "demo:cube", "-r", "16", "-o", out, "--frames", "0:8:2",
                 "--quiet", "--dtype", "float16"]) == 0
    assert "4 already written, 0 now" in capsys.readouterr().out


@pytest.mark.parametrize("sig, mode", [(signal.SIGKILL, "sequential"), (signal.SIGINT, "batch")])
def test_killed_run_resumes_from_finished_frames(tmp_path, capsys, sig, mode):
    out = str(tmp_path / "heart.zarr")
    args = ["voxelize", "demo:heart", "-r", "48", "-o", out, "--frames", "0:12",
            "--field", "strain:von_mises", "--quiet", "--mode", mode]
    p = subprocess.Popen([sys.executable, "-m", "igavox", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    deadline = time.time() + 240
    done = 0
    while time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
        if os.path.exists(out):
            try:
                done = int(VoxelStore.open(out).done_frames().sum())
            except Exception:  # noqa: BLE001 - the store may be mid-write
                continue
            if done >= 2:
                break
    assert p.poll() is None, "the run finished before it could be killed"
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    if sig == signal.SIGINT:  # Ctrl-C: one line, exit 130, no traceback
        assert p.returncode == 130 and b"Traceback" not in err, err
        assert len(err.decode().strip().splitlines()) == 1, err
    s = VoxelStore.open(out)
    finished = int(s.done_frames().sum())
    assert 2 <= finished < 12
    r = _run(*args)
    assert r.returncode == 0, r.stderr
    assert f"{finished} already written" in r.stdout or "already written" in r.stdout
    s = VoxelStore.open(out)
    assert s.complete
    # the resumed store equals an uninterrupted sequential run, frame by frame
    ref = str(tmp_path / "ref.zarr")
    assert main([*args[:5], ref, *args[6:-2]]) == 0
    capsys.readouterr()
    a, b = VoxelStore.open(out), VoxelStore.open(ref)
    for i in range(12):
        fa, fb = a.read_frame(i), b.read_frame(i)
        assert np.array_equal(fa["labels"], fb["labels"])
        np.testing.assert_array_equal(fa["fields"]["strain_von_mises"],
                                      fb["fields"]["strain_von_mises"])


def test_errors_are_one_line_with_exit_2(tmp_path):
    out = str(tmp_path / "o.zarr")
    r = _run("voxelize", "demo:cube", "-r", "8", "-o", out, "--frames", "5:2")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--frames" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = _run("voxelize", "demo:cube", "-r", "8", "-o", out, "--field", "nope")
    assert r.returncode == 2 and "no field 'nope'" in r.stderr
    assert _run("voxelize", "demo:cube", "-r", "8", "-o", out, "--quiet").returncode == 0
    r = _run("voxelize", "demo:cube", "-r", "10", "-o", out, "--quiet")
    assert r.returncode == 2 and out in r.stderr and "--overwrite" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_fields_add_needs_xi_and_then_matches_a_direct_run(tmp_path, capsys):
    a = str(tmp_path / "a.zarr")
    assert main(["voxelize", "demo:twisted_bar", "-r", "16", "-o", a, "--frames", "0:3",
                 "--field", "height", "--store-xi", "--quiet"]) == 0
    assert main(["fields", "add", a, "demo:twisted_bar", "--field", "position:x"]) == 0
    b = str(tmp_path / "b.zarr")
    assert main(["voxelize", "demo:twisted_bar", "-r", "16", "-o", b, "--frames", "0:3",
                 "--field", "position:x", "--quiet"]) == 0
    sa, sb = VoxelStore.open(a), VoxelStore.open(b)
    for i in range(3):
        x = sa.read_frame(i)["fields"]["position_x"]
        y = sb.read_frame(i)["fields"]["position_x"]
        assert np.allclose(x, y, rtol=0, atol=1e-5, equal_nan=True)
    c = str(tmp_path / "c.zarr")
    assert main(["voxelize", "demo:cube", "-r", "8", "-o", c, "--quiet"]) == 0
    capsys.readouterr()
    assert main(["fields", "add", c, "demo:cube", "--field", "height"]) == 2
    assert "--store-xi" in capsys.readouterr().err


@pytest.mark.parametrize("args, names", [
    (["-r", "0"], "-r/--resolution"), (["-r", "-3"], "-r/--resolution"),
    (["--voxel-size", "0"], "--voxel-size"), (["--voxel-size", "nan"], "--voxel-size"),
    (["--padding", "-1"], "--padding"), (["--tolerance", "0"], "--tolerance"),
    (["--shepard-power", "-2"], "--shepard-power"), (["--memory-limit", "lots"], "--memory-limit"),
])
def test_bad_options_name_the_option_and_write_nothing(tmp_path, capsys, args, names):
    out = tmp_path / "o.zarr"
    assert main(["voxelize", "demo:cube", "-o", str(out), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert names in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_progress_bar_reports_frames_and_eta(tmp_path, capsys):
    out = str(tmp_path / "cube.zarr")
    assert main(["voxelize", "demo:cube", "-r", "8", "-o", out, "--frames", "0:5"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    # not a terminal: one line per tenth of the run, the last one at 5/5
    assert len(err) == 5 and err[-1].startswith("frame 5/5 [") and "ETA 00:00:00" in err[-1]
    assert all("s/frame, ETA" in line for line in err)
    assert main(["voxelize", "demo:cube", "-r", "8", "-o", out + "2", "--frames", "0:5",
                 "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_a_store_of_an_earlier_layout_resumes_with_the_same_command(tmp_path, capsys):
    """A store begun before igavox had pyramids, shard layouts or the demos' time unit
    (one level, "legacy" chunks, no time unit) is resumed by the plain command, not
    refused for settings the user never gave; named settings still count."""
    from igavox.demos.cache import build_cached
    from igavox.voxelize.jobs.run import run_voxelize
    from igavox.voxelize.options import VoxelizeOptions
    path = str(tmp_path / "old.zarr")
    model = build_cached("cube")
    model.metadata["time_unit"] = ""

    def stop(done, total, per_frame):
        if done >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_voxelize(model, path, options=VoxelizeOptions(resolution=12), frames=[0, 1, 2],
                     store_layout={"levels": 1, "shards": "legacy"}, progress=stop)
    with VoxelStore.open(path) as s:
        assert s.spec.shards == "legacy" and "levels" not in s.spec.to_dict()
        assert s.spec.time_unit == "" and s.done_frames().sum() == 1
    assert main(["voxelize", "demo:cube", "-r", "12", "--frames", "0:3", "--quiet",
                 "-o", path]) == 0
    assert "1 already written, 2 now" in capsys.readouterr().out
    with VoxelStore.open(path) as s:
        assert s.complete and s.spec.shards == "legacy" and s.spec.levels == 1
    # a setting named on the command line is compared as before
    assert main(["voxelize", "demo:cube", "-r", "12", "--frames", "0:3", "--quiet",
                 "--levels", "2", "-o", path]) == 2
    assert "number of levels" in capsys.readouterr().err
    # --overwrite replaces it with a store of today's layout
    assert main(["voxelize", "demo:cube", "-r", "12", "--frames", "0:3", "--quiet",
                 "--overwrite", "-o", path]) == 0
    with VoxelStore.open(path) as s:
        assert s.complete and s.spec.shards == "auto" and s.spec.time_unit == "s"
