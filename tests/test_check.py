"""``igavox check`` (igavox.store.verify, integrity, digests; docs/store.md, Integrity).

The store of most tests holds frames that are permutations of one frame: every
frame has the same statistics, so only the digests of its chunks tell one
frame's chunk from another's.  Every expectation is taken from the store
itself (its chunks decoded with plain zarr, its files' bytes), not typed in.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import itertools
import json
import os
import shutil

import numpy as np
import pytest
import zarr
from hypothesis import HealthCheck, given, settings, strategies as st

from igavox.cli import main
from igavox.errors import IgavoxError
from igavox.grid import VoxelGrid
from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.store.integrity import StoreDamagedError

from _stores import edit_metadata, store_arrays, to_layout_2

GRID = VoxelGrid(origin=(-1.0, 2.0, 0.5), spacing=0.25, shape=(12, 10, 8))   # (X, Y, Z)
T = 6
ARRAYS = ("labels/patches/0", "fields/pressure", "fields/strain", "xi", "flags")


def _spec(**kw) -> StoreSpec:
    base = dict(grid=GRID, frame_indices=tuple(range(0, 2 * T, 2)),
                times=tuple(0.1 * i for i in range(T)),
                fields=(FieldSpec(name="pressure", units="kPa", source_field="p"),
                        FieldSpec(name="strain", units="1", dtype="float16",
                                  source_field="E", quantity="von_mises")),
                store_xi=True, parameters={"resolution": 12}, input_checksum="sha256:0",
                length_unit="mm", time_unit="s")
    base.update(kw)
    return StoreSpec(**base)


def _frame(i: int):
    """Frame ``i``: the voxels of one frame in another order (same statistics)."""
    rng = np.random.default_rng(7)
    shape = GRID.array_shape
    labels = rng.integers(0, 4, shape).astype(np.uint16)
    inside = labels > 0
    p = np.where(inside, rng.normal(100.0, 20.0, shape), np.nan)
    e = np.where(inside, rng.random(shape), np.nan)
    xi = np.where(inside[..., None], rng.random(shape + (3,)), np.nan).astype(np.float32)
    flags = np.where(inside & (rng.random(shape) < 0.1), 3, 0).astype(np.uint8)
    order = np.random.default_rng(100 + i).permutation(labels.size)

    def perm(a):
        flat = a.reshape(labels.size, -1)[order]
        return flat.reshape(a.shape)
    return perm(labels), {"pressure": perm(p), "strain": perm(e)}, perm(xi), perm(flags)


def _build(path: str, frame=_frame) -> str:
    with VoxelStore.create_or_resume(path, _spec()) as s:
        for i in range(T):
            labels, fields, xi, flags = frame(i)
            s.write_frame(i, labels, fields, xi=xi, flags=flags,
                          timings={"intersection": 0.5 + i})
        s.finalize()
    return path


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> str:
    return _build(str(tmp_path_factory.mktemp("clean") / "clean.zarr"))


@pytest.fixture
def store(clean, tmp_path) -> str:
    path = str(tmp_path / "s.zarr")
    shutil.copytree(clean, path)
    return path


def _chunk(path: str, name: str, i: int) -> str:
    return os.path.join(path, *name.split("/"), "c", str(i), *["0"] * (4 if name == "xi" else 3))


def _edit(path: str, change) -> None:
    """Edit the metadata by hand: ``change(igavox metadata, root attributes)``."""
    edit_metadata(path, change)


def _check(capsys, path: str, *args) -> tuple[int, list[str]]:
    rc = main(["check", path, *args])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err
    return rc, cap.out.splitlines()


def _problems(lines: list[str], path: str) -> list[str]:
    return [ln for ln in lines if ln.startswith(f"{path}: ") and "all sound" not in ln
            and "marked frames" not in ln and "rebuilt" not in ln]


def _stats(values: np.ndarray, dtype: str) -> dict:
    inside = ~np.isnan(values)
    lo, hi = np.array([values[inside].min(), values[inside].max()], dtype)
    return {"min": float(lo), "max": float(hi), "inside_voxels": int(inside.sum())}


# ------------------------------------------------------------ chunks of another frame
def test_records_hold_the_sha256_of_every_chunk_file_they_wrote(store):
    meta = VoxelStore.open(store).attrs
    for i, r in enumerate(meta["frames"]):
        assert sorted(r["digests"]) == sorted(r["chunks"])
        for name, keys in r["chunks"].items():
            assert sorted(r["digests"][name]) == keys
            for k in keys:
                with open(os.path.join(store, *name.split("/"), *k.split("/")), "rb") as fh:
                    want = hashlib.sha256(fh.read()).hexdigest()
                assert want.startswith(r["digests"][name][k]), (i, name, k)


@pytest.mark.parametrize("name", ARRAYS)
def test_a_chunk_of_another_frame_copied_over_is_named(store, capsys, name):
    src, dst = _chunk(store, name, 4), _chunk(store, name, 3)
    with open(src, "rb") as a, open(dst, "rb") as b:
        assert a.read() != b.read()
    if name.startswith("fields/"):     # the statistics alone cannot tell these chunks apart
        a = zarr.open_array(os.path.join(store, name), mode="r")
        rec = VoxelStore.open(store).attrs["frames"][3]["stats"][name[7:]]
        assert _stats(a[4], a.dtype) == rec
    shutil.copyfile(src, dst)
    for args in ((), ("--deep",)):
        rc, lines = _check(capsys, store, *args)
        (line,) = _problems(lines, store)
        assert rc == 1 and f"frame 3, array '{name}': chunk" in line and "frame 4" in line
    with pytest.raises(StoreDamagedError, match=rf"array '{name}', frame 3: chunk .* not the "
                       "one written"):
        VoxelStore.open(store).read_frame(3)
    rc, lines = _check(capsys, store, "--repair")
    assert rc == 0 and "marked frames 3 not done" in lines[-1]
    assert VoxelStore.open(store).pending() == [3]


def test_an_added_fields_chunk_of_another_frame_is_named(store, capsys):
    s = VoxelStore.open(store, mode="r+")
    Z, Y, X = s.spec.grid.array_shape
    ramp = np.arange(Z * Y * X).reshape(Z, Y, X)
    # the same statistics in every frame, other values: only the digests tell them apart
    s.add_field(FieldSpec(name="added", dtype="float32"),
                lambda i, fr: np.where(fr["labels"] > 0, (ramp + i) % 7,
                                       np.nan).astype(np.float32))
    s.close()
    shutil.copyfile(_chunk(store, "fields/added", 4), _chunk(store, "fields/added", 3))
    rc, lines = _check(capsys, store)
    (line,) = _problems(lines, store)
    assert rc == 1 and "frame 3, array 'fields/added': chunk" in line and "frame 4" in line


def test_commit_refuses_a_record_whose_chunk_was_replaced(store):
    s = VoxelStore.open(store, mode="r+")
    s._meta["frames"][2] = None                     # not done: its chunks may be written
    labels, fields, xi, flags = _frame(2)
    rec = s.write_frame_chunks(2, labels, fields, xi=xi, flags=flags)
    shutil.copyfile(_chunk(store, "fields/pressure", 1), _chunk(store, "fields/pressure", 2))
    with pytest.raises(IgavoxError, match="frame 2: chunk c/2/0/0/0 of array "
                       "'fields/pressure' is not the one the record names"):
        s.commit_frames({2: rec})
    s.close()


# ------------------------------------------------------------ records edited by hand
def test_a_record_that_lost_a_fields_statistics_is_a_problem(store, capsys):
    _edit(store, lambda m, _: m["frames"][4]["stats"].pop("strain"))
    rc, lines = _check(capsys, store)
    assert rc == 1
    assert any(ln.startswith(f"{store}: frame 4, array 'fields/strain': the frame record has "
                             "no statistics") for ln in lines)
    rc, lines = _check(capsys, store, "--repair")
    assert rc == 0 and "marked frames 4 not done" in lines[-1]
    assert VoxelStore.open(store).pending() == [4]
    rc, lines = _check(capsys, store)
    assert rc == 0 and "all sound" in lines[-1]


def _recomputed(path: str, field: str) -> dict:
    """A field's totals over every frame, decoded from its chunks with plain zarr."""
    a = zarr.open_array(os.path.join(path, "fields", field), mode="r")
    per = [_stats(a[i], a.dtype) for i in range(a.shape[0])]
    return {"min": min(p["min"] for p in per), "max": max(p["max"] for p in per),
            "inside_voxels": sum(p["inside_voxels"] for p in per)}


