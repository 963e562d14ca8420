"""igavox's native model format: one HDF5 file per model (docs/native-format.md).

The file holds the topology (one group per patch), the frame times, all
frames of control points in one ``(T, N, 3)`` dataset chunked one frame per
chunk, and one dataset per field.  :func:`read` returns a :class:`Model` whose
frames and field values are lazy :class:`H5Frames` sources: ``src[t]`` reads
frame ``t`` only.  :func:`write` streams frame by frame into a temporary file
beside the target and renames it into place, so the target is either the old
file or the complete new one.
"""

from __future__ import annotations

import contextlib
import json
import operator
import os
from typing import Iterator, Sequence

import h5py
import numpy as np

from .._json import json_default as _json_default
from ..errors import FormatError, IgavoxError, ModelError, where
from ..model import FIELD_KINDS, FIELD_LOCATIONS, Field, Model, Patch, _validate_patch
from ..output import GuardedFile, atomic_output, write_error as _write_error

__all__ = ["read", "write", "sniff", "close", "opened", "H5File", "H5Frames",
           "FORMAT_NAME", "FORMAT_VERSION", "SIGNATURE", "COMPRESSIONS"]

FORMAT_NAME = "igavox-model"
FORMAT_VERSION = 1
#: HDF5 superblock signature, at byte 0 of every file igavox writes.
SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: Accepted values of ``write(..., compression=)`` (h5py built-in filters).
COMPRESSIONS = (None, "gzip", "lzf")
_MAX_CHUNK_BYTES = 1 << 30   # larger frames are split along axis 1


# ------------------------------------------------------------- lazy reading
class H5File:
    """A read-only HDF5 file shared by the frame sources of one model.

    Opens ``path`` on first use unless given an open ``file``; reopens itself
    in a forked child and pickles as its path, so lazy models can go to worker
    processes.  :meth:`close` is final: later reads raise :class:`FormatError`.
    """

    def __init__(self, path: str, file: "h5py.File | None" = None):
        self.path = path
        self._file = file
        self._pid = os.getpid()
        self.closed = False

    @property
    def file(self) -> "h5py.File":
        if self.closed:
            raise FormatError(f"{self.path}: the model's file has been closed")
        if self._file is None or self._pid != os.getpid():
            self._file = _open(self.path)
            self._pid = os.getpid()
        return self._file

    def close(self) -> None:
        """Close the HDF5 file (idempotent)."""
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None
        self.closed = True

    def __reduce__(self):
        return (H5File, (self.path,))


class H5Frames:
    """Frame source over dataset ``name`` (first axis: frame) of an :class:`H5File`.

    ``len(src)`` is ``T``; ``src[t]`` reads frame ``t`` only, e.g. one ``(N, 3)``
    array of a ``(T, N, 3)`` dataset.  ``shape`` is the dataset's shape.
    """

    def __init__(self, handle: H5File, name: str, shape: tuple[int, ...] | None = None):
        self.handle = handle
        self.name = name
        self._ds = self._ds_file = None
        self.shape = tuple(shape) if shape is not None else self._dataset().shape

    def _dataset(self) -> "h5py.Dataset":
        f = self.handle.file
        if self._ds_file is not f:
            self._ds, self._ds_file = f[self.name], f
        return self._ds

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, t) -> np.ndarray:
        n, idx = len(self), operator.index(t)
        idx = idx + n if idx < 0 else idx
        if not 0 <= idx < n:
            raise IndexError(f"{self.handle.path}: frame {t} out of range ({n} frames)")
        try:
            return self._dataset()[idx]
        except (OSError, KeyError, RuntimeError) as exc:
            raise FormatError(f"{self.handle.path}: frame {idx}: cannot read dataset "
                              f"'{self.name}' ({exc})") from None

    def close(self) -> None:
        """Close the file this source reads from (shared by the whole model)."""
        self.handle.close()

    def __reduce__(self):
        return (H5Frames, (self.handle, self.name, self.shape))

    def __repr__(self) -> str:
        return f"H5Frames({self.handle.path!r}, {self.name!r}, shape={self.shape})"


