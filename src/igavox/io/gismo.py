"""G+Smo XML volumes: reader (single files and time series) and writer.

A G+Smo file has an ``<xml>`` root holding ``<Geometry>`` elements of type
``TensorBSpline3`` or ``TensorNurbs3`` and optionally a ``<MultiPatch>`` that
lists the patches by id (``<patches type="id_range">a b</patches>`` or an
explicit id list).  Control points (``<coefs>``) are Euclidean with u running
fastest, then v, then w; NURBS weights sit in the ``TensorNurbsBasis3``.
Numbers are ASCII or base64 (``format="B64Float64"``).  Interfaces, boundary
conditions and other elements are ignored: topology is derived from geometry.

A list of files is a time series, one frame per file, read lazily by
:class:`GismoFrames`.  Field files (``fields=``) hold the same bases with
``geoDim`` 1 (scalar), 3 (vector) or 6 (symmetric tensor, Voigt order
xx, yy, zz, yz, xz, xy).  See ``docs/formats.md``, section "G+Smo XML".
"""

from __future__ import annotations

import base64
import binascii
import operator
import os
import re
import xml.etree.ElementTree as ET

import numpy as np

from ..errors import FormatError, ModelError, where
from ..model import Field, Model, Patch, _validate_patch

__all__ = ["read", "write", "sniff", "read_file", "GismoFrames", "coefs_to_grid"]

_DECL = re.compile(r"<\?xml\s[^>]*\?>")
_ENCODING = re.compile(rb"<\?xml\s[^>]*encoding\s*=\s*[\"']([A-Za-z0-9._-]+)")
_ROOT = re.compile(rb"<xml[\s>]")
_GEOTYPE = re.compile(r"(Tensor)?(BSpline|Nurbs)(\d?)")
_B64 = {"B64Float64": "<f8", "B64Float32": "<f4", "B64Int64": "<i8", "B64Int32": "<i4"}
_KIND_BY_DIM = {1: "scalar", 3: "vector", 6: "tensor"}
_GEOMETRY_DIMS = (3,)
_FIELD_DIMS = (1, 3, 6)


def sniff(path, head: bytes) -> bool:
    """True when ``head`` (the first bytes of a file) looks like G+Smo XML."""
    return bool(_ROOT.search(head)) and (b"<Geometry" in head or b"<MultiPatch" in head)


def coefs_to_grid(coefs, shape) -> np.ndarray:
    """G+Smo coefs (u fastest, then v, then w) ``(nu*nv*nw, C)`` to ``(nu, nv, nw, C)``."""
    nu, nv, nw = shape
    return np.asarray(coefs, dtype=np.float64).reshape(nw, nv, nu, -1).transpose(2, 1, 0, 3)