def _set(path, value):
    def change(m, _):
        node = m
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value(node[path[-1]])
    return change


SPEC_EDITS = {
    "spacing": (("spec", "grid", "spacing"), lambda h: 2 * h, "igavox.spec.grid"),
    "origin": (("spec", "grid", "origin"), lambda o: [o[0] + 1.0] + o[1:], "igavox.spec.grid"),
    "shape": (("spec", "grid", "shape"), lambda s: [s[0] + 1] + s[1:], "igavox.spec.grid"),
    "times": (("spec", "times"), lambda t: t[:2] + [t[2] + 0.05] + t[3:], "igavox.spec.times"),
    "frame_indices": (("spec", "frame_indices"), lambda f: f[:-1] + [99],
                      "igavox.spec.frame_indices"),
}


@pytest.mark.parametrize("case", sorted(SPEC_EDITS))
def test_a_spec_edited_by_hand_is_named_and_left_to_restore(store, capsys, case):
    path, value, key = SPEC_EDITS[case]
    _edit(store, _set(path, value))
    rc, lines = _check(capsys, store)
    assert rc == 1
    assert any(ln.startswith(f"{store}: metadata '{key}': differs from the value the store "
                             "was created with") for ln in lines)
    assert any(f"metadata 'igavox.spec': frames 0-{T - 1} were written with another spec"
               in ln for ln in lines)
    if case in ("spacing", "origin"):       # the OME transformations still say the original
        h, o = GRID.spacing, GRID.origin
        stored = h if case == "spacing" else o[0] + 0.5 * h
        assert any(ln.startswith(f"{store}: metadata 'ome': does not match the store spec")
                   and repr(stored) in ln.split("the spec gives")[0] for ln in lines)
    if case == "shape":                     # the arrays keep their true shape
        with open(os.path.join(store, "fields", "pressure", "zarr.json")) as fh:
            true_shape = json.load(fh)["shape"]
        assert any("metadata 'fields/pressure/zarr.json'" in ln
                   and f"stored {json.dumps(true_shape)}" in ln for ln in lines)
    with open(os.path.join(store, "zarr.json")) as fh:
        before = json.load(fh)
    rc, lines = _check(capsys, store, "--repair")
    assert rc == 1 and "cannot repair" in lines[-1] and key in lines[-1]
    with open(os.path.join(store, "zarr.json")) as fh:
        assert json.load(fh) == before      # nothing marked not done: the data are fine


