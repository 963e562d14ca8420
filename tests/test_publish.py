"""``igavox publish``: a static site of a store (igavox.viewer.publish).

The site's payloads are compared byte for byte with what the viewer's server
answers for the same store and request, and the 8-bit field with the store's own
arrays and the quantization formula of docs/view.md written out here; the
metadata, histograms and default densities with the server's and the offline
resolver's answers.  A publish killed with SIGKILL must leave no site (or the
previous one, whole), and a rerun must work.
"""

from __future__ import annotations

import gzip
import json
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("aiohttp")

from _cli import igavox_command, one_line  # noqa: E402
from _viewer_store import frame_arrays, make_store  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402
from igavox.viewer.publish import publish, read_manifest  # noqa: E402
from igavox.viewer.server import ViewerServer  # noqa: E402
from test_viewer_server import get_json, request  # noqa: E402

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("publish") / "s.zarr")


@pytest.fixture(scope="module")
def server(store):
    srv = ViewerServer(store, warm=False).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def site(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("sites") / "site"
    publish(store, out, bits=(8, 16), levels=3)
    return str(out)


def site_bytes(site, rel):
    with open(os.path.join(site, "data", *rel.split("/")), "rb") as fh:
        raw = fh.read()
    assert raw[:2] == b"\x1f\x8b", rel          # gzip, whatever the host does
    return gzip.decompress(raw)


def manifest(site):
    m = read_manifest(site)
    assert m is not None
    return m


def field_rel(m, k, bits, level, frame):
    return m["files"]["field"].format(k=k, bits=bits, level=level, frame=frame)


# ------------------------------------------------------------------ the data
def test_field_payloads_are_the_servers_bytes(site, server):
    m = manifest(site)
    names = [f["name"] for f in m["meta"]["fields"]]
    assert names == ["temp", "pressure"] and m["bits"] == [8, 16] and m["levels"] == 3
    for i in range(4):
        for k, name in enumerate(names):
            for bits in (8, 16):
                for level in range(3):
                    status, h, body = request(
                        server, f"/api/frame?field={name}&t={i}&bits={bits}&level={level}")
                    assert status == 200
                    got = site_bytes(site, field_rel(m, k, bits, level, i))
                    assert got == body, (name, i, bits, level)
                    desc = json.loads(h["X-Igavox-Meta"])
                    v = m["volumes"][name][str(bits)][str(level)]
                    assert (v["shape"], v["dtype"], v["scale"]) == \
                        (desc["shape"], desc["dtype"], desc["scale"])


def test_labels_and_occupancy_are_the_servers_bytes(site, server):
    m = manifest(site)
    for i in range(4):
        for kind in ("labels", "occupancy"):
            status, h, body = request(server, f"/api/{kind}?t={i}")
            assert status == 200
            assert site_bytes(site, m["files"][kind].format(frame=i)) == body, (kind, i)
            desc = json.loads(h["X-Igavox-Meta"])
            if kind == "labels":
                assert m["labels"][i] == {k: desc[k] for k in ("dtype", "shape", "max_label")}
            else:
                assert m["occupancy_shape"] == desc["shape"]


def test_8_bit_field_holds_the_stores_values_over_the_global_range(site):
    """Independent of the viewer's code: the store's arrays, docs/view.md's codes."""
    m = manifest(site)
    frames = [frame_arrays(i)[1]["temp"].astype(np.float64) for i in range(4)]
    lo = min(np.nanmin(v) for v in frames)
    hi = max(np.nanmax(v) for v in frames)
    f = m["meta"]["fields"][0]
    assert (f["min"], f["max"]) == pytest.approx((lo, hi))
    for i, v in enumerate(frames):
        p = np.frombuffer(site_bytes(site, field_rel(m, 0, 8, 0, i)), np.uint8)
        p = p.reshape(v.shape[0] + 2, v.shape[1] + 2, v.shape[2] + 2, 2)
        assert not p[0].any() and not p[-1].any() and not p[:, 0].any()   # empty border
        inner = p[1:-1, 1:-1, 1:-1]
        inside = np.isfinite(v)
        np.testing.assert_array_equal(inner[..., 1], np.where(inside, 255, 0))
        q = np.floor((v[inside] - lo) / (hi - lo) * 254 + 0.5)      # code - 1
        np.testing.assert_array_equal(inner[..., 0][inside], q)
        assert not inner[..., 0][~inside].any()


def test_metadata_and_histograms_are_the_servers(site, server):
    m = manifest(site)
    _, meta = get_json(server, "/api/meta")
    ours = dict(m["meta"])
    # what a site says differently: its bits, its levels, its frames' numbers
    assert ours.pop("choices")["bits"] == [8, 16]
    assert ours.pop("store_frames") == [0, 1, 2, 3] and ours.pop("field_levels") == 3
    assert ours.pop("bricks") is None and meta.pop("bricks")["size"] == 64  # a small grid
    meta.pop("choices")
    assert ours == meta
    for k, name in enumerate(["temp", "pressure"]):
        with open(os.path.join(site, "data", m["files"]["histograms"])) as fh:
            h = json.load(fh)[name]
        for i in range(4):
            _, want = get_json(server, f"/api/histogram?field={name}&t={i}")
            assert h["frames"][i] == want["counts"]
            assert (h["range"], h["edges"], h["bins"]) == \
                (want["range"], want["edges"], want["bins"])
        _, all_ = get_json(server, f"/api/histogram?field={name}&t=all")
        assert np.sum(h["frames"], axis=0).tolist() == all_["counts"]


def test_densities_and_first_view_are_the_offline_resolvers(site, store):
    from igavox.store import VoxelStore
    from igavox.view import ViewSpec, resolve
    from igavox.view.defaults import first_view
    m = manifest(site)
    vs = VoxelStore.open(store)
    for i in range(4):
        want = resolve(ViewSpec(frame=i), vs).density
        assert m["density"][i] == pytest.approx(want, rel=1e-12)
    assert m["first_view"] == first_view(vs).to_dict()
    from igavox.view.spec import COLORMAP_PRESETS
    from igavox.view.tables import colormap_table
    with open(os.path.join(site, "data", m["files"]["colormaps"])) as fh:
        every = json.load(fh)
    assert set(every) == {n for p in COLORMAP_PRESETS for n in (p, p + "_r")} | {"glasbey"}
    # the manifest: the first view's (its field's and its labels'), nothing more
    assert set(m["colormaps"]) == {m["first_view"].get("colormap", "viridis"), "glasbey"}
    for name, table in [*every.items(), *m["colormaps"].items()]:
        np.testing.assert_allclose(np.reshape(table, (256, 3)), colormap_table(name),
                                   atol=1e-6, err_msg=name)


def test_frame_selection_renumbers_the_frames(store, server, tmp_path):
    out = tmp_path / "sel"
    publish(store, out, frames="1:4:2", levels=1)
    m = manifest(out)
    meta = m["meta"]
    assert (meta["n_frames"], meta["times"], meta["store_frames"]) == (2, [0.25, 0.75], [1, 3])
    assert meta["preview_level"] == 0 and m["levels"] == 1      # the first picture: level 0
    for j, i in enumerate((1, 3)):
        _, _, body = request(server, f"/api/frame?field=temp&t={i}&bits=8")
        assert site_bytes(str(out), field_rel(m, 0, 8, 0, j)) == body
    files = {os.path.relpath(os.path.join(d, f), out) for d, _, fs in os.walk(out) for f in fs}
    assert not [f for f in files if re.match(r"data/field/\d+/8/[12]/", f)]
    assert not os.path.exists(out / "data" / "field" / "0" / "16")


# ------------------------------------------------------------------ the page
def test_page_modules_are_relative_and_all_there(site, server):
    with open(os.path.join(site, "index.html"), encoding="utf-8") as fh:
        html = fh.read()
    assert 'data-igavox-site="data/"' in html and "<title>igavox: s.zarr</title>" in html
    refs = re.findall(r'(?:href|src)="([^"]+\.js)"', html)
    assert len(refs) > 20 and all(r.startswith("static/") for r in refs), refs
    for r in refs:
        assert os.path.isfile(os.path.join(site, r)), r
    # the server's own page names the same relative paths, which resolve under /
    status, _, body = request(server, "/")
    served = re.findall(r'(?:href|src)="([^"]+\.js)"', body.decode())
    assert status == 200 and served == refs
    for r in served:
        status, h, js = request(server, "/" + r)
        assert status == 200 and h["Content-Type"].startswith("text/javascript"), r
        with open(os.path.join(site, r), "rb") as fh:
            assert fh.read() == js, r


# ------------------------------------------------------------------ output and errors
def _tree(path):
    out = {}
    for d, _, fs in os.walk(path):
        for f in fs:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, path)] = fh.read()
    return out