# ------------------------------------------------------------------ parsing
def _parse_xml(path: str) -> ET.Element:
    """Parse a file to its ``<xml>`` root, tolerating a comment before ``<?xml?>``."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    m = _ENCODING.search(data[:1024])
    try:
        text = data.decode(m.group(1).decode("ascii") if m else "utf-8")
    except (UnicodeDecodeError, LookupError) as exc:
        raise FormatError(f"{path}: not XML: cannot decode the text ({exc})") from None
    # the declaration must come first for a strict parser; some files put a
    # comment before it, so drop it (the encoding is already applied)
    text = _DECL.sub("", text, count=1)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise FormatError(f"{path}: not well-formed XML ({exc})"
                          + _patch_at(text, getattr(exc, "position", None))) from None
    if root.tag != "xml":
        raise FormatError(f"{path}: root element is <{root.tag}>, expected the G+Smo "
                          "root <xml>")
    return root


def _patch_at(text: str, position: tuple[int, int] | None) -> str:
    """Name the patch (file order) whose ``<Geometry>`` holds a parse error."""
    if not position:
        return ""
    line, col = position
    lines = text.splitlines(keepends=True)
    head = text[:sum(len(s) for s in lines[:line - 1]) + col]
    k = len(re.findall(r"<Geometry[\s>]", head)) - 1
    if k < 0 or head.rfind("</Geometry>") > head.rfind("<Geometry"):
        return ""
    return f" in patch {k}"


def _ints(text: str | None, loc: str, what: str) -> list[int]:
    try:
        return [int(t) for t in (text or "").split()]
    except ValueError:
        raise FormatError(f"{loc}: {what}: expected integers, got "
                          f"{(text or '').strip()[:60]!r}") from None


def _select(root: ET.Element, path: str) -> list[tuple[str, ET.Element]]:
    """The patch elements in file order: the first MultiPatch's, else every Geometry."""
    top = [e for e in root if e.tag == "Geometry"]
    mp = root.find("MultiPatch")
    if mp is None:
        if not top:
            raise FormatError(f"{path}: no <Geometry> or <MultiPatch> element found")
        return [(e.get("id", ""), e) for e in top]
    # the MultiPatch parDim attribute is not trusted (gsElasticity's
    # paraboloid_volume says 2 for a volume); the Geometry types decide
    inline = mp.findall("Geometry")
    if inline:
        return [(e.get("id", ""), e) for e in inline]
    pe = mp.find("patches")
    if pe is None:
        raise FormatError(f"{path}: <MultiPatch> has no <patches> list")
    ids = _ints(pe.text, path, "<MultiPatch> <patches>")
    if pe.get("type", "id_index") == "id_range":
        if len(ids) != 2:
            raise FormatError(f"{path}: <patches type=\"id_range\"> needs two ids "
                              f"(first last), got {len(ids)}")
        ids = list(range(ids[0], ids[1] + 1))
    if not ids:
        raise FormatError(f"{path}: <MultiPatch> lists no patches")
    by_id: dict[int, ET.Element] = {}
    for e in top:
        try:
            by_id.setdefault(int(e.get("id", "")), e)
        except ValueError:
            pass
    missing = [i for i in ids if i not in by_id]
    if missing:
        raise FormatError(f"{path}: <MultiPatch> refers to patch id {missing[0]} but "
                          f"there is no <Geometry id=\"{missing[0]}\">")
    return [(str(i), by_id[i]) for i in ids]


def _numbers(el: ET.Element, loc: str, what: str) -> np.ndarray:
    """The numbers of an element, ASCII or base64: (n,) float64."""
    fmt = el.get("format", "ASCII")
    text = el.text or ""
    if fmt.upper() == "ASCII":
        tokens = text.split()
        try:
            return np.array(tokens, dtype=np.float64)
        except ValueError:
            for k, tok in enumerate(tokens):
                try:
                    float(tok)
                except ValueError:
                    raise FormatError(f"{loc}: {what}: value {k} ({tok[:40]!r}) is not "
                                      "a number") from None
            raise FormatError(f"{loc}: {what}: not numeric") from None
    if fmt not in _B64:
        raise FormatError(f"{loc}: {what}: unknown data format {fmt!r} (known: ASCII, "
                          + ", ".join(_B64) + ")")
    try:
        raw = base64.b64decode("".join(text.split()), validate=True)
    except (binascii.Error, ValueError) as exc:
        raise FormatError(f"{loc}: {what}: bad base64 data ({exc})") from None
    dt = np.dtype(_B64[fmt])
    if len(raw) % dt.itemsize:
        raise FormatError(f"{loc}: {what}: {len(raw)} bytes of {fmt} data is not a "
                          f"multiple of {dt.itemsize}")
    return np.frombuffer(raw, dtype=dt).astype(np.float64)


def _child(el: ET.Element | None, tag: str, loc: str, what: str) -> ET.Element:
    c = None if el is None else el.find(tag)
    if c is None:
        raise FormatError(f"{loc}: {what} has no <{tag}>")
    return c