@pytest.mark.parametrize("field,what", [("pressure", "max"), ("strain", "inside_voxels"),
                                        ("pressure", "min")])
def test_edited_totals_are_named_with_what_the_chunks_give(store, capsys, field, what):
    truth = _recomputed(store, field)
    _edit(store, _set(("field_stats", field, what), lambda v: v + 1))
    rc, lines = _check(capsys, store)
    (line,) = _problems(lines, store)
    assert rc == 1 and line == (f"{store}: metadata 'igavox.field_stats.{field}.{what}': is "
                                f"{truth[what] + 1!r} where the frame records give "
                                f"{truth[what]!r}")
    rc, lines = _check(capsys, store, "--repair")
    assert rc == 0 and "recomputed igavox.field_stats" in lines[-1]
    assert VoxelStore.open(store).field_stats[field][what] == truth[what]
    assert _check(capsys, store)[0] == 0


def test_a_record_of_another_model_frame_is_named(store, capsys):
    _edit(store, lambda m, _: m["frames"][2].setdefault("frame", {}).update(frame=5))
    rc, lines = _check(capsys, store)
    assert rc == 1 and any(
        f"frame 2, metadata 'igavox.frames[2].frame.frame': is model frame 5, the spec's "
        f"frame_indices give {_spec().frame_indices[2]}" in ln for ln in lines)


