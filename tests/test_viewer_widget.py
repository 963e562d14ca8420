"""The Jupyter widget (igavox.view(store)) without a notebook server: ESM, traits, messages."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

pytest.importorskip("anywidget")

from _viewer_store import first_view_truth, frame_arrays, make_store  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402
from igavox.view import ViewSpec  # noqa: E402
from igavox.viewer import widget as wmod  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_store(tmp_path_factory.mktemp("widget") / "s.zarr")


@pytest.fixture()
def w(store):
    return wmod.view(store, width=320, height=240)


def test_esm_is_the_viewers_own_code_in_one_module(w):
    esm = w._esm
    assert esm.count("export default") == 1
    assert not re.search(r"^\s*import\s", esm, re.M), "no imports left: one module"
    assert not re.search(r"^\s*export\s+(?!default)", esm, re.M)
    root = wmod.resources.files("igavox.viewer") / "static"
    shader = (root / "shader.js").read_text()
    frag = shader[shader.index("const FRAG"):shader.index("}`;", shader.index("const FRAG"))]
    assert frag in esm, "the same ray-casting shader as the page"
    for name in ("startViewer", "httpApi", "widgetApi", "createRaycaster", "createVolumeCache",
                 "createTransferFunction", "createPicture", "createPlayback", "buildPanel",
                 "createBinding", "bindPointer", "orbit"):
        assert name in esm, name
    assert "http://" not in esm and "https://" not in esm


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_esm_parses_as_a_module(w, tmp_path):
    p = tmp_path / "w.mjs"
    p.write_text(w._esm)
    r = subprocess.run(["node", "--check", str(p)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_traits_and_the_live_spec(w, store):
    from igavox.store import VoxelStore
    from igavox.view import resolve
    assert w.options == {"width": 320, "height": 240, "bits": 8, "budgetMB": 1024}
    assert w.store_name == "s.zarr"
    assert isinstance(w.spec, ViewSpec)
    frame, rng = first_view_truth()
    assert w.spec == resolve(ViewSpec(frame=frame, range=rng), VoxelStore.open(store),
                             size=(320, 240))
    # the browser syncs the trait; .spec follows it
    d = dict(w.spec_json, colormap="turbo")
    w.spec_json = d
    assert w.spec.colormap == "turbo"
    # setting .spec validates and resolves, and the trait follows
    w.spec = {"mode": "labels", "labels": {"hidden": [1]}}
    assert w.spec_json["mode"] == "labels" and w.spec_json["labels"]["hidden"] == [1]
    assert w.spec_json["camera"]["position"] is not None
    with pytest.raises(IgavoxError, match="colormap"):
        w.spec = {"colormap": "nope"}


def test_messages_answer_like_the_server(w):
    reply, bufs = w.handle({"kind": "igavox-request", "id": 7, "method": "GET",
                            "path": "/api/labels", "params": {"t": 2}})
    assert reply["ok"] and reply["id"] == 7 and len(bufs) == 1
    lab = np.frombuffer(bufs[0], np.uint8).reshape(reply["meta"]["shape"])
    np.testing.assert_array_equal(lab, frame_arrays(2)[0])
    reply, bufs = w.handle({"id": 8, "method": "GET", "path": "/api/frame",
                            "params": {"field": "temp", "t": 1, "bits": 16}})
    assert reply["ok"] and reply["meta"]["shape"] == [18, 22, 26, 2]
    assert len(bufs[0]) == 18 * 22 * 26 * 2 * 2
    reply, _ = w.handle({"id": 9, "method": "GET", "path": "/api/meta"})
    assert reply["json"]["n_frames"] == 4
    reply, _ = w.handle({"id": 10, "method": "POST", "path": "/api/tf",
                         "body": {"colormap": "gray"}})
    table = np.reshape(reply["json"]["table"], (256, 4))
    np.testing.assert_allclose(table[:, 0], table[:, 1])       # gray: r == g
    reply, _ = w.handle({"id": 11, "method": "PUT", "path": "/api/view",
                         "body": {"colormap": "magma"}})
    assert reply["ok"] and w.spec.colormap == "magma"


@pytest.mark.parametrize("content, words", [
    ({"method": "GET", "path": "/api/frame", "params": {"field": "nope", "t": 0}}, "no field"),
    ({"method": "GET", "path": "/api/frame", "params": {"field": "temp", "t": 9}},
     "out of range"),
    ({"method": "GET", "path": "/api/labels", "params": {"t": "-1"}}, "integer"),
    ({"method": "GET", "path": "/api/frame", "params": {"field": "temp", "t": 0, "bits": 3}},
     "bits"),
    ({"method": "GET", "path": "/etc/passwd"}, "unknown request"),
    ({"method": "PUT", "path": "/api/view", "body": {"nope": 1}}, "nope"),
    ({"method": "GET", "path": "/api/meta", "params": [1]}, "params"),
])
def test_bad_messages_get_one_line_errors(w, content, words):
    reply, bufs = w.handle({"kind": "igavox-request", "id": 1, **content})
    assert reply == {"kind": "igavox-reply", "id": 1, "ok": False, "error": reply["error"]}
    assert words in reply["error"] and "\n" not in reply["error"] and not bufs


def test_widget_replies_through_send(w, monkeypatch):
    sent = []
    monkeypatch.setattr(w, "send", lambda content, buffers=None: sent.append((content, buffers)))
    w._on_msg(w, {"kind": "igavox-request", "id": 5, "method": "GET", "path": "/api/meta"}, [])
    w._on_msg(w, {"kind": "something-else"}, [])
    assert len(sent) == 1 and sent[0][0]["id"] == 5 and sent[0][0]["ok"]


def test_bad_options_and_missing_store(store, tmp_path):
    with pytest.raises(IgavoxError, match="bits"):
        wmod.view(store, bits=12)
    with pytest.raises(IgavoxError, match="no such voxel store"):
        wmod.view(tmp_path / "missing.zarr")


def test_igavox_view_is_the_widget(store):
    import igavox
    try:
        w = igavox.view(store)
    except IgavoxError as exc:       # igavox.view's package must point at igavox.viewer.widget
        pytest.fail(f"igavox.view(store) failed: {exc}")
    assert type(w).__name__ == "ViewerWidget" and isinstance(w.spec, ViewSpec)