def _open(path: str) -> "h5py.File":
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(SIGNATURE))
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if head != SIGNATURE:
        raise FormatError(f"{path}: not an HDF5 file (no HDF5 signature at byte 0)")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise FormatError(f"{path}: cannot open the HDF5 file, it is truncated or "
                          f"corrupt ({exc})") from None


def _attr_str(value) -> str | None:
    if value is None:
        return None
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(-1)[0]
    if isinstance(value, (bytes, np.bytes_)):
        return value.decode("utf-8", "replace")
    return str(value)


def _dataset(group, name: str, loc: str) -> "h5py.Dataset":
    obj = group.get(name)
    if obj is None:
        raise FormatError(f"{loc}: missing dataset '{name}'")
    if not isinstance(obj, h5py.Dataset):
        raise FormatError(f"{loc}: '{name}' is not a dataset")
    if obj.dtype.kind not in "fiu":
        raise FormatError(f"{loc}: dataset '{name}' holds {obj.dtype}, expected numbers")
    return obj


def read(path, *, fields: Sequence[str] | None = None) -> Model:
    """Read a native igavox model without loading its frames.

    Parameters
    ----------
    path : str or path-like
        One ``.igv`` / ``.h5`` file (a one-element list is accepted).
    fields : sequence of str, optional
        Read only these fields (default: all).

    Returns
    -------
    Model
        ``source`` is ``path``; ``frames`` and every field's ``values`` are
        :class:`H5Frames` over the open file: ``(T, N, 3)`` control points,
        ``(T, N, C)`` or ``(T, E, G, C)`` field values.  The file closes when
        the model is garbage collected, or explicitly with :func:`close`.

    Raises
    ------
    FormatError
        The file is not an igavox model, or a dataset or attribute is missing
        or has the wrong shape; the message starts with ``path``.
    ModelError
        The content is inconsistent (knots, weights, NaN in the first or last
        frame), as for any :class:`Model`.
    """
    if isinstance(path, (list, tuple)):
        if len(path) != 1:
            raise FormatError(f"{os.fspath(path[0])}: an igavox model keeps all frames "
                              f"in one file; got {len(path)} files")
        path = path[0]
    path = os.fspath(path)
    handle = H5File(path, _open(path))
    try:
        return _read(handle, fields)
    except BaseException as exc:
        handle.close()
        if isinstance(exc, IgavoxError) or not isinstance(
                exc, (OSError, KeyError, ValueError, TypeError, RuntimeError)):
            raise
        raise FormatError(f"{path}: cannot read the igavox model ({exc})") from None