# ------------------------------------------------------------ --deep
def test_deep_recomputes_each_frames_statistics_from_its_chunks(store, capsys):
    truth = _stats(zarr.open_array(os.path.join(store, "fields", "pressure"), mode="r")[2],
                   "float32")

    def change(m, root):     # the record, the totals, the display agree: only the chunks tell
        m["frames"][2]["stats"]["pressure"]["max"] = truth["max"] + 1.0
        m["field_stats"]["pressure"]["max"] = top = max(m["field_stats"]["pressure"]["max"],
                                                        truth["max"] + 1.0)
        root["ome"]["omero"]["channels"][0]["window"].update(max=top, end=top)
    _edit(store, change)
    # plain check: the chunk files are those written (their digests), not decoded
    rc, lines = _check(capsys, store)
    assert rc == 0 and "chunk digests verified" in lines[-1]
    rc, lines = _check(capsys, store, "--deep")
    (line,) = _problems(lines, store)
    assert rc == 1 and line.startswith(f"{store}: frame 2, array 'fields/pressure': values "
                                       f"{truth['min']:.6g}..{truth['max']:.6g} where the "
                                       "frame record has")


def test_deep_finds_field_values_outside_the_labels(tmp_path, capsys):
    def frame(i):
        labels, fields, xi, flags = _frame(i)
        if i == 1:
            fields["strain"] = np.where(np.isnan(fields["strain"]), 0.5, fields["strain"])
        return labels, fields, xi, flags
    path = _build(str(tmp_path / "l.zarr"), frame)
    labels = zarr.open_array(os.path.join(path, "labels", "patches", "0"), mode="r")[1]
    strain = zarr.open_array(os.path.join(path, "fields", "strain"), mode="r")[1]
    n = int(np.count_nonzero(~np.isnan(strain) & (labels == 0)))
    assert n > 0
    assert _check(capsys, path)[0] == 0
    rc, lines = _check(capsys, path, "--deep")
    assert rc == 1 and _problems(lines, path) == [
        f"{path}: frame 1, array 'fields/strain': {n} voxels hold a value of this field but "
        "no label"]


def test_deep_on_a_sound_store(store, capsys):
    rc, lines = _check(capsys, store, "--deep")
    assert rc == 0 and lines == [f"{store}: all sound ({T} of {T} frames done, layout 3, "
                                 "every chunk decoded and its statistics recomputed)"]


# ------------------------------------------------------------ garbage in the metadata
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 6, 10 ** 12)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=6),
    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3),
    max_leaves=5)


def _mutate(data, meta) -> None:
    """Replace or delete one value somewhere in ``meta`` (a random walk down the JSON;
    half the walks start in the frame records, a quarter in the spec)."""
    node = meta
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            return
        if node is meta and "frames" in meta and "spec" in meta:
            keys = ["frames"] * len(keys) + ["spec"] * (len(keys) // 2) + keys
        k = data.draw(st.sampled_from(keys))
        child = node[k]
        if isinstance(child, (dict, list)) and child and data.draw(st.booleans()):
            node = child
            continue
        if isinstance(node, dict) and data.draw(st.booleans()):
            del node[k]
        else:
            node[k] = data.draw(JSON)
        return


_COUNTER = itertools.count()


class _Frames(list):
    def __repr__(self):                 # hypothesis prints the arguments of a failure
        return f"<the {len(self)} frames of the clean store>"


@pytest.fixture(scope="module")
def originals(clean):
    s = VoxelStore.open(clean)
    return _Frames(s.read_frame(i) for i in range(T))


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(data=st.data())
def test_garbage_in_the_metadata_is_reported_never_raised(clean, originals, tmp_path, data):
    path = str(tmp_path / f"g{next(_COUNTER)}.zarr")
    shutil.copytree(clean, path)
    for _ in range(data.draw(st.integers(1, 3))):
        _edit(path, lambda m, _: _mutate(data, m))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["check", path])
    if rc == 2:          # the one refusal: a layout this igavox does not know
        assert "layout version" in err.getvalue() and len(err.getvalue().splitlines()) == 1
    else:
        lines = out.getvalue().splitlines()
        assert rc in (0, 1) and lines and all(ln.startswith(f"{path}: ") for ln in lines)
    try:
        s = VoxelStore.open(path)
    except IgavoxError:
        s = None
    if rc == 0:          # sound: it reads as the store it was
        assert s is not None
        for i in np.flatnonzero(s.done_frames()):
            got, want = s.read_frame(i), originals[i]
            for key in ("labels", "xi", "flags"):
                assert got[key].tobytes() == want[key].tobytes()
            for n in want["fields"]:
                assert got["fields"][n].tobytes() == want["fields"][n].tobytes()
    if rc != 2 and data.draw(st.booleans()):
        from igavox.store.verify import check_store
        rep = check_store(path, repair=True)
        again = check_store(path)
        if not rep.unrepaired:          # what it repaired is sound, the rest not done
            assert again.problems == [], [p.line() for p in again.problems]
            VoxelStore.open(path)
    shutil.rmtree(path)


