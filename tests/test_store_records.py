"""Where the store keeps its frame records (layout 3), what OME readers see by default
(display window, label colours), the lock out of Zarr's sight, and older layouts."""

from __future__ import annotations

import json
import os
import shutil
import warnings

import numpy as np
import pytest
import zarr

from igavox.grid import VoxelGrid
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.store.layout import label_color
from igavox.store.verify import check_store

from _stores import to_layout_2
from test_store import assert_frame, make_frame, make_spec, write


def _root(path) -> dict:
    with open(os.path.join(path, "zarr.json")) as fh:
        return json.load(fh)


def _window(path) -> dict:
    (ch,) = _root(path)["attributes"]["ome"]["omero"]["channels"]
    return ch


def _problems(path) -> list[str]:
    return [p.line() for p in check_store(path).problems]


def test_root_stays_small_for_200_frames(tmp_path):
    path = str(tmp_path / "long.zarr")
    grid = VoxelGrid(origin=(0.0, 0.0, 0.0), spacing=1.0, shape=(3, 3, 2))
    T = 200
    spec = StoreSpec(grid=grid, frame_indices=tuple(range(T)),
                     times=tuple(0.01 * i for i in range(T)),
                     fields=(FieldSpec(name="p", units="kPa", source_field="p"),),
                     labels_dtype="uint16", parameters={"resolution": 3},
                     input_checksum="sha256:0", length_unit="mm", time_unit="s")
    labels = np.ones((2, 3, 3), np.uint16)
    with VoxelStore.create_or_resume(path, spec) as s:
        for i in range(T):
            s.write_frame(i, labels, {"p": np.full((2, 3, 3), float(i))},
                          timings={"intersection": 0.1}, stats={"inside_voxels": 18})
        s.finalize()
    size = os.path.getsize(os.path.join(path, "zarr.json"))
    records = os.path.getsize(os.path.join(path, "igavox", "zarr.json"))
    assert size < 16 * 1024, size
    assert records > 200 * 300                   # the records are there, in their node
    s = VoxelStore.open(path)
    assert s.done_frames().all() and s.field_stats["p"]["max"] == T - 1
    assert s.read_frame(123)["fields"]["p"][0, 0, 0] == 123
    assert _problems(path) == []