def _parse_patch(el: ET.Element, gid: str, path: str, i: int, dims) -> tuple[Patch, np.ndarray]:
    """One ``<Geometry>``: its validated Patch and coefs (N, C) in model order."""
    loc = where(path, patch=i)
    gtype = el.get("type", "")
    m = _GEOTYPE.fullmatch(gtype)
    if m and gtype not in ("TensorBSpline3", "TensorNurbs3"):
        d = int(m.group(3) or 1)
        raise FormatError(f"{loc}: <Geometry type=\"{gtype}\"> is a {d}-D geometry; "
                          "igavox reads only 3-D volumes (TensorBSpline3, TensorNurbs3)")
    if not m:
        raise FormatError(f"{loc}: unknown Geometry type {gtype!r}; expected "
                          "TensorBSpline3 or TensorNurbs3")
    rational = gtype == "TensorNurbs3"
    basis = _child(el, "Basis", loc, "<Geometry>")
    wel = None
    if rational:
        wel = _child(basis, "weights", loc, "NURBS basis")
        basis = _child(basis, "Basis", loc, "NURBS basis")
    if basis.get("type") != "TensorBSplineBasis3":
        raise FormatError(f"{loc}: basis type {basis.get('type')!r}, expected "
                          "TensorBSplineBasis3")
    dirs = basis.findall("Basis")
    if len(dirs) != 3:
        raise FormatError(f"{loc}: TensorBSplineBasis3 has {len(dirs)} <Basis> "
                          "children, expected 3 (u, v, w)")
    # like G+Smo, take u, v, w in order of appearance: the index attribute is
    # not trusted (gsElasticity's paraboloid_volume says 0, 1, 1)
    if el.find("transform") is not None:
        raise FormatError(f"{loc}: <transform> inside <Geometry> is not supported")
    degrees, knots = [], []
    for d, b in enumerate(dirs):
        kv = _child(b, "KnotVector", loc, f"basis in {'uvw'[d]}")
        if kv.get("degree") is None:
            raise FormatError(f"{loc}: knot vector in {'uvw'[d]} has no degree attribute")
        try:
            degrees.append(int(kv.get("degree")))
        except ValueError:
            raise FormatError(f"{loc}: knot vector in {'uvw'[d]}: degree "
                              f"{kv.get('degree')!r} is not an integer") from None
        knots.append(_numbers(kv, loc, f"knot vector in {'uvw'[d]}"))
    patch = Patch(degrees=tuple(degrees), knots=tuple(knots), name=f"id {gid}" if gid else "")
    _validate_patch(patch, loc)
    nu, nv, nw = patch.shape
    n = nu * nv * nw
    cel = _child(el, "coefs", loc, "<Geometry>")
    vals = _numbers(cel, loc, "coefs")
    try:
        dim = int(cel.get("geoDim")) if cel.get("geoDim") else vals.size // max(n, 1)
    except ValueError:
        raise FormatError(f"{loc}: coefs geoDim {cel.get('geoDim')!r} is not an integer") from None
    if dim not in dims:
        raise FormatError(f"{loc}: coefs geoDim {dim}; expected "
                          + (" or ".join(map(str, dims))) +
                          (" (x, y, z of a volume in 3-D space)" if dims == _GEOMETRY_DIMS
                           else " (scalar, vector, symmetric tensor)"))
    if vals.size != n * dim:
        raise FormatError(f"{loc}: coefs: {vals.size} values, expected {n * dim} "
                          f"({nu} x {nv} x {nw} control points from the knot vectors, "
                          f"geoDim {dim})")
    bad = ~np.isfinite(vals.reshape(n, dim)).all(axis=1)
    if bad.any():
        raise FormatError(f"{loc}: coefs: row {int(np.argmax(bad))} (control point "
                          f"{int(np.argmax(bad))} in file order) is NaN or inf")
    values = coefs_to_grid(vals.reshape(n, dim), (nu, nv, nw)).reshape(n, dim)
    if rational:
        w = _numbers(wel, loc, "weights")
        if w.size != n:
            raise FormatError(f"{loc}: weights: {w.size} values, expected {n} (one per "
                              "control point)")
        patch = Patch(degrees=patch.degrees, knots=patch.knots, name=patch.name,
                      weights=coefs_to_grid(w, (nu, nv, nw))[..., 0].copy())
        _validate_patch(patch, loc)
    return patch, values


def read_file(path, dims=_GEOMETRY_DIMS) -> tuple[list[Patch], np.ndarray, list[str]]:
    """Parse one G+Smo file.

    Parameters
    ----------
    path : str
    dims : tuple of int
        Accepted ``geoDim`` values of the coefs.

    Returns
    -------
    patches : list of Patch
    values : (N, C) float64
        Coefs of all patches in model order (see :mod:`igavox.model`).
    ids : list of str
        G+Smo ids of the patches ("" where absent).
    """
    path = os.fspath(path)
    sel = _select(_parse_xml(path), path)
    patches, values = [], []
    for i, (gid, el) in enumerate(sel):
        p, v = _parse_patch(el, gid, path, i, dims)
        patches.append(p)
        values.append(v)
    if len({v.shape[1] for v in values}) != 1:
        raise FormatError(f"{path}: patches have different coefs geoDim "
                          f"({sorted({v.shape[1] for v in values})})")
    return patches, np.concatenate(values), [g for g, _ in sel]