# ------------------------------------------------------------ lost array metadata
@pytest.mark.parametrize("node", ["fields/strain", "labels/patches/0", "xi",
                                  "labels/patches"])
def test_a_lost_zarr_json_is_named_and_rebuilt_from_the_spec(store, capsys, node):
    f = os.path.join(store, *node.split("/"), "zarr.json")
    with open(f, "rb") as fh:
        original = fh.read()
    os.remove(f)
    rc, lines = _check(capsys, store)
    assert rc == 1 and f"{store}: metadata '{node}/zarr.json': is missing" in lines
    rc, lines = _check(capsys, store, "--repair")
    assert rc == 0 and lines[-1] == f"{store}: rebuilt {node}/zarr.json from the store spec"
    with open(f, "rb") as fh:
        assert fh.read() == original
    assert VoxelStore.open(store).pending() == []
    assert _check(capsys, store, "--deep")[0] == 0


def test_a_lost_zarr_json_of_a_layout_1_store_is_rebuilt_without_checksums(
        tmp_path, capsys, monkeypatch):
    from zarr.codecs import BloscCodec
    from igavox.store import create as store_create
    real = store_create.codec_args

    def old_codecs(shape, dtype, *layout):
        args = real(shape, dtype, *layout)
        args["compressors"] = [c for c in args["compressors"] if isinstance(c, BloscCodec)]
        return args
    monkeypatch.setattr(store_create, "codec_args", old_codecs)
    path = _build(str(tmp_path / "old.zarr"))
    monkeypatch.undo()
    to_layout_2(path)

    def as_layout_1(m, _):
        m["layout_version"] = 1
        m.pop("spec_digests")
        for r in m["frames"]:
            for key in ("chunks", "digests", "spec_digest"):
                r.pop(key)
    _edit(path, as_layout_1)
    f = os.path.join(path, "fields", "pressure", "zarr.json")
    with open(f, "rb") as fh:
        original = fh.read()
    os.remove(f)
    rc, lines = _check(capsys, path, "--repair")
    assert rc == 0 and "rebuilt fields/pressure/zarr.json" in lines[-1]
    with open(f, "rb") as fh:
        assert fh.read() == original
    rc, lines = _check(capsys, path)
    assert rc == 0 and "no checksums" in lines[-1]


# ------------------------------------------------------------ repair, rerun, export
MODEL = "demo:twisted_bar"                     # 8 frames, 2 fields: ~3 s a run
ARGS = ["-r", "40", "--frames", "0:8", "--quiet", "--store-xi"]


def _files(path: str) -> dict[str, bytes]:
    """Every file of a store but the root metadata (its timings differ) and the lock."""
    out = {}
    for d, _, names in os.walk(path):
        for n in names:
            rel = os.path.relpath(os.path.join(d, n), path)
            if rel not in ("zarr.json", os.path.join("igavox", "zarr.json")) \
                    and not rel.startswith(os.path.join("igavox", "lock")):
                with open(os.path.join(d, n), "rb") as fh:
                    out[rel] = fh.read()
    return out


