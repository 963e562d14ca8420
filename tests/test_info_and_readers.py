"""Inputs that once went wrong quietly: info, convert, demo and the readers.

Each test checks against an independent truth (a dense naive det J sampling,
the file system, the model's own arrays).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import igavox
from igavox.builder import bezier_knots
from igavox.cli import main
from igavox.info import format_summary, summarize
from igavox.spline.extraction import BezierMesh
from igavox.spline.folds import jacobian_sign_ranges

from _naive import bezier_eval

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")


# ------------------------------------------------------------------ helpers
def _cube_grid(p=3):
    return np.stack(np.meshgrid(*[np.linspace(0, 1, p + 1)] * 3, indexing="ij"), -1)


def _pulled_through():
    """Tricubic unit cube whose interior control point (1, 1, 1) is pulled 2 units in -x,
    through its neighbour (0, 1, 1): det J < 0 in a pocket near the u = 0 face that
    neither the 8 corners nor the centre sample (info's default before the fix) sees."""
    g = _cube_grid()
    g[1, 1, 1, 0] -= 2.0
    return g


def _dense_det(grid, n=41):
    """det J of one polynomial Bézier net on an n^3 lattice, by the naive triple sum."""
    net = np.concatenate([grid, np.ones(grid.shape[:3] + (1,))], -1)
    t = np.linspace(0, 1, n)
    xi = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    return np.linalg.det(bezier_eval(net, xi)[1])


def _model(frames, **kw):
    k = bezier_knots(3)
    return igavox.from_arrays(patches=[{"degrees": (3, 3, 3), "knots": (k, k, k)}],
                              control_points=[np.stack(frames)], **kw)


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------ item 1
def test_fold_between_samples_is_found_and_info_agrees_with_voxelize(capsys):
    clean, folded = _cube_grid(), _pulled_through()
    det = _dense_det(folded)
    assert det.min() < -0.1 * det.max() and (det < 0).sum() > 100   # the truth: a fold
    assert _dense_det(clean).min() > 0
    model = _model([clean, folded, clean])
    s = summarize(model)
    assert s.folded_patches == [0] and s.folded_frames == {1: [0]}
    assert s.certified_frames == [0, 1, 2] and s.fully_certified
    # the very check voxelize runs, frame by frame
    mesh = BezierMesh(model)
    for t in range(3):
        check = jacobian_sign_ranges(mesh, mesh.extract(model.check_frame(t)), n_patches=1)
        assert check.folded == s.folded_frames.get(t, [])
    # and end to end: what voxelize prints as FOLDED
    for t in (0, 1):
        vf = igavox.voxelize(model, t, resolution=12)
        assert list(vf.stats["folded_patches"]) == s.folded_frames.get(t, [])
    # the plain samples info took before the fix do miss it: that is the point
    assert summarize(model, certify="first").folded_frames == {}
    text = format_summary(s)
    assert "FOLDED" in text and "certified on all 3 frames" in text
    # a folded patch's volume is int |det J| (not the signed flux)
    assert s.volumes[1] > s.volumes[0] > 0


def test_uncertified_frames_are_said_plainly(capsys):
    model = _model([_cube_grid(), _pulled_through()])
    s = summarize(model, certify="first")
    assert s.certified_frames == [0] and not s.fully_certified
    text = format_summary(s)
    assert "not certified" in text and "--certify all" in text
    d = s.to_dict()
    assert d["certified_frames"] == [0]
    code, out, _ = _run(["info", "--json", "--certify", "all", "demo:cube"], capsys)
    d = json.loads(out)
    assert code == 0 and d["certified_frames"] == list(range(d["n_frames"]))


def test_certified_frame_choice():
    from igavox.info import CERTIFY_BUDGET, certified_frames
    assert certified_frames(10, 20) == list(range(20))
    many = certified_frames(CERTIFY_BUDGET // 4, 100)
    assert many[0] == 0 and many[-1] == 99 and len(many) == 4
    assert certified_frames(CERTIFY_BUDGET * 3, 161) == [0]
    assert certified_frames(CERTIFY_BUDGET * 3, 161, "all") == list(range(161))
    with pytest.raises(igavox.IgavoxError):
        certified_frames(1, 1, "sometimes")


def test_field_ranges_are_the_ranges_over_all_frames():
    from igavox.demos import build
    m = build("cube")
    s = summarize(m)
    for f in s.fields:
        fld = m.fields[f.name]
        v = np.stack([fld.frame(t).reshape(-1, fld.n_components) for t in range(m.n_frames)])
        assert np.array_equal(f.minimum, v.min(axis=(0, 1)))
        assert np.array_equal(f.maximum, v.max(axis=(0, 1)))
        if "magnitude" in f.derived:
            mag = np.linalg.norm(v, axis=2)
            assert np.allclose(f.derived["magnitude"], [mag.min(), mag.max()], rtol=1e-15)


# ------------------------------------------------------------------ item 2
def _collapsed_and_clean():
    """Patch 0 has a collapsed edge (singular corners), patch 1 is a clean cube."""
    a = _cube_grid()
    a[:, 0, 0] = a[0, 0, 0]     # the edge v = w = 0 collapses to a point
    b = _cube_grid()
    b[..., 0] += 2.0
    return a, b


def test_degenerate_ids_in_both_numberings_are_the_same_elements():
    k = bezier_knots(3)
    a, b = _collapsed_and_clean()
    # a reader's own list (e.g. repeated nodes) names another element than the
    # one with the singular corner: info must not print that list as "the same"
    meta = {"element_ids": [17, 40], "degenerate_elements": [40]}
    model = igavox.from_arrays(patches=[{"degrees": (3, 3, 3), "knots": (k, k, k)}] * 2,
                               control_points=[a, b], metadata=meta)
    # truth: det J at the 8 corners of each patch, naive
    corners = np.array([[i, j, kk] for i in (0, 1) for j in (0, 1) for kk in (0, 1)], float)
    singular = []
    for p, g in enumerate((a, b)):
        net = np.concatenate([g, np.ones((4, 4, 4, 1))], -1)
        d = np.linalg.det(bezier_eval(net, corners)[1])
        if np.abs(d).min() < 1e-12:
            singular.append(p)
    assert singular == [0]
    s = summarize(model)
    assert s.degenerate_elements == [0]
    assert s.degenerate_source_ids == [17]
    text = format_summary(s)
    line = next(ln for ln in text.splitlines() if "source file" in ln)
    assert re.findall(r"\d+", line.split(":", 1)[1]) == ["17"]


def test_degenerate_ids_of_the_cap_model_map_element_by_element(shared_data):
    pytest.importorskip("cmlibs.zinc")
    from igavox.demos import cap
    m = cap.build(shared_data / "cap_sunnybrook_SCD0000101")
    s = summarize(m, certify="first")
    ids = m.metadata["element_ids"]
    mesh = BezierMesh(m)
    patch_of = np.empty(m.n_elements, int)
    for blk in mesh.blocks:
        patch_of[blk.elements] = blk.patch
    assert s.degenerate_source_ids == sorted({ids[patch_of[e]] for e in s.degenerate_elements})
    assert len(s.degenerate_source_ids) == len(s.degenerate_elements) == 4


# ------------------------------------------------------------------ item 6
def test_unknown_reader_option_is_one_line_naming_the_accepted_ones(shared_data, capsys):
    import inspect
    from igavox.io import gismo
    xml = str(shared_data / "gismo/hist2014/horseshoe.xml")
    code, out, err = _run(["info", xml, "--option", "bogus=1"], capsys)
    accepted = [p for p in inspect.signature(gismo.read).parameters if p != "path"]
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "'bogus'" in err and all(a in err for a in accepted), err
    code, out, err = _run(["info", xml, "--option", 'times="abc"'], capsys)
    assert code == 2 and err.count("\n") == 1 and "times" in err
    code, out, err = _run(["convert", xml, "-o", "never.igv", "--option", "nope=2"], capsys)
    assert code == 2 and "'nope'" in err and not os.path.exists("never.igv")
    code, out, err = _run(["info", "demo:cube", "--option", "a=1"], capsys)
    assert code == 2 and "--option" in err
    # a good option still works
    assert main(["info", xml, "--option", "validate=false"]) == 0


# ------------------------------------------------------------------ item 4
_INJECT = r"""
import errno, sys
from igavox.io import _h5guard

class Full:   # the file system fills after 256 kB
    def __init__(self, raw):
        self.raw, self.n = raw, 0
    def write(self, b):
        self.n += len(b)
        if self.n > 262144:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.raw.write(b)
    def __getattr__(self, k):
        return getattr(self.raw, k)

init = _h5guard.GuardedFile.__init__
def patched(self, path):
    init(self, path)
    self.raw = Full(self.raw)
_h5guard.GuardedFile.__init__ = patched
from igavox.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture
def full_dir(tmp_path):
    """(folder, how): a 256 kB tmpfs when this process may mount one, else a plain
    folder where the subprocess injects ENOSPC into the writer's file object."""
    d = tmp_path / "full"
    d.mkdir()
    mounted = False
    if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount"):
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(d)],
                           capture_output=True)
        mounted = r.returncode == 0
    try:
        yield d, ("tmpfs" if mounted else "inject")
    finally:
        if mounted:
            subprocess.run(["umount", str(d)], capture_output=True)