def _check_topology(path: str, patches, ref, against: str, label: str = "") -> None:
    pre = f"{path}: {label}" if label else path
    if len(patches) != len(ref):
        raise FormatError(f"{pre}: {len(patches)} patches, {against} has {len(ref)}")
    what = "topology differs from" if not label else "basis differs from"
    for i, (p, q) in enumerate(zip(patches, ref)):
        diff = None
        if p.degrees != q.degrees:
            diff = f"degrees {p.degrees} vs {q.degrees}"
        else:
            for d in range(3):
                if not np.array_equal(p.knots[d], q.knots[d]):
                    diff = f"knots in {'uvw'[d]}"
                    break
        if diff is None and (p.weights is None) != (q.weights is None):
            diff = "B-spline vs NURBS"
        if diff is None and p.weights is not None and not np.array_equal(p.weights, q.weights):
            diff = "weights"
        if diff:
            raise FormatError(f"{pre}: patch {i}: {what} {against} ({diff})")


class GismoFrames:
    """Lazy per-file frames: ``len(src)`` files, ``src[t]`` parses file ``t``.

    The last parsed frame is cached.  Every file is checked against the
    reference topology (degrees, knots, weights) when it is parsed.

    Parameters
    ----------
    paths : sequence of str
        One G+Smo file per frame.
    patches : sequence of Patch
        Reference topology (the first geometry frame).
    n_components : int
        Expected coefs geoDim ``C``.
    field : str, optional
        Field name; empty for the geometry.
    first : (N, C) float64, optional
        Already parsed values of file 0.

    Notes
    -----
    ``src[t]`` returns a read-only (N, C) float64 array (the cache).
    """

    def __init__(self, paths, patches, n_components: int, *, field: str = "", first=None):
        self.paths = [os.fspath(p) for p in paths]
        self.patches = tuple(patches)
        self.n_components = int(n_components)
        self.field = field
        self._cache: tuple[int, np.ndarray] | None = None
        if first is not None:
            self._cache = (0, self._freeze(first))

    @staticmethod
    def _freeze(a: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(a, dtype=np.float64)
        a.flags.writeable = False
        return a

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, t) -> np.ndarray:
        t = operator.index(t)
        if t < 0:
            t += len(self.paths)
        if not 0 <= t < len(self.paths):
            raise IndexError(f"frame {t} out of range ({len(self.paths)} files)")
        if self._cache is not None and self._cache[0] == t:
            return self._cache[1]
        path = self.paths[t]
        patches, values, _ = read_file(path, _FIELD_DIMS if self.field else _GEOMETRY_DIMS)
        label = f"field {self.field!r}" if self.field else ""
        _check_topology(path, patches, self.patches,
                        "the geometry" if self.field else "the first frame", label)
        if values.shape[1] != self.n_components:
            raise FormatError(f"{path}: {label}: coefs geoDim {values.shape[1]}, the "
                              f"first file of this field has {self.n_components}")
        self._cache = (t, self._freeze(values))
        return self._cache[1]

    def __repr__(self) -> str:
        return f"GismoFrames({len(self)} files, {self.paths[0]!r}, ...)"


def _paths(spec, what: str) -> list[str]:
    from . import resolve_paths
    paths = resolve_paths(spec)
    if not paths:
        raise FormatError(f"{what}: empty list of files")
    return paths