def test_repair_then_the_same_voxelize_command_gives_the_clean_store(tmp_path, capsys):
    ref, out, raw = (str(tmp_path / n) for n in ("ref.zarr", "out.zarr", "export"))
    assert main(["voxelize", MODEL, "-o", ref, *ARGS]) == 0
    shutil.copytree(ref, out)
    assert main(["export", out, "--format", "raw", "-o", raw, "--quiet"]) == 0
    capsys.readouterr()
    exported = {n: open(os.path.join(tmp_path, n), "rb").read()
                for n in os.listdir(tmp_path) if n.startswith("export")}
    # the damage: chunks of other frames, a lost zarr.json, a record without a field
    shutil.copyfile(_chunk(out, "fields/height", 4), _chunk(out, "fields/height", 3))
    shutil.copyfile(_chunk(out, "xi", 6), _chunk(out, "xi", 5))
    os.remove(os.path.join(out, "fields", "position_magnitude", "zarr.json"))
    _edit(out, lambda m, _: m["frames"][1]["stats"].pop("height"))
    rc, lines = _check(capsys, out)
    assert rc == 1 and f"{out}: metadata 'fields/position_magnitude/zarr.json': is missing" \
        in lines
    rc, lines = _check(capsys, out, "--repair")
    assert rc == 0
    for want in ("frame 1, array 'fields/height': the frame record has no statistics",
                 "frame 3, array 'fields/height': chunk c/3/0/0/0 holds the bytes that "
                 "frame 4 wrote", "frame 5, array 'xi': chunk c/5/0/0/0/0 holds the bytes "
                 "that frame 6 wrote"):
        assert any(want in ln for ln in lines), want
    assert lines[-1] == (f"{out}: rebuilt fields/position_magnitude/zarr.json from the store "
                         "spec; recomputed igavox.field_stats from the frame records; marked "
                         "frames 1, 3, 5 not done: run the same `igavox voxelize` command "
                         "again to rewrite them")
    assert VoxelStore.open(out).pending() == [1, 3, 5]
    assert main(["voxelize", MODEL, "-o", out, *ARGS]) == 0
    assert "5 already written, 3 now" in capsys.readouterr().out
    rc, lines = _check(capsys, out, "--deep")
    assert rc == 0 and "all sound" in lines[-1]
    # bit-identical: every chunk file and zarr.json, and every frame's record but its timings
    assert _files(out) == _files(ref)
    got, want = VoxelStore.open(out), VoxelStore.open(ref)
    assert [got.frame_identity(i) for i in range(8)] == [want.frame_identity(i)
                                                         for i in range(8)]
    a, meta = store_arrays(out)
    b, ref_meta = store_arrays(ref)
    assert sorted(a) == sorted(b) and all(a[n].tobytes() == b[n].tobytes() for n in a)
    assert meta["field_stats"] == ref_meta["field_stats"] and meta["complete"]
    # the export made before the damage resumes: nothing to do, its files untouched
    assert main(["export", out, "--format", "raw", "-o", raw, "--quiet"]) == 0
    assert "(8 already exported, 0 now)" in capsys.readouterr().out
    assert {n: open(os.path.join(tmp_path, n), "rb").read() for n in exported} == exported


@pytest.mark.parametrize("part", ["chunks", "digests"])
def test_a_record_that_lost_its_chunk_list_or_digests_is_a_problem(store, capsys, part):
    _edit(store, lambda meta, _root: meta["frames"][2].pop(part))
    rc, lines = _check(capsys, store)
    (line,) = _problems(lines, store)
    assert rc == 1 and "frame 2" in line and f"frames[2].{part}" in line and "missing" in line


def test_readers_take_the_totals_from_the_records_not_from_a_hand_edit(store, clean):
    def swap(meta, _root):
        for e in meta["field_stats"].values():
            if e["min"] is not None:
                e["min"], e["max"] = e["max"] + 10, e["min"] - 10
    _edit(store, swap)
    assert VoxelStore.open(store).field_stats == VoxelStore.open(clean).field_stats
    assert main(["check", store]) == 1
