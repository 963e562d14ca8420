"""Where outputs may go and what ``--overwrite`` replaces; inputs that are not files.

An output that is, or lies inside, an input store or model (through a
symlink too) is refused with or without ``--overwrite`` and the input stays
byte for byte as it was; ``--overwrite`` replaces an earlier export as a
whole (no file of it stays); FIFOs and devices given as inputs, absurd sizes
and rates, and file names that are not UTF-8 under a strict UTF-8 terminal
each end in one line.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from igavox.cli import main
from igavox.export import export_store
from igavox.store import VoxelStore

from _cli import igavox_command, one_line

MODEL = "demo:twisted_bar"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = str(tmp_path_factory.mktemp("in") / "s.zarr")
    assert main(["voxelize", MODEL, "-r", "24", "-o", s, "--quiet"]) == 0
    return s


def _tree_digest(path: str) -> str:
    d = hashlib.sha256()
    for root, dirs, files in sorted(os.walk(path)):
        dirs.sort()
        for f in sorted(files):
            p = os.path.join(root, f)
            d.update(os.path.relpath(p, path).encode())
            with open(p, "rb") as fh:
                d.update(fh.read())
    return d.hexdigest()


FORMATS = ["vti", "vtkhdf", "nrrd", "raw"]


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("overwrite", [False, True])
def test_an_export_into_its_input_store_is_refused(fmt, overwrite, store, tmp_path, capsys):
    link = tmp_path / "link.zarr"
    link.symlink_to(store)
    before = _tree_digest(store)
    for out in (store, os.path.join(store, "zarr.json"), os.path.join(store, "x"),
                os.path.join(store, "labels", "y"), str(link / "z")):
        argv = ["export", store, "--format", fmt, "-o", out, "--quiet"]
        assert main(argv + (["--overwrite"] if overwrite else [])) == 2, out
        line = one_line(capsys.readouterr().err)
        assert "igavox never writes into its inputs" in line
    assert _tree_digest(store) == before
    assert VoxelStore.open(store).complete


def test_render_and_export_mesh_into_their_inputs_are_refused(store, tmp_path, capsys):
    before = _tree_digest(store)
    assert main(["render", store, "--size", "32x24", "-o", os.path.join(store, "a.png")]) == 2
    assert "never writes into its inputs" in one_line(capsys.readouterr().err)
    assert main(["render", store, "--size", "32x24", "-o", store + "/", "--overwrite"]) == 2
    assert "never writes into its inputs" in one_line(capsys.readouterr().err)
    assert _tree_digest(store) == before
    m = str(tmp_path / "m.igv")
    assert main(["convert", MODEL, "-o", m]) == 0
    capsys.readouterr()
    with open(m, "rb") as fh:
        model_bytes = fh.read()
    assert main(["export-mesh", m, "-o", m + "/x.vtu"]) == 2
    assert "never writes into its inputs" in one_line(capsys.readouterr().err)
    assert main(["voxelize", m, "-r", "8", "-o", m, "--overwrite", "--quiet"]) == 2
    assert "never writes into its inputs" in one_line(capsys.readouterr().err)
    with open(m, "rb") as fh:
        assert fh.read() == model_bytes


def _files(folder) -> set[str]:
    return {os.path.relpath(os.path.join(d, f), folder)
            for d, _, fs in os.walk(folder) for f in fs}


@pytest.mark.parametrize("fmt", ["vti", "nrrd"])
def test_overwrite_replaces_the_whole_previous_export(fmt, store, tmp_path, capsys):
    out = str(tmp_path / "e")
    assert main(["export", store, "--format", fmt, "-o", out, "--quiet"]) == 0
    assert main(["export", store, "--format", fmt, "-o", out, "--frames", "0:3",
                 "--field", "height", "--quiet", "--overwrite"]) == 0
    capsys.readouterr()
    names = {f for f in _files(tmp_path) if not os.path.basename(f).startswith(".")}
    frame_files = {f for f in names if f.endswith((".vti", ".nrrd"))}
    assert frame_files == {os.path.join("e", f"{'e_' if fmt == 'vti' else 'height_'}"
                                        f"{i:05d}.{fmt}") for i in range(3)}


def test_raw_overwrite_after_an_interrupted_export_keeps_no_stale_byte(store, tmp_path):
    out = str(tmp_path / "r")

    def stop_after_five(done, total, _):
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        export_store(store, out, format="raw", progress=stop_after_five)
    assert os.path.getsize(out + ".labels.raw.partial") > 0
    export_store(store, out, format="raw", frames="0:3", labels=True, overwrite=True)
    s = VoxelStore.open(store)
    Z, Y, X = s.spec.grid.array_shape
    data = np.fromfile(out + ".labels.raw", dtype=s.spec.labels_dtype)
    assert data.size == 3 * Z * Y * X
    want = np.stack([s.read_frame(i)["labels"] for i in range(3)]).reshape(-1)
    assert np.array_equal(data, want)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".partial")]
    assert sorted(f for f in os.listdir(tmp_path) if not f.startswith(".")) == \
        ["r.igavox-export.json", "r.json", "r.labels.raw"]


@pytest.mark.parametrize("argv, needle", [
    (["render", "{s}", "-o", "{o}/m.gif", "--fps", "0.001"], "a .gif movie plays"),
    (["render", "{s}", "-o", "{o}/m.gif", "--fps", "500"], "a .gif movie plays"),
    (["render", "{s}", "-o", "{o}/m.mp4", "--fps", "nan"], "--fps"),
    (["render", "{s}", "-o", "{o}/m.mp4", "--fps", "inf"], "--fps"),
    (["render", "{s}", "-o", "{o}/no/such/m.png"], "does not exist"),
    (["voxelize", MODEL, "--voxel-size", "1e200", "-o", "{o}/v.zarr"], "larger than the model"),
    (["voxelize", MODEL, "--voxel-size", "1e-200", "-o", "{o}/v.zarr"], "voxels across"),
    (["voxelize", MODEL, "-r", "100000000", "-o", "{o}/v.zarr"], "voxels across"),
    (["voxelize", MODEL, "--frames", "::-1", "-o", "{o}/v.zarr"], "step must be positive"),
    (["voxelize", MODEL, "--shepard-power", "1e300", "-o", "{o}/v.zarr"], "--shepard-power"),
    (["voxelize", MODEL, "--memory-limit", "nan", "-o", "{o}/v.zarr"], "--memory-limit"),
    (["voxelize", MODEL, "--padding", "100000000", "-o", "{o}/v.zarr"], "--padding"),
    (["export", "{s}", "--format", "raw", "--frames", "5:2:0", "-o", "{o}/r"], "step"),
])
def test_absurd_values_get_one_line_and_no_output(argv, needle, store, tmp_path, capsys):
    argv = [a.format(s=store, o=tmp_path) for a in argv]
    assert main(argv + ["--quiet"]) == 2
    assert needle in one_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == []


def test_fifos_and_devices_as_inputs_are_refused_without_reading(tmp_path):
    fifo = str(tmp_path / "model.xml")
    os.mkfifo(fifo)
    for argv in (["info", fifo], ["voxelize", fifo, "-o", str(tmp_path / "v.zarr")],
                 ["convert", fifo, "-o", str(tmp_path / "m.igv")], ["info", "/dev/zero"],
                 ["export-mesh", fifo, "-o", str(tmp_path / "m.vtu")]):
        r = subprocess.run(igavox_command(*argv), capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (argv, r.stderr)
        assert "is not a regular file" in one_line(r.stderr)
    assert sorted(os.listdir(tmp_path)) == ["model.xml"]


def test_file_names_that_are_not_utf8_print_escaped_under_a_strict_terminal(tmp_path):
    env = {**os.environ, "PYTHONIOENCODING": "utf-8:strict", "LC_ALL": "C"}
    base = os.fsencode(str(tmp_path))
    s = base + b"/\xff.zarr"
    run = lambda *a: subprocess.run(igavox_command(*a), capture_output=True, env=env,  # noqa
                                    timeout=300)
    r = run("voxelize", MODEL, "-r", "8", "-o", s, "--quiet")
    assert r.returncode == 0 and b"Traceback" not in r.stderr, r.stderr
    assert b"\\xff.zarr" in r.stdout
    for argv in (("check", s), ("export", s, "--format", "raw", "-o", base + b"/\xfe",
                                "--quiet"), ("info", base + b"/\xfd.xml")):
        r = run(*argv)
        assert b"Traceback" not in r.stderr, (argv, r.stderr)
        out = (r.stdout + r.stderr).decode("ascii")       # escaped: plain ASCII
        assert "\\x" in out, out


@pytest.mark.parametrize("fmt, name", [("vti", "o.pvd"), ("vtkhdf", "o.vtkhdf"),
                                       ("raw", "o.json"), ("nrrd", "o")])
def test_a_users_file_at_the_output_name_is_never_replaced(fmt, name, store, tmp_path,
                                                           capsys):
    target = tmp_path / name
    if fmt == "nrrd":
        target.mkdir()
        (target / "notes.txt").write_text("keep")
    else:
        target.write_text("keep")
    for extra in ([], ["--overwrite"]):
        out = str(tmp_path / ("o.pvd" if fmt == "vti" else "o.vtkhdf" if fmt == "vtkhdf"
                              else "o"))
        assert main(["export", store, "--format", fmt, "-o", out, "--quiet", *extra]) == 2
        assert "igavox will not replace it" in one_line(capsys.readouterr().err)
    kept = target / "notes.txt" if fmt == "nrrd" else target
    assert kept.read_text() == "keep"


@pytest.mark.parametrize("fmt", ["nrrd", "vti"])
def test_a_folder_left_by_a_run_killed_at_its_first_manifest_is_resumed(fmt, store, tmp_path,
                                                                       capsys):
    """kill -9 between the export folder's creation and its first manifest: the folder
    holds only that manifest's temporary, from a process that is gone."""
    from igavox.output import temporary_name
    folder = tmp_path / "o"
    folder.mkdir()
    manifest = str(folder / ".igavox-export.json")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    tmp = temporary_name(manifest).replace(f"tmp-{os.getpid()}", f"tmp-{dead}")
    assert os.path.dirname(tmp) == str(folder) and tmp != temporary_name(manifest)
    with open(tmp, "w") as fh:
        fh.write('{"igavox_export": 2, "key"')          # cut off mid-write
    out = str(folder) if fmt == "nrrd" else str(folder) + ".pvd"     # vti: o.pvd, frames in o/
    assert main(["export", store, "--format", fmt, "-o", out, "--quiet"]) == 0
    capsys.readouterr()
    assert os.path.exists(manifest) and not os.path.exists(tmp)