def _read(handle: H5File, only: Sequence[str] | None) -> Model:
    src, f = handle.path, handle.file
    tag = _attr_str(f.attrs.get("igavox_format"))
    if tag != FORMAT_NAME:
        found = "missing" if tag is None else f"{tag!r}"
        raise FormatError(f"{src}: HDF5 file is not an igavox model (root attribute "
                          f"'igavox_format' is {found}, expected '{FORMAT_NAME}')")
    try:
        version = int(np.asarray(f.attrs.get("format_version")).reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise FormatError(f"{src}: root attribute 'format_version' is missing or "
                          "not an integer") from None
    if not 1 <= version <= FORMAT_VERSION:
        raise FormatError(f"{src}: format version {version} is not supported (this "
                          f"igavox reads versions 1 to {FORMAT_VERSION})")
    patches = _read_patches(f, src)
    n_cp = sum(p.n_control_points for p in patches)
    ds = _dataset(f, "control_points", src)
    if ds.ndim != 3 or ds.shape[1:] != (n_cp, 3):
        raise FormatError(f"{src}: dataset 'control_points' has shape {ds.shape}, "
                          f"expected (T, {n_cp}, 3) from the patches")
    n_frames = ds.shape[0]
    times = _dataset(f, "times", src)
    if times.shape != (n_frames,):
        raise FormatError(f"{src}: dataset 'times' has shape {times.shape}, expected "
                          f"({n_frames},) for {n_frames} frames")
    flds = _read_fields(handle, f, src, n_frames, n_cp, patches, only)
    try:
        metadata = json.loads(_attr_str(f.attrs.get("metadata")) or "{}")
    except ValueError:
        metadata = None
    if not isinstance(metadata, dict):
        raise FormatError(f"{src}: root attribute 'metadata' is not JSON text of an object")
    original = _attr_str(f.attrs.get("source"))
    if original is not None:
        metadata.setdefault("original_source", original)
    # the files behind this model are now this one (the input checksum hashes them)
    if "files" in metadata:
        metadata.setdefault("original_files", metadata.pop("files"))
    metadata["files"] = [os.path.abspath(src)]
    return Model(patches=patches, control_points=H5Frames(handle, ds.name, ds.shape),
                 times=np.asarray(times[()], dtype=np.float64), fields=flds, source=src,
                 metadata=metadata)


def _read_patches(f, src: str) -> list[Patch]:
    group = f.get("patches")
    if not isinstance(group, h5py.Group):
        raise FormatError(f"{src}: missing group 'patches'")
    keys = set(group.keys())
    if not keys:
        raise FormatError(f"{src}: group 'patches' is empty, a model needs a patch")
    patches = []
    for i in range(len(keys)):
        loc = where(src, patch=i)
        g = group.get(f"{i:04d}")
        if not isinstance(g, h5py.Group):
            raise FormatError(f"{loc}: missing group 'patches/{i:04d}' (the patch groups "
                              f"must be numbered 0000 to {len(keys) - 1:04d})")
        deg = np.asarray(g.attrs.get("degrees", []))
        if deg.shape != (3,) or deg.dtype.kind not in "iu":
            raise FormatError(f"{loc}: attribute 'degrees' is missing or not 3 integers")
        knots = []
        for a in "uvw":
            k = _dataset(g, f"knot_{a}", loc)
            if k.ndim != 1:
                raise FormatError(f"{loc}: dataset 'knot_{a}' has shape {k.shape}, "
                                  "expected 1-D")
            knots.append(np.asarray(k[()], dtype=np.float64))
        p = Patch(degrees=tuple(int(d) for d in deg), knots=tuple(knots),
                  name=_attr_str(g.attrs.get("name")) or "")
        if "weights" in g:
            w = _dataset(g, "weights", loc)
            if w.shape != p.shape:
                raise FormatError(f"{loc}: dataset 'weights' has shape {w.shape}, "
                                  f"expected {p.shape} from the knot vectors")
            p = Patch(degrees=p.degrees, knots=p.knots, name=p.name,
                      weights=np.asarray(w[()], dtype=np.float64))
        patches.append(p)
    return patches


def _read_fields(handle, f, src, n_frames, n_cp, patches, only) -> list[Field]:
    group = f.get("fields")
    if group is None:
        group = {}
    elif not isinstance(group, h5py.Group):
        raise FormatError(f"{src}: 'fields' is not a group")
    by_name = {}
    for key in group:
        ds = _dataset(group, key, f"{src}: fields")
        by_name[_attr_str(ds.attrs.get("name")) or key] = ds
    if only is not None:
        missing = [n for n in only if n not in by_name]
        if missing:
            raise FormatError(f"{src}: no field {missing[0]!r}; the file has "
                              f"{sorted(by_name)}")
        by_name = {n: by_name[n] for n in only}
    out, n_el = [], None
    for name, ds in by_name.items():
        loc = where(src, field=name)
        kind = _attr_str(ds.attrs.get("kind"))
        location = _attr_str(ds.attrs.get("location"))
        if kind not in FIELD_KINDS:
            raise FormatError(f"{loc}: attribute 'kind' is {kind!r}, expected one of "
                              f"{sorted(FIELD_KINDS)}")
        if location not in FIELD_LOCATIONS:
            raise FormatError(f"{loc}: attribute 'location' is {location!r}, expected "
                              f"one of {list(FIELD_LOCATIONS)}")
        gp = None
        if location == "control_points":
            expect = (n_frames, n_cp, FIELD_KINDS[kind])
        else:
            gp = []
            for a in "uvw":
                g = ds.attrs.get(f"gauss_{a}")
                if g is None or np.ndim(g) != 1 or np.asarray(g).dtype.kind not in "fiu":
                    raise FormatError(f"{loc}: attribute 'gauss_{a}' is missing or not "
                                      "a 1-D array of numbers")
                gp.append(np.asarray(g, dtype=np.float64))
            gp = tuple(gp)
            if n_el is None:                     # element counts need valid knots
                for i, p in enumerate(patches):
                    _validate_patch(p, where(src, patch=i))
                n_el = sum(p.n_elements for p in patches)
            expect = (n_frames, n_el, int(np.prod([len(g) for g in gp])),
                      FIELD_KINDS[kind])
        if ds.shape != expect:
            raise FormatError(f"{loc}: dataset has shape {ds.shape}, expected {expect}")
        out.append(Field(name=name, kind=kind, location=location,
                         values=H5Frames(handle, ds.name, ds.shape),
                         units=_attr_str(ds.attrs.get("units")) or "", gauss_points=gp))
    return out


def close(model: Model) -> None:
    """Close the HDF5 file behind a model returned by :func:`read` (no-op otherwise)."""
    sources = [model.frames] + [f.values for f in model.fields.values()]
    for s in sources:
        if isinstance(s, H5Frames):
            s.close()


@contextlib.contextmanager
def opened(path, **options) -> Iterator[Model]:
    """``with opened("m.igv") as model:`` reads the model and closes it on exit."""
    model = read(path, **options)
    try:
        yield model
    finally:
        close(model)


def sniff(path, head: bytes) -> bool:
    """True when ``path`` is an HDF5 file whose root says ``igavox_format``."""
    if not head.startswith(SIGNATURE):
        return False
    try:
        with h5py.File(os.fspath(path), "r") as f:
            return _attr_str(f.attrs.get("igavox_format")) == FORMAT_NAME
    except Exception:
        return False


# ------------------------------------------------------------------- writing
@contextlib.contextmanager
def _writing(path: str):
    try:
        yield
    except OSError as exc:
        raise _write_error(path, exc) from None


def _chunks(shape: tuple[int, ...]) -> tuple[int, ...]:
    row = 8 * int(np.prod(shape[2:], dtype=np.int64))
    rows = max(1, min(shape[1], _MAX_CHUNK_BYTES // max(row, 1)))
    return (1, rows) + tuple(shape[2:])


def _key(name: str) -> str:
    """HDF5 link name of a field: ``%``, ``/`` and a lone ``.`` percent-encoded."""
    key = name.replace("%", "%25").replace("/", "%2F")
    return "%2E" if key == "." else key


def write(model: Model, path, *, compression: str | None = None) -> None:
    """Write a model as a native igavox HDF5 file, one frame at a time.

    Parameters
    ----------
    model : Model
        Any model, lazy ones included: frames are read with
        ``model.check_frame(t)`` and ``field.frame(t)`` and written at once, so
        at most one frame is held in memory.
    path : str or path-like
        Target file; replaced only once the new file is complete.
    compression : {None, "gzip", "lzf"}
        HDF5 filter for the frame datasets (with the shuffle filter).

    Raises
    ------
    FormatError
        Unknown compression, metadata that is not JSON, or an I/O error.
    ModelError
        A frame with NaN or inf, or with the wrong shape (named in the message).

    Notes
    -----
    The data go to a temporary beside ``path`` (:func:`igavox.output.atomic_output`),
    renamed to ``path`` at the end and removed on any error, so an interrupted
    write leaves ``path`` as it was.
    """
    path = os.fspath(path)
    if compression not in COMPRESSIONS:
        raise FormatError(f"{path}: unknown compression {compression!r}; choose one of "
                          f"{list(COMPRESSIONS)}")
    if os.path.isdir(path):
        raise FormatError(f"{path}: is a directory")
    meta = {k: v for k, v in model.metadata.items() if not str(k).startswith("_")}
    try:
        meta_json = json.dumps(meta, default=_json_default, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise FormatError(f"{path}: model metadata cannot be stored as JSON "
                          f"({exc})") from None
    if "" in model.fields:
        raise FormatError(f"{path}: a field has an empty name")
    with atomic_output(path) as tmp:
        guard = GuardedFile(tmp)
        try:
            f = h5py.File(guard, "w")
            try:
                _write(f, model, path, compression, meta_json, guard)
            finally:
                f.close()          # cannot fail: the guard swallows write errors
            guard.check(path)
        finally:
            guard.close()


def _write(f, model: Model, path: str, compression, meta_json: str, guard) -> None:
    from ..version import __version__
    opts = {"compression": compression, "shuffle": compression is not None,
            "fletcher32": True}
    n_t, n_cp = model.n_frames, model.n_control_points
    with _writing(path):
        f.attrs["igavox_format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["igavox_version"] = __version__
            # a file name that is not UTF-8 carries surrogate escapes: HDF5 strings cannot
        f.attrs["source"] = str(model.source).encode("utf-8", "surrogateescape").decode(
            "utf-8", "backslashreplace")
        f.attrs["metadata"] = meta_json
        pg = f.create_group("patches")
        for i, p in enumerate(model.patches):
            g = pg.create_group(f"{i:04d}")
            g.attrs["degrees"] = np.asarray(p.degrees, dtype=np.int64)
            g.attrs["name"] = p.name
            for a, k in zip("uvw", p.knots):
                g.create_dataset(f"knot_{a}", data=np.asarray(k, dtype=np.float64))
            if p.weights is not None:
                g.create_dataset("weights", data=np.asarray(
                    p.weights, dtype=np.float64).reshape(p.shape))
        f.create_dataset("times", data=np.asarray(model.times, dtype=np.float64))
        shape = (n_t, n_cp, 3)
        cps = f.create_dataset("control_points", shape=shape, dtype="f8",
                               chunks=_chunks(shape), **opts)
        fg = f.create_group("fields", track_order=True)
        targets = []
        for fld in model.fields.values():
            c = fld.n_components
            if fld.location == "control_points":
                shape = (n_t, n_cp, c)
            else:
                n_g = int(np.prod([len(g) for g in fld.gauss_points]))
                shape = (n_t, model.n_elements, n_g, c)
            ds = fg.create_dataset(_key(fld.name), shape=shape, dtype="f8",
                                   chunks=_chunks(shape), **opts)
            for attr, value in (("name", fld.name), ("kind", fld.kind),
                                ("location", fld.location), ("units", fld.units)):
                ds.attrs[attr] = value
            if fld.gauss_points is not None:
                for a, g in zip("uvw", fld.gauss_points):
                    ds.attrs[f"gauss_{a}"] = np.asarray(g, dtype=np.float64)
            targets.append((fld, ds, shape[1:]))
    guard.check(path)
    for t in range(n_t):          # frame-major: friendly to file-per-frame sources
        guard.check(path)         # a full disk stops at the next frame, not the last
        pts = model.check_frame(t)
        with _writing(path):
            cps[t] = pts
        for fld, ds, expect in targets:
            a = fld.frame(t)
            loc = where(model.source, frame=t, field=fld.name)
            if a.shape != expect:
                raise ModelError(f"{loc}: values have shape {a.shape}, expected {expect}")
            if not np.all(np.isfinite(a)):
                raise ModelError(f"{loc}: values contain NaN or inf")
            with _writing(path):
                ds[t] = a