def _cli(args, how, cwd):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    code = ["-m", "igavox"] if how == "tmpfs" else ["-c", _INJECT]
    return subprocess.run([sys.executable, *code, *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


@pytest.mark.parametrize("command", ["convert", "demo"])
def test_full_disk_is_one_line_exit_2_and_no_temp_file(command, full_dir, tmp_path):
    folder, how = full_dir
    target = str(folder / "h.igv")
    if command == "convert":
        src = tmp_path / "heart.igv"
        from igavox.demos import build
        igavox.save(build("heart"), src)
        args = ["convert", str(src), "-o", target]
    else:
        args = ["demo", "heart", "-o", target, "--compression", "none"]
    r = _cli(args, how, tmp_path)
    assert r.returncode == 2, (how, r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "No space left" in lines[0] and target in lines[0], r.stderr
    assert os.listdir(folder) == []            # neither the target nor the temp file


# ------------------------------------------------------------------ item 5
def test_convert_never_writes_over_an_input_or_a_foreign_file(shared_data, tmp_path,
                                                            capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    xml = tmp_path / "self.xml"
    shutil.copy(shared_data / "gismo/hist2014/horseshoe.xml", xml)
    before = xml.read_bytes()
    code, _, err = _run(["convert", str(xml), "-o", str(xml)], capsys)
    assert code == 2 and "input" in err and xml.read_bytes() == before
    code, _, err = _run(["convert", str(xml), "-o", "self.xml", "--overwrite"], capsys)
    assert code == 2 and xml.read_bytes() == before
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    for extra in ([], ["--overwrite"]):
        code, _, err = _run(["convert", str(xml), "-o", str(notes), *extra], capsys)
        assert code == 2 and "not an igavox model" in err
        assert notes.read_text() == "my notes\n"
    out = tmp_path / "h.igv"
    assert _run(["convert", str(xml), "-o", str(out)], capsys)[0] == 0
    first = out.stat().st_mtime_ns
    code, _, err = _run(["convert", str(xml), "-o", str(out)], capsys)
    assert code == 2 and "--overwrite" in err and out.stat().st_mtime_ns == first
    assert _run(["convert", str(xml), "-o", str(out), "--overwrite"], capsys)[0] == 0
    # the .igv itself is an input when converting it again
    code, _, err = _run(["convert", str(out), "-o", "./h.igv", "--overwrite"], capsys)
    assert code == 2 and "input" in err
    assert igavox.load(out).n_patches == 1
    # a CMISS element file found by the reader (not named on the command line)
    lv = tmp_path / "lv"
    shutil.copytree(shared_data / "opencmiss_examples/LV242", lv)
    pytest.importorskip("cmlibs.zinc")
    elem = lv / "LV242.exelem"
    before = elem.read_bytes()
    code, _, err = _run(["convert", str(lv / "LV242.exnode"), "-o", str(elem),
                         "--overwrite"], capsys)
    assert code == 2 and elem.read_bytes() == before


# ------------------------------------------------------------------ item 8
def _cap_copy(shared_data, tmp_path):
    d = tmp_path / "cap"
    shutil.copytree(shared_data / "cap_sunnybrook_SCD0000101", d)
    return d


def _drop_node(path, node):
    text = path.read_text()
    blocks = re.split(r"(?m)^(?=\s*Node:)", text)
    kept = [b for b in blocks if not re.match(rf"\s*Node:\s+{node}\s*$", b.splitlines()[0])]
    assert len(kept) == len(blocks) - 1
    path.write_text("".join(kept))


def test_cmiss_series_with_a_node_missing_from_one_frame_is_an_error(shared_data,
                                                                     tmp_path, capsys):
    pytest.importorskip("cmlibs.zinc")
    d = _cap_copy(shared_data, tmp_path)
    nodes = sorted(d.glob("SCD0000101_*.model.exnode"),
                   key=lambda p: int(p.name.split("_")[1].split(".")[0]))
    args = ["info", "--series", *map(str, nodes), str(d / "GlobalHermiteParam.exelem")]
    assert _run(args, capsys)[0] == 0                       # intact: reads
    broken = d / "SCD0000101_5.model.exnode"               # phase 5 = third frame
    _drop_node(broken, 40)
    code, out, err = _run(args, capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert str(broken) in err and "node 40" in err and "frame 2" in err


# ------------------------------------------------------------------ item 14
def test_demo_help_lists_one_line_per_demo_and_only_real_demos(capsys):
    from igavox.demos import DEMOS
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    out = capsys.readouterr().out
    for name in DEMOS:
        assert re.search(rf"(?m)^  {name}\s+\S", out), name
    with pytest.raises(SystemExit):
        main(["--help"])
    top = capsys.readouterr().out
    named = re.search(r"demo\s+build a built-in demo model \(([^)]*)\)", " ".join(top.split()))
    assert named and {n.strip() for n in named.group(1).split(",")} <= set(DEMOS)


def test_info_of_an_exnode_with_its_exelem_reports_once(shared_data, capsys):
    pytest.importorskip("cmlibs.zinc")
    d = shared_data / "opencmiss_examples/LV242"
    code, out, _ = _run(["info", str(d / "LV242.exnode"), str(d / "LV242.exelem")], capsys)
    assert code == 0 and out.count("model ") == 1


def test_info_json_times_hold_every_frame(capsys):
    from igavox.demos import build
    m = build("heart")
    code, out, _ = _run(["info", "--json", "demo:heart"], capsys)
    d = json.loads(out)
    assert code == 0 and np.array_equal(d["times"], m.times) and len(d["times"]) == 200


def test_demo_output_is_compressed_by_default(tmp_path, capsys):
    import h5py
    out = tmp_path / "t.igv"
    assert _run(["demo", "twisted_bar", "-o", str(out)], capsys)[0] == 0
    with h5py.File(out, "r") as f:
        assert f["control_points"].compression is not None
    assert _run(["demo", "twisted_bar", "-o", str(out)], capsys)[0] == 2   # exists
    assert _run(["demo", "twisted_bar", "-o", str(out), "--overwrite",
                 "--compression", "none"], capsys)[0] == 0
    with h5py.File(out, "r") as f:
        assert f["control_points"].compression is None


def test_gitignore_covers_the_quick_start_outputs():
    root = os.path.dirname(SRC)
    if not os.path.isdir(os.path.join(root, ".git")) or not shutil.which("git"):
        pytest.skip("not a git checkout")
    names = ["heart.zarr/zarr.json", "other.zarr/x", ".numba_cache/a.nbi", "aorta.igv"]
    r = subprocess.run(["git", "check-ignore", "--no-index", *names], cwd=root,
                       capture_output=True, text=True)
    assert sorted(r.stdout.split()) == sorted(names)