def read(path, *, times=None, fields=None, field_units=None, validate: bool = True) -> Model:
    """Read a G+Smo XML file, or a time series of them (one file per frame).

    Parameters
    ----------
    path : str, path-like, glob pattern or list of them
        A list (or pattern) is a time series; degrees, knots and weights must
        be identical in every file.  Files are parsed lazily on frame access.
    times : (T,) float64, optional
        Frame times; ``0, 1, ..., T-1`` by default.
    fields : dict of name -> path, pattern or list of paths, optional
        Field files on the same bases, one per frame; coefs geoDim 1, 3 or 6
        gives a scalar, vector or symmetric tensor (Voigt xx yy zz yz xz xy).
    field_units : dict of name -> str, optional
    validate : bool
        Passed to :class:`~igavox.model.Model`.

    Returns
    -------
    Model
        Control points ``(T, N, 3)`` as a :class:`GismoFrames` source;
        ``metadata = {"format": "gismo", "files": [...], ...}``.

    Raises
    ------
    FormatError, ModelError
        Messages start with the file path and name the patch (file order).
    """
    paths = _paths(path, str(path))
    patches, first, ids = read_file(paths[0])
    frames = GismoFrames(paths, patches, 3, first=first)
    units = dict(field_units or {})
    fields = dict(fields or {})
    for name in units:
        if name not in fields:
            raise FormatError(f"{paths[0]}: field_units names {name!r}, which is not in "
                              f"fields ({sorted(fields)})")
    flist, ffiles = [], {}
    for name, spec in fields.items():
        fpaths = _paths(spec, f"field {name!r}")
        if len(fpaths) != len(paths):
            raise FormatError(f"{fpaths[0]}: field {name!r}: {len(fpaths)} files for "
                              f"{len(paths)} geometry frames")
        fp, fv, _ = read_file(fpaths[0], _FIELD_DIMS)
        _check_topology(fpaths[0], fp, patches, "the geometry", f"field {name!r}")
        src = GismoFrames(fpaths, patches, fv.shape[1], field=name, first=fv)
        flist.append(Field(name=name, kind=_KIND_BY_DIM[fv.shape[1]],
                           location="control_points", values=src,
                           units=str(units.get(name, ""))))
        ffiles[name] = fpaths
    source = paths[0] if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1} more frames)"
    return Model(patches=patches, control_points=frames, times=times, fields=flist,
                 source=source, validate=validate,
                 metadata={"format": "gismo", "files": paths, "patch_ids": ids,
                           "field_files": ffiles})


# ------------------------------------------------------------------ writing
def _fmt(a: np.ndarray, encoding: str, per_line: int) -> str:
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if encoding == "B64Float64":
        return base64.b64encode(a.astype("<f8").tobytes()).decode("ascii")
    rows = [" ".join(map(repr, a[s:s + per_line].tolist())) for s in range(0, a.size, per_line)]
    return "\n".join(rows)


def write(model: Model, path, frame: int = 0, *, field: str | None = None,
          encoding: str = "ASCII") -> None:
    """Write one frame (geometry, or one control-point field) as G+Smo XML.

    Parameters
    ----------
    model : Model
    path : str or path-like
    frame : int
    field : str, optional
        Write this field's coefficients (geoDim 1, 3 or 6) on the geometry
        bases instead of the control points.
    encoding : {"ASCII", "B64Float64"}
    """
    path = os.fspath(path)
    if encoding not in ("ASCII", "B64Float64"):
        raise FormatError(f"{path}: unknown encoding {encoding!r} (ASCII, B64Float64)")
    if field is None:
        vals = model.control_points(frame)
    else:
        f = model.fields.get(field)
        if f is None or f.location != "control_points":
            raise ModelError(f"{path}: field {field!r} is not a control-point field of "
                             f"the model (fields: {sorted(model.fields)})")
        vals = f.frame(frame)
    enc = "" if encoding == "ASCII" else f' format="{encoding}"'
    out = ['<?xml version="1.0" encoding="UTF-8"?>', "<xml>", " <!-- written by igavox -->"]
    for i, p in enumerate(model.patches):
        c = model.patch_points(vals, i).transpose(2, 1, 0, 3)  # w, v, u: u fastest
        kvs = "".join(f'  <Basis type="BSplineBasis" index="{d}"><KnotVector '
                      f'degree="{p.degrees[d]}"{enc}>{_fmt(p.knots[d], encoding, 10**9)}'
                      "</KnotVector></Basis>\n" for d in range(3))
        basis = f'  <Basis type="TensorBSplineBasis3">\n{kvs}  </Basis>\n'
        if p.weights is not None:
            w = np.asarray(p.weights).transpose(2, 1, 0)
            basis = (f'  <Basis type="TensorNurbsBasis3">\n{basis}  <weights{enc}>'
                     f'{_fmt(w, encoding, 8)}</weights>\n  </Basis>\n')
        gtype = "TensorNurbs3" if p.weights is not None else "TensorBSpline3"
        out.append(f' <Geometry type="{gtype}" id="{i}">\n{basis}  <coefs geoDim='
                   f'"{c.shape[-1]}"{enc}>{_fmt(c, encoding, c.shape[-1])}</coefs>\n'
                   " </Geometry>")
    out.append(f' <MultiPatch parDim="3" id="{model.n_patches}">\n  <patches '
               f'type="id_range">0 {model.n_patches - 1}</patches>\n </MultiPatch>')
    out.append("</xml>\n")
    try:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write("\n".join(out))
    except OSError as exc:
        raise FormatError(f"{path}: cannot write ({exc.strerror or exc})") from None