def test_republish_replaces_a_site_and_refuses_other_folders(store, tmp_path):
    out = tmp_path / "site"
    publish(store, out, levels=1)
    first = manifest(out)["id"]
    publish(store, out, levels=2)                 # a site: replaced
    assert manifest(out)["levels"] == 2
    assert len(first) == 16 and manifest(out)["id"] != first    # the page's cache key
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(IgavoxError, match="not a published igavox site"):
        publish(store, other)
    assert os.listdir(other) == ["notes.txt"]
    publish(store, other, overwrite=True, levels=1)
    assert manifest(other) is not None and not (other / "notes.txt").exists()
    assert sorted(os.listdir(tmp_path)) == ["mine", "site"]      # no temporaries left


def test_refuses_an_incomplete_store_and_bad_options(tmp_path, store):
    part = make_store(tmp_path / "part.zarr", frames=[0, 1], finalize=False)
    with pytest.raises(IgavoxError, match="incomplete"):
        publish(part, tmp_path / "a")
    with pytest.raises(IgavoxError, match="levels"):
        publish(store, tmp_path / "a", levels=4)
    with pytest.raises(IgavoxError, match="bits"):
        publish(store, tmp_path / "a", bits=(12,))
    with pytest.raises(IgavoxError, match="inside the store"):
        publish(store, os.path.join(store, "site"))
    assert not (tmp_path / "a").exists()


