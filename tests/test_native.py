"""The native HDF5 model format: round trip, laziness, atomic writes, bad files."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import re
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest

import igavox
from igavox.errors import FormatError, ModelError
from igavox.io import native
from igavox.model import Model, Patch

DOC = Path(__file__).resolve().parents[1] / "docs" / "native-format.md"
K2 = np.array([0, 0, 0, 1, 1, 1.0])
GAUSS = ([0.2, 0.8], [0.1, 0.5, 0.9], [0.5])          # G = 6


def make_model(n_frames: int = 4, seed: int = 0) -> Model:
    """Two patches (one NURBS), a vector, a scalar and a Gauss tensor field.

    Patch 0: quadratic NURBS 3x3x3, 1 element; patch 1: degrees (1, 2, 1) with
    an interior knot in u, 3x3x2 points, 2 elements.  N = 45, E = 3.
    """
    rng = np.random.default_rng(seed)
    p0 = {"degrees": (2, 2, 2), "knots": (K2, K2, K2), "name": "nurbs",
          "weights": rng.uniform(0.5, 1.5, (3, 3, 3))}
    p1 = {"degrees": (1, 2, 1), "knots": ([0, 0, 0.5, 1, 1], K2, [0, 0, 1, 1])}
    cps = [rng.normal(size=(n_frames, 3, 3, 3, 3)), rng.normal(size=(n_frames, 3, 3, 2, 3))]
    fields = {
        "velocity": {"values": rng.normal(size=(n_frames, 45, 3)), "kind": "vector",
                     "units": "m/s"},
        "pressure": {"values": [rng.normal(size=(n_frames, 3, 3, 3)),
                                rng.normal(size=(n_frames, 3, 3, 2))], "units": "Pa"},
        "strain/green": {"values": rng.normal(size=(n_frames, 3, 6, 6)), "kind": "tensor",
                         "location": "gauss_points", "gauss_points": GAUSS},
    }
    times = np.cumsum(rng.uniform(0.1, 1.0, n_frames))
    return igavox.from_arrays(patches=[p0, p1], control_points=cps, times=times,
                              fields=fields, source="made-in-test",
                              metadata={"solver": "test", "step": np.int64(3),
                                        "_runtime": object()})


def assert_same(a: Model, b: Model) -> None:
    assert a.n_patches == b.n_patches
    for p, q in zip(a.patches, b.patches):
        assert p.degrees == q.degrees and p.name == q.name
        for k, l in zip(p.knots, q.knots):
            assert np.array_equal(k, l)
        assert (p.weights is None) == (q.weights is None)
        if p.weights is not None:
            assert np.array_equal(p.weights, q.weights)
    assert np.array_equal(a.times, b.times)
    assert a.n_frames == b.n_frames
    for t in range(a.n_frames):
        assert np.array_equal(a.control_points(t), b.control_points(t))
    assert list(a.fields) == list(b.fields)
    for name, f in a.fields.items():
        g = b.fields[name]
        assert (f.kind, f.location, f.units) == (g.kind, g.location, g.units)
        if f.gauss_points is None:
            assert g.gauss_points is None
        else:
            for x, y in zip(f.gauss_points, g.gauss_points):
                assert np.array_equal(x, y)
        for t in range(a.n_frames):
            assert np.array_equal(f.frame(t), g.frame(t))


@pytest.fixture
def saved(tmp_path):
    m = make_model()
    path = tmp_path / "m.igv"
    native.write(m, path)
    return m, path


# ------------------------------------------------------------ round trip
def test_round_trip_is_exact(saved):
    m, path = saved
    r = native.read(path)
    assert_same(m, r)
    assert r.source == str(path)
    assert r.metadata == {"solver": "test", "step": 3, "original_source": "made-in-test",
                          "files": [os.path.abspath(path)]}   # what the checksum hashes
    assert r.patches[1].weights is None and r.patches[0].rational


@pytest.mark.parametrize("compression", [None, "gzip", "lzf"])
def test_layout_and_compression(tmp_path, compression):
    m = make_model()
    path = tmp_path / "m.h5"
    native.write(m, path, compression=compression)
    with h5py.File(path, "r") as f:
        assert f.attrs["igavox_format"] == "igavox-model"
        assert f.attrs["format_version"] == 1
        assert f.attrs["source"] == "made-in-test"
        assert sorted(f["patches"]) == ["0000", "0001"]
        assert list(f["patches/0000"].attrs["degrees"]) == [2, 2, 2]
        assert f["patches/0000/weights"].shape == (3, 3, 3)
        assert "weights" not in f["patches/0001"]
        assert f["patches/0001/knot_u"].shape == (5,)
        cp = f["control_points"]
        assert cp.shape == (4, 45, 3) and cp.dtype == np.float64
        assert cp.chunks == (1, 45, 3) and cp.compression == compression
        assert list(f["fields"]) == ["velocity", "pressure", "strain%2Fgreen"]
        s = f["fields/strain%2Fgreen"]
        assert s.shape == (4, 3, 6, 6) and s.chunks == (1, 3, 6, 6)
        assert s.attrs["name"] == "strain/green" and s.attrs["kind"] == "tensor"
        assert np.array_equal(s.attrs["gauss_v"], GAUSS[1])
        assert f["fields/pressure"].shape == (4, 45, 1)
    assert_same(m, native.read(path))


def test_registry_load_save_and_sniff(tmp_path):
    m = make_model()
    igavox.save(m, tmp_path / "a.hdf5")
    odd = tmp_path / "a.dat"                         # found by content, not extension
    os.replace(tmp_path / "a.hdf5", odd)
    assert native.sniff(odd, odd.read_bytes()[:4096])
    assert_same(m, igavox.load(odd))
    with h5py.File(tmp_path / "plain.h5", "w") as f:
        f["x"] = 1
    assert not native.sniff(tmp_path / "plain.h5", (tmp_path / "plain.h5").read_bytes())
    assert not native.sniff(odd, b"not hdf5")


def test_documented_example_runs(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert blocks, "docs/native-format.md has no python example"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), {})
    assert (tmp_path / "m.igv").exists()


def test_field_selection_and_pickle(saved):
    m, path = saved
    r = native.read(path, fields=["pressure"])
    assert list(r.fields) == ["pressure"]
    with pytest.raises(FormatError, match="no field 'nope'"):
        native.read(path, fields=["nope"])
    c = pickle.loads(pickle.dumps(native.read(path)))
    assert isinstance(c.frames, native.H5Frames)
    assert_same(m, c)


_FORKED = {}


def _read_in_child(queue):
    try:
        queue.put(_FORKED["model"].control_points(2).tolist())
    except BaseException as exc:                     # report instead of hanging
        queue.put(repr(exc))


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(),
                    reason="needs the fork start method")
def test_lazy_model_survives_fork(saved):
    m, path = saved
    _FORKED["model"] = r = native.read(path)
    r.control_points(1)                              # file open in the parent
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_read_in_child, args=(queue,))
    child.start()
    got = queue.get(timeout=30)
    child.join(timeout=30)
    assert not isinstance(got, str), got
    assert np.array_equal(np.array(got), m.control_points(2))
    assert np.array_equal(r.control_points(3), m.control_points(3))   # parent unharmed
    _FORKED.clear()


@pytest.mark.skipif(os.name == "nt", reason="Windows cannot replace an open file")
def test_rewrite_in_place_from_lazy_model(saved):
    m, path = saved
    native.write(native.read(path), path, compression="gzip")
    with h5py.File(path, "r") as f:
        assert f["control_points"].compression == "gzip"
    assert_same(m, native.read(path))


# -------------------------------------------------------------- laziness
def test_read_validates_only_first_and_last_frame(tmp_path):
    path = tmp_path / "m.igv"
    m = make_model(n_frames=8)
    native.write(m, path)
    with h5py.File(path, "r+") as f:
        f["control_points"][5] = np.nan
    r = native.read(path)
    assert np.array_equal(r.control_points(3), m.control_points(3))
    with pytest.raises(ModelError, match=r"frame 5: patch 0: control point 0 is NaN"):
        r.check_frame(5)
    with pytest.raises(ModelError, match="frame 5"):
        r.validate(all_frames=True)


def test_frames_are_read_one_at_a_time(saved, monkeypatch):
    m, path = saved
    reads = []
    original = h5py.Dataset.__getitem__

    def spy(self, args, *rest, **kw):
        if not self.name.startswith("/patches/"):        # frame datasets only
            reads.append((self.name, args))
        return original(self, args, *rest, **kw)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    r = native.read(path)
    assert isinstance(r.frames, native.H5Frames)
    assert all(isinstance(f.values, native.H5Frames) for f in r.fields.values())
    # validation reads frames 0 and T-1 of each frame dataset, nothing else
    assert {a for name, a in reads if name != "/times"} == {0, 3}
    assert len(reads) == 1 + 2 * (1 + len(m.fields))
    reads.clear()
    r.control_points(2)
    r.fields["strain/green"].frame(-2)
    assert reads == [("/control_points", 2), ("/fields/strain%2Fgreen", 2)]


class Generated:
    """A lazy frame source computing frame ``t`` on request: ``(N, C)``."""

    def __init__(self, n_frames, n, c=3, fail_at=None, exc=RuntimeError):
        self.n_frames, self.n, self.c, self.fail_at, self.exc = n_frames, n, c, fail_at, exc
        self.seen = []

    def __len__(self):
        return self.n_frames

    def __getitem__(self, t):
        self.seen.append(t)
        if t == self.fail_at:
            raise self.exc(f"source failed at frame {t}")
        return np.full((self.n, self.c), float(t)) + np.arange(self.n)[:, None]


def _cube_model(frames, n=20):
    """One trilinear-in-w patch with ``n`` points along w: N = 4 * n."""
    kw = np.r_[0.0, np.linspace(0, 1, n), 1.0]
    return Model(patches=[Patch(degrees=(1, 1, 1), knots=(np.array([0, 0, 1, 1.0]),) * 2
                                + (kw,))],
                 control_points=frames, source="generated")


def test_write_and_read_hold_one_frame(tmp_path):
    n_frames, n = 60, 5000
    m = _cube_model(Generated(n_frames, 4 * n), n=n)      # 60 frames of 480 kB
    path = tmp_path / "big.igv"
    tracemalloc.start()
    native.write(m, path)
    _, peak_write = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert sorted(set(m.frames.seen)) == list(range(n_frames))
    tracemalloc.start()
    r = native.read(path)
    frame = r.control_points(30)
    _, peak_read = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    total = n_frames * 4 * n * 3 * 8                       # 28.8 MB of frames
    assert peak_write < total / 8 and peak_read < total / 8, (peak_write, peak_read)
    assert np.array_equal(frame, m.control_points(30))


# ---------------------------------------------------------- atomic writes
@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_failed_write_leaves_no_file(tmp_path, exc):
    m = _cube_model(Generated(6, 8, fail_at=3, exc=exc), n=2)
    path = tmp_path / "new.igv"
    with pytest.raises(exc, match="frame 3"):
        native.write(m, path)
    assert os.listdir(tmp_path) == []


def test_failed_write_keeps_older_file(saved):
    old, path = saved
    before = path.read_bytes()
    m = _cube_model(Generated(6, 8, fail_at=3), n=2)
    with pytest.raises(RuntimeError):
        native.write(m, path)
    assert os.listdir(path.parent) == [path.name]
    assert path.read_bytes() == before
    assert_same(old, native.read(path))


def test_write_rejects_bad_middle_frame(tmp_path):
    frames = np.stack([np.asarray(Generated(1, 8)[0])] * 5)
    frames[2, 4] = np.inf                           # not seen by Model validation
    m = _cube_model(frames, n=2)
    with pytest.raises(ModelError, match="frame 2: patch 0: control point 4"):
        native.write(m, tmp_path / "x.igv")
    assert os.listdir(tmp_path) == []


def test_write_rejects_bad_middle_field_frame(tmp_path):
    m = make_model()
    m.fields["strain/green"].values[2, 1, 4, 0] = np.nan   # frames 0 and 3 were checked
    with pytest.raises(ModelError, match="frame 2: field 'strain/green': values contain NaN"):
        native.write(m, tmp_path / "x.igv")
    assert os.listdir(tmp_path) == []


def test_write_option_errors(tmp_path):
    m = make_model()
    with pytest.raises(FormatError, match="unknown compression 'zstd'"):
        native.write(m, tmp_path / "x.igv", compression="zstd")
    m.metadata["bad"] = object()
    with pytest.raises(FormatError, match="metadata cannot be stored as JSON"):
        native.write(m, tmp_path / "x.igv")
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------- bad files
def _h5(fn):
    def mutate(path):
        with h5py.File(path, "r+") as f:
            fn(f)
    return mutate


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _replace_dataset(name, shape):
    def fn(f):
        del f[name]
        f[name] = np.zeros(shape)
    return _h5(fn)


def _set_attr(obj, key, value):
    def fn(f):
        f[obj].attrs[key] = value
    return _h5(fn)


BAD = {
    "text": (lambda p: p.write_text("hello"), "not an HDF5 file"),
    "empty": (lambda p: p.write_bytes(b""), "not an HDF5 file"),
    "truncated": (_truncate, "truncated or corrupt"),
    "plain HDF5": (lambda p: h5py.File(p, "w").close(), "not an igavox model"),
    "other format tag": (_set_attr("/", "igavox_format", "zarr"), "'zarr'"),
    "newer version": (_set_attr("/", "format_version", 7), "format version 7"),
    "no control points": (_h5(lambda f: f.__delitem__("control_points")),
                          "missing dataset 'control_points'"),
    "control point shape": (_replace_dataset("control_points", (4, 46, 3)),
                            r"shape \(4, 46, 3\), expected \(T, 45, 3\)"),
    "times shape": (_replace_dataset("times", (3,)), r"'times' has shape \(3,\)"),
    "no patches": (_h5(lambda f: f.__delitem__("patches")), "missing group 'patches'"),
    "empty patches": (_h5(lambda f: [f["patches"].__delitem__(k) for k in list(f["patches"])]),
                      "group 'patches' is empty"),
    "no knot": (_h5(lambda f: f.__delitem__("patches/0001/knot_v")),
                "patch 1: missing dataset 'knot_v'"),
    "weights shape": (_replace_dataset("patches/0000/weights", (3, 3)),
                      r"patch 0: dataset 'weights' has shape \(3, 3\)"),
    "degrees": (_set_attr("patches/0001", "degrees", [1, 2]),
                "patch 1: attribute 'degrees'"),
    "field without attributes": (_replace_dataset("fields/velocity", (4, 45, 3)),
                                 r"field 'velocity': attribute 'kind' is None"),
    "field kind": (_set_attr("fields/velocity", "kind", "spinor"), "'spinor'"),
    "gauss positions": (_h5(lambda f: f["fields/strain%2Fgreen"].attrs.pop("gauss_w")),
                        "field 'strain/green': attribute 'gauss_w' is missing"),
    "metadata": (_set_attr("/", "metadata", "{oops"), "'metadata' is not JSON"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_file_gives_format_error(saved, case):
    _, path = saved
    mutate, message = BAD[case]
    mutate(path)
    with pytest.raises(FormatError, match=message) as info:
        native.read(path)
    assert str(info.value).startswith(str(path) + ": ")
    with pytest.raises(FormatError):
        igavox.load(path)


def test_field_with_wrong_shape(saved):
    _, path = saved
    with h5py.File(path, "r+") as f:
        attrs = dict(f["fields/velocity"].attrs)
        del f["fields/velocity"]
        f["fields/velocity"] = np.zeros((4, 45, 2))
        f["fields/velocity"].attrs.update(attrs)
    expected = (rf"^{re.escape(str(path))}: field 'velocity': "
                r"dataset has shape \(4, 45, 2\), expected \(4, 45, 3\)")
    with pytest.raises(FormatError, match=expected):
        native.read(path)


def test_missing_file_and_directory(tmp_path):
    for p in (tmp_path / "nope.igv", tmp_path):
        with pytest.raises(FormatError, match=re.escape(str(p))):
            native.read(p)


def test_corrupt_frame_is_reported_when_read(saved):
    m, path = saved
    with h5py.File(path, "r") as f:
        info = f["control_points"].id.get_chunk_info_by_coord((1, 0, 0))
    with open(path, "r+b") as fh:                   # flip bytes inside frame 1's chunk
        fh.seek(info.byte_offset + 16)
        fh.write(b"\xff" * 8)
    r = native.read(path)
    assert np.array_equal(r.control_points(2), m.control_points(2))
    with pytest.raises(FormatError, match=rf"^{re.escape(str(path))}: frame 1: cannot read "
                                          "dataset '/control_points'"):
        r.control_points(1)


# ----------------------------------------------------------------- closing
def test_close_and_context_manager(saved):
    m, path = saved
    r = native.read(path)
    native.close(r)
    native.close(r)                                # idempotent
    with pytest.raises(FormatError, match="has been closed"):
        r.control_points(1)
    with native.opened(path) as r2:
        assert np.array_equal(r2.control_points(1), m.control_points(1))
    with pytest.raises(FormatError, match="has been closed"):
        r2.fields["velocity"].frame(0)
    native.close(m)                                 # in-memory model: no-op