@pytest.mark.parametrize("argv, needle", [
    (["export", "{s}", "--format", "raw", "--layout", "4d", "-o", "{o}/r"], "--layout"),
    (["export", "{s}", "--format", "nrrd", "--no-compress", "-o", "{o}/n"], "--no-compress"),
    (["render", "{s}", "-o", "{o}/i.png", "--fps", "5"], "--fps applies to a movie"),
    (["voxelize", MODEL, "--memory-limit", "1G", "-o", "{o}/v.zarr"], "--mode batch"),
    (["voxelize", MODEL, "--shepard-power", "3", "-o", "{o}/v.zarr"], "--interp shepard"),
    (["export", "{s}", "--format", "raw", "-o", ""], "empty"),
    (["export", "{s}", "--format", "vti", "-o", "{other}", "--overwrite"], "is a Zarr store"),
    (["export", "{s}", "--format", "raw", "-o", "{other}/labels/x"], "inside the Zarr store"),
    (["voxelize", MODEL, "-r", "8", "-o", "{other}/inner.zarr"], "inside the Zarr store"),
    (["export-mesh", MODEL, "-o", "{other}/m.vtu"], "inside the Zarr store"),
])
def test_options_that_do_not_apply_and_outputs_in_other_stores_are_refused(
        argv, needle, store, tmp_path, tmp_path_factory, capsys):
    other = str(tmp_path_factory.mktemp("other") / "c.zarr")
    shutil.copytree(store, other)
    before = _tree_digest(other)
    argv = [a.format(s=store, o=tmp_path, other=other) for a in argv]
    assert main(argv + ["--quiet"]) == 2
    assert needle in one_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == [] and _tree_digest(other) == before