_KILLER = """
import os, signal, sys
from igavox.viewer.publish import publish
def progress(done, total):
    if done == 2:
        os.kill(os.getpid(), signal.SIGKILL)
publish(sys.argv[1], sys.argv[2], levels=int(sys.argv[3]), progress=progress)
"""


def _killed(store, out, levels):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", _KILLER, store, str(out), str(levels)],
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == -signal.SIGKILL, p.stderr


def _site_tree(site) -> dict:
    """Every file's bytes, the manifest's random ``id`` left out."""
    out = {}
    for d, _, names in os.walk(site):
        for n in names:
            path = os.path.join(d, n)
            rel = os.path.relpath(path, site)
            with open(path, "rb") as fh:
                out[rel] = fh.read()
    m = json.loads(out.pop("data/manifest.json"))
    m.pop("id")
    out["manifest"] = m
    return out


@pytest.fixture(scope="module")
def uninterrupted(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "site"
    publish(store, out, levels=1)
    return _site_tree(out)


def test_killed_mid_publish_leaves_no_site_and_the_rerun_resumes(store, tmp_path,
                                                                uninterrupted):
    """SIGKILL once two frames are on the disk: no site, the frames kept in the hidden
    ``.site.publishing``; the same publish then writes only the other two and gives
    the bytes of an uninterrupted one."""
    out = tmp_path / "site"
    _killed(store, out, 1)
    assert not out.exists()
    left = sorted(os.listdir(tmp_path))
    assert ".site.publishing" in left, left
    kept = sorted(os.listdir(tmp_path / ".site.publishing" / "progress"))
    assert kept[:2] == ["0.json", "1.json"], kept
    r = publish(store, out, levels=1)
    assert r["resumed"] >= 2 and r["frames"] == 4
    assert os.listdir(tmp_path) == ["site"]                 # nothing else left
    assert _site_tree(out) == uninterrupted


def test_a_publish_of_other_options_starts_over(store, tmp_path, uninterrupted):
    """What a stopped run left is resumed only by the same publish: other levels (or
    frames, bits, bricks, a rewritten store frame) remove it and start afresh."""
    out = tmp_path / "site"
    _killed(store, out, 2)
    assert (tmp_path / ".site.publishing").is_dir()
    r = publish(store, out, levels=1)
    assert r["resumed"] == 0
    assert _site_tree(out) == uninterrupted and os.listdir(tmp_path) == ["site"]


def test_a_second_publisher_of_the_same_site_is_refused(store, tmp_path):
    """While one publish writes SITE, another of the same SITE fails at once (the
    first one's pid named) and leaves the first one's work alone."""
    import threading
    out = tmp_path / "site"
    started, release, errors = threading.Event(), threading.Event(), []

    def slow(done, total):
        started.set()
        release.wait(60)
    def first():
        try:
            publish(store, out, levels=1, progress=slow)
        except Exception as exc:      # noqa: BLE001 - reported by the assert below
            errors.append(exc)
    t = threading.Thread(target=first)
    t.start()
    try:
        assert started.wait(120)
        with pytest.raises(IgavoxError, match="another igavox process"):
            publish(store, out, levels=1)
    finally:
        release.set()
        t.join(120)
    assert not errors and manifest(out)["meta"]["n_frames"] == 4


def test_killed_while_replacing_a_site_leaves_the_old_one(store, tmp_path):
    out = tmp_path / "site"
    publish(store, out, levels=1)
    before = _tree(out)
    _killed(store, out, 2)
    assert _tree(out) == before


def test_a_write_error_on_a_writer_thread_fails_the_publish_and_keeps_what_it_finished(
        store, tmp_path, monkeypatch, uninterrupted):
    """The payloads are compressed and written on threads: a full disk there (the
    tenth array) fails the publish with the site named and the frames kept; nothing
    is written into the folder after the call returns; the same publish, with room
    again, completes with an uninterrupted one's bytes."""
    import errno
    import threading
    from igavox.output.atomic import OutputError
    from igavox.viewer import sitefiles
    real, calls = sitefiles.SiteWriter._put, []

    def put(self, path, data):
        if threading.current_thread() is not threading.main_thread():
            calls.append(path)
            if len(calls) == 10:
                raise OSError(errno.ENOSPC, "No space left on device", path)
        real(self, path, data)
    monkeypatch.setattr(sitefiles.SiteWriter, "_put", put)
    out = tmp_path / "site"
    with pytest.raises(OutputError, match="No space left on device") as err:
        publish(store, out, levels=1)
    assert str(out) in str(err.value) and "run the same command again" in str(err.value)
    assert os.listdir(tmp_path) == [".site.publishing"]
    assert not any(t.name.startswith("igavox-site") for t in threading.enumerate())
    monkeypatch.setattr(sitefiles.SiteWriter, "_put", real)
    publish(store, out, levels=1)
    assert _site_tree(out) == uninterrupted and os.listdir(tmp_path) == ["site"]


def test_ctrl_c_while_threads_write_keeps_the_finished_frames(store, tmp_path,
                                                             uninterrupted):
    """Ctrl-C once two frames are on the disk, the next frame's files still being
    written on the threads: no site; the threads are done when the call returns; the
    same publish then resumes after the two frames."""
    import threading
    out = tmp_path / "site"

    def stop(done, total):
        if done == 2:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        publish(store, out, levels=1, progress=stop)
    assert os.listdir(tmp_path) == [".site.publishing"]
    assert not any(t.name.startswith("igavox-site") for t in threading.enumerate())
    r = publish(store, out, levels=1)
    assert r["resumed"] == 2
    assert _site_tree(out) == uninterrupted


def test_cli_errors_are_one_line(store, tmp_path):
    def run(*args):
        p = subprocess.run(igavox_command("publish", *args), capture_output=True, text=True,
                           timeout=300, env=dict(os.environ, PYTHONPATH=SRC))
        assert p.returncode != 0
        return one_line(p.stderr)
    assert "no such store" in run(str(tmp_path / "none.zarr"), "-o", str(tmp_path / "s"))
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "x.txt").write_text("x")
    assert "not a Zarr" in run(str(tmp_path / "plain"), "-o", str(tmp_path / "s"))
    msg = run(store, "-o", str(tmp_path / "plain"))
    assert "not a published igavox site" in msg and "--overwrite" in msg
    assert "--frames" in run(store, "-o", str(tmp_path / "s"), "--frames", "7:")
    assert "--bits" in run(store, "-o", str(tmp_path / "s"), "--bits", "x")
    assert not (tmp_path / "s").exists()


def test_cli_publishes(store, tmp_path):
    p = subprocess.run(igavox_command("publish", store, "-o", str(tmp_path / "s"),
                                      "--bits", "16", "--levels", "2"),
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=SRC))
    assert p.returncode == 0, p.stderr
    assert "4 frames" in p.stdout
    m = manifest(tmp_path / "s")
    assert m["bits"] == [16] and m["meta"]["choices"]["bits"] == [16] and m["levels"] == 2