def test_no_zarr_warning_on_open_and_listing(tmp_path):
    path = str(tmp_path / "w.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())     # holding the writer lock
    write(s, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                        # any warning fails
        root = zarr.open_group(path, mode="r")
        names = sorted(n for n, _ in root.members(max_depth=None))
        root.tree()
        VoxelStore.open(path).read_frame(0)
    assert "igavox" in names and "fields/pressure" in names
    # the lock and its owner record are in the records node's directory
    assert sorted(os.listdir(os.path.join(path, "igavox"))) == ["lock", "lock.owner",
                                                                "zarr.json"]
    assert not [n for n in os.listdir(path) if n.startswith("igavox.lock")]
    s.close()


def test_display_window_follows_the_committed_frames(tmp_path):
    path = str(tmp_path / "d.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    assert "omero" not in _root(path)["attributes"]["ome"]   # nothing to show yet
    stored = []
    for i in (0, 2, 1):
        write(s, i)
        stored.append(make_frame(i)[1]["pressure"].astype(np.float32))
        ch = _window(path)
        lo, hi = float(np.nanmin(stored)), float(np.nanmax(stored))
        assert ch["window"] == {"min": lo, "max": hi, "start": lo, "end": hi}
        assert ch["active"] is True and ch["label"] == "pressure"
        assert _problems(path) == []
    # the label image lists a colour per label of the done frames and is active
    label = zarr.open_group(os.path.join(path, "labels", "patches"), mode="r").attrs["ome"]
    top = max(int(make_frame(i)[0].max()) for i in (0, 1, 2))
    assert [c["label-value"] for c in label["image-label"]["colors"]] == list(range(1, top + 1))
    assert label["image-label"]["colors"][0]["rgba"] == label_color(1)
    assert label["omero"]["channels"][0]["active"] is True
    s.close()


def test_ome_metadata_validates_with_window_and_colours(tmp_path):
    models = pytest.importorskip("ome_zarr_models.v05")
    path = str(tmp_path / "v.zarr")
    with VoxelStore.create_or_resume(path, make_spec()) as s:
        for i in range(4):
            write(s, i)
    from ome_zarr_models.common.omero import Omero
    models.Image.from_zarr(zarr.open_group(path, mode="r"))
    omero = Omero.model_validate(_root(path)["attributes"]["ome"]["omero"])
    assert omero.channels[0].window.end == pytest.approx(
        VoxelStore.open(path).field_stats["pressure"]["max"])
    models.ImageLabel.from_zarr(zarr.open_group(os.path.join(path, "labels", "patches"),
                                                mode="r"))


def test_a_writer_stopped_between_its_two_writes_is_caught_up(tmp_path):
    """The records committed, the root not yet rewritten (a kill in between)."""
    path = str(tmp_path / "k.zarr")
    s = VoxelStore.create_or_resume(path, make_spec())
    write(s, 0)
    before = {f: open(os.path.join(path, *f), "rb").read()
              for f in (("zarr.json",), ("labels", "patches", "zarr.json"))}
    write(s, 1)
    s.close()
    for f, data in before.items():
        with open(os.path.join(path, *f), "wb") as fh:
            fh.write(data)
    assert VoxelStore.open(path).pending() == [2, 3]          # the records are the truth
    lines = _problems(path)
    assert any("metadata 'igavox.records.frames_done': is 1 where the frame records give 2"
               in ln for ln in lines), lines
    assert any("metadata 'ome'" in ln for ln in lines), lines
    VoxelStore.open(path, mode="r+").close()                  # the next writer catches up
    assert _problems(path) == []


def test_repair_rewrites_stale_display_metadata(tmp_path):
    path = str(tmp_path / "r.zarr")
    with VoxelStore.create_or_resume(path, make_spec()) as s:
        write(s, 0)
    doc = _root(path)
    doc["attributes"]["ome"]["omero"]["channels"][0]["window"]["end"] = 1e9
    with open(os.path.join(path, "zarr.json"), "w") as fh:
        json.dump(doc, fh)
    assert any("metadata 'ome'" in ln for ln in _problems(path))
    rep = check_store(path, repair=True)
    assert "ome" in rep.repaired["metadata"]
    assert _problems(path) == []


def test_layout_2_store_opens_resumes_and_checks(tmp_path):
    """A store as igavox wrote them before the records had their own node."""
    path = str(tmp_path / "old.zarr")
    with VoxelStore.create_or_resume(path, make_spec()) as s:
        write(s, 0)
        write(s, 1)
    to_layout_2(path)
    root = _root(path)["attributes"]["igavox"]
    assert root["layout_version"] == 2 and len(root["frames"]) == 4
    assert not os.path.exists(os.path.join(path, "igavox"))
    s = VoxelStore.open(path)
    assert s.layout_version == 2 and s.pending() == [2, 3]
    assert_frame(s, 0)
    assert_frame(s, 1)
    assert _problems(path) == []
    with VoxelStore.create_or_resume(path, make_spec()) as s:     # resumes, in layout 2
        assert os.path.isfile(os.path.join(path, "igavox.lock"))
        write(s, 2)
        write(s, 3)
        s.finalize()
    root = _root(path)["attributes"]
    assert root["igavox"]["complete"] is True and None not in root["igavox"]["frames"]
    assert "omero" not in root["ome"] and not os.path.exists(os.path.join(path, "igavox"))
    for i in range(4):
        assert_frame(VoxelStore.open(path), i)
    assert _problems(path) == []
    # and a copy with a damaged record is named and repaired as before
    bad = str(tmp_path / "bad.zarr")
    shutil.copytree(path, bad)
    doc = _root(bad)
    del doc["attributes"]["igavox"]["frames"][2]["stats"]
    with open(os.path.join(bad, "zarr.json"), "w") as fh:
        json.dump(doc, fh)
    assert any("igavox.frames[2].stats" in ln for ln in _problems(bad))
    check_store(bad, repair=True)
    assert VoxelStore.open(bad).pending() == [2]


def test_lost_records_are_named(tmp_path):
    path = str(tmp_path / "l.zarr")
    with VoxelStore.create_or_resume(path, make_spec()) as s:
        write(s, 0)
    os.remove(os.path.join(path, "igavox", "zarr.json"))
    (line,) = _problems(path)
    assert "igavox/zarr.json" in line and "frame records" in line and "missing" in line
    with pytest.raises(Exception, match="frame records"):
        VoxelStore.open(path)
