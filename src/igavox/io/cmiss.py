"""CMISS EX files (OpenCMISS, Zinc, scaffoldmaker, Cardiac Atlas) through cmlibs.zinc.

EX version 1 (``.exnode`` + ``.exelem``), 2 (``.ex2``) and 3 (``.exf``) are
read by Zinc itself, the format's reference implementation (optional extra
``pip install igavox[cmiss]``), so node versions, scale factors, general
linear maps, collapsed elements and mixed bases are interpreted exactly as
OpenCMISS does.  igavox never parses the element templates: every 3-D element
is *sampled* through ``Fieldcache.setMeshLocation`` + ``Field.evaluateReal``
on a 4x4x4 lattice of element coordinates and the samples are interpolated
by a tricubic Bézier volume (:mod:`igavox.io.cmiss_convert`).  Every Zinc
basis is polynomial of degree <= 3 per direction, so this is exact; it is
checked against Zinc at extra points per element.

* Rectangular Cartesian geometry: one tricubic Bézier patch per element
  (degree ``degree`` in all three directions, also for linear Lagrange
  directions, so fields and geometry share one basis), exact to rounding.
* Curvilinear geometry (prolate / oblate spheroidal, cylindrical, spherical
  polar): the exact cubic form in the curvilinear coordinates is composed
  with the conversion to Cartesian and approximated by Bézier volumes of
  degree >= 3, raising the degree or splitting every element into C0 spans
  until the deviation on a dense lattice is below ``tolerance`` x element
  size.  The measured deviation is in ``metadata``.
* Simplex elements (wedges, tetrahedra) become hexahedral patches with a
  collapsed face or edge; they and elements with repeated nodes or collapsed
  edges are listed in ``metadata["degenerate_elements"]``.
* Time: a list of node files sharing element files (one frame per file, times
  from the numbers in the file names), EX v3 ``Time sequence`` blocks (one
  frame per time), or a second geometric field as the deformed frame.
"""

from __future__ import annotations

import os
import re
from types import SimpleNamespace

import numpy as np

from ..builder import bezier_knots, from_arrays
from ..errors import FormatError
from . import cmiss_convert as cc
from .cmiss_series import check_series as _check_series

__all__ = ["read", "sniff", "INSTALL_HINT"]

INSTALL_HINT = "pip install igavox[cmiss]"
_HEAD = re.compile(r"\s*(EX Version:|Region:|Group name:|Shape\.|#Fields=|!#)")
_DEFORMED_NAMES = ("dependent", "deformed", "deformed_coordinates", "deformed coordinates")


def sniff(path, head: bytes) -> bool:
    """True when ``head`` starts like an EX file (any version)."""
    text = head.decode("latin-1", "replace").lstrip()
    return bool(_HEAD.match(text))


def _zinc(label: str) -> SimpleNamespace:
    try:
        from cmlibs.zinc.context import Context
        from cmlibs.zinc.element import Element, Elementbasis
        from cmlibs.zinc.field import Field
        from cmlibs.zinc.status import OK
    except ImportError:
        raise FormatError(f"{label}: reading CMISS EX files needs cmlibs.zinc, which is not "
                          f"installed; install it with: {INSTALL_HINT}") from None
    return SimpleNamespace(Context=Context, Element=Element, Elementbasis=Elementbasis,
                           Field=Field, OK=OK)


def _one_line(text: str, limit: int = 240) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --------------------------------------------------------------------- files
def _siblings(path: str, ext: str) -> list[str]:
    d = os.path.dirname(path) or "."
    return sorted((os.path.join(d, f) for f in os.listdir(d) if f.lower().endswith(ext)),
                  key=cc.natural_key)


def _plan(path, elements) -> tuple[list[str], list[str]]:
    """Split the input into per-frame node files and shared element files."""
    paths = [os.fspath(p) for p in path] if isinstance(path, (list, tuple)) else [os.fspath(path)]
    if not paths:
        raise FormatError("cmiss: no file given")
    for p in paths:
        if not os.path.isfile(p):
            raise FormatError(f"{p}: no such file")
    nodes = [p for p in paths if not p.lower().endswith(".exelem")]
    elems = [p for p in paths if p.lower().endswith(".exelem")]
    if elements is not None:
        elems += [os.fspath(e) for e in ([elements] if isinstance(elements, (str, os.PathLike))
                                         else elements)]
    if not nodes:  # element file(s) alone: the node file of the same name, or all of them
        same = os.path.splitext(elems[0])[0] + ".exnode"
        nodes = [same] if os.path.isfile(same) else _siblings(elems[0], ".exnode")
        if not nodes:
            raise FormatError(f"{elems[0]}: no .exnode file next to this element file")
    elif not elems and all(p.lower().endswith(".exnode") for p in nodes):
        same = os.path.splitext(nodes[0])[0] + ".exelem"
        cand = [same] if os.path.isfile(same) else _siblings(nodes[0], ".exelem")
        if len(cand) > 1:
            raise FormatError(f"{nodes[0]}: several .exelem files in this folder "
                              f"({', '.join(os.path.basename(c) for c in cand)}); pass "
                              "elements=... to choose one")
        elems = cand
    for p in elems:
        if not os.path.isfile(p):
            raise FormatError(f"{p}: no such file")
    return nodes, elems


def _file_times(nodes: list[str], times) -> tuple[list[str], list[float]]:
    """Frame order and times of a node file series (see :func:`cc.series_times`)."""
    try:
        order, t = cc.series_times([os.path.basename(p) for p in nodes], times)
    except ValueError as exc:
        raise FormatError(f"{nodes[0]}: {exc}") from None
    return [nodes[i] for i in order], t


def _read_region(z, nodes, elems, times, label):
    ctx = z.Context("igavox")
    logger = ctx.getLogger()
    root = ctx.getDefaultRegion()
    sir = root.createStreaminformationRegion()
    frame_times = None
    if len(nodes) > 1:
        nodes, frame_times = _file_times(nodes, times)
    for i, p in enumerate(nodes):
        res = sir.createStreamresourceFile(p)
        if frame_times is not None:
            sir.setResourceAttributeReal(res, sir.ATTRIBUTE_TIME, frame_times[i])
    for p in elems:
        sir.createStreamresourceFile(p)
    if root.read(sir) != z.OK:
        raise FormatError(_diagnose(z, nodes + elems, logger))
    return ctx, root, frame_times, nodes


def _diagnose(z, files, logger) -> str:
    """One line naming the first file that makes Zinc fail and Zinc's reason."""
    msgs = [logger.getMessageTextAtIndex(i) for i in range(1, logger.getNumberOfMessages() + 1)
            if logger.getMessageTypeAtIndex(i) == logger.MESSAGE_TYPE_ERROR]
    culprit = files[0]
    if len(files) > 1:  # re-read growing prefixes to find the file that breaks
        for k in range(1, len(files) + 1):
            ctx = z.Context("igavox-diagnose")
            r = ctx.getDefaultRegion()
            s = r.createStreaminformationRegion()
            for p in files[:k]:
                s.createStreamresourceFile(p)
            if r.read(s) != z.OK:
                culprit = files[k - 1]
                lg = ctx.getLogger()
                msgs = [lg.getMessageTextAtIndex(i)
                        for i in range(1, lg.getNumberOfMessages() + 1)] or msgs
                break
    name = os.path.basename(culprit)
    reason = next((m for m in msgs if name in m and "Cannot read file" not in m),
                  msgs[0] if msgs else "")
    reason = reason or "Zinc could not read it (empty, truncated or not EX format)"
    return f"{culprit}: malformed CMISS EX file: {_one_line(reason)}"


# -------------------------------------------------------------------- region
def _find_region(z, root, region, label):
    if region is not None:
        r = root.findSubregionAtPath(region)
        if not r.isValid():
            raise FormatError(f"{label}: no region {region!r} in this file")
        return r
    stack, seen = [root], []
    while stack:
        r = stack.pop(0)
        fm = r.getFieldmodule()
        if fm.findMeshByDimension(3).getSize() > 0:
            return r
        seen += [f"{fm.findMeshByDimension(d).getSize()} {d}-D element(s) in "
                 f"{r.getPath() or '/'}" for d in (2, 1) if fm.findMeshByDimension(d).getSize()]
        c = r.getFirstChild()
        while c.isValid():
            stack.append(c)
            c = c.getNextSibling()
    found = "; found " + ", ".join(seen) if seen else ""
    raise FormatError(f"{label}: no 3-D elements to convert{found}")


def _system(z, field) -> tuple[str, float]:
    name = z.Field.CoordinateSystemTypeEnumToString(field.getCoordinateSystemType())
    return name.lower().replace("_", " "), float(field.getCoordinateSystemFocus())


def _fe_fields(z, fm) -> dict:
    out, it = {}, fm.createFielditerator()
    f = it.next()
    while f.isValid():
        if f.castFiniteElement().isValid() and f.getValueType() == z.Field.VALUE_TYPE_REAL:
            out[f.getName()] = f
        f = it.next()
    return out


def _times_of(z, fm, fields) -> list[float]:
    """Union of the node time sequences of ``fields`` (empty: not time-varying)."""
    nodes = fm.findNodesetByFieldDomainType(z.Field.DOMAIN_TYPE_NODES)
    times = set()
    for f in fields:
        tmpl = nodes.createNodetemplate()
        it = nodes.createNodeiterator()
        n = it.next()
        while n.isValid():
            if tmpl.defineFieldFromNode(f, n) == 1:
                ts = tmpl.getTimesequence(f)
                if ts.isValid():
                    times.update(ts.getTime(i) for i in range(1, ts.getNumberOfTimes() + 1))
            n = it.next()
    return sorted(times)


class _Sampler:
    """Evaluates Zinc fields on element-coordinate lattices of every 3-D element."""

    def __init__(self, z, fm, label):
        self.z, self.fm, self.label = z, fm, label
        self.fc = fm.createFieldcache()
        mesh = fm.findMeshByDimension(3)
        self.elements, it = [], mesh.createElementiterator()
        e = it.next()
        while e.isValid():
            self.elements.append(e)
            e = it.next()
        self.ids = [e.getIdentifier() for e in self.elements]
        self.shapes = [z.Element.ShapeTypeEnumToString(e.getShapeType()).lower()
                       for e in self.elements]
        for i, s in zip(self.ids, self.shapes):
            if s not in cc.SHAPES:
                raise FormatError(f"{label}: element {i}: unsupported 3-D shape {s!r}")
        t = cc.lobatto_nodes(cc.NATIVE_DEGREE)
        self.lattice = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
        self.check = np.r_[[[0.5, 0.5, 0.5]], np.random.default_rng(20240601).random((4, 3))]

    def defined(self, field) -> bool:
        for e in self.elements:
            self.fc.setMeshLocation(e, [0.5, 0.5, 0.5])
            if not field.isDefinedAtLocation(self.fc):
                return False
        return True

    def sample(self, field, uvw, time=None, components=None) -> np.ndarray:
        """Values ``(E, M, C)`` at unit-cube parameters ``uvw`` (collapsed for simplices)."""
        n = field.getNumberOfComponents()
        if time is not None:
            self.fc.setTime(float(time))
        xis = {s: cc.collapse_xi(s, uvw).tolist() for s in set(self.shapes)}
        out = np.empty((len(self.elements), len(uvw), n))
        for k, (e, s) in enumerate(zip(self.elements, self.shapes)):
            for m, xi in enumerate(xis[s]):
                self.fc.setMeshLocation(e, xi)
                rc, v = field.evaluateReal(self.fc, n)
                if rc != self.z.OK:
                    raise FormatError(f"{self.label}: element {self.ids[k]}: field "
                                      f"{field.getName()!r} cannot be evaluated at xi="
                                      f"({', '.join(f'{x:.3g}' for x in xi)})")
                out[k, m] = v
        return out if components is None else out[..., components]

    def native(self, field, time=None, components=None):
        """Exact cubic Bézier form ``(E, 4, 4, 4, C)`` and its residual against Zinc."""
        vals = self.sample(field, self.lattice, time, components)
        ctrl = cc.interpolate(vals.reshape(len(self.elements), 4, 4, 4, -1), 3)
        ref = self.sample(field, self.check, time, components)
        B = [cc.bernstein_matrix(self.check[:, d]) for d in range(3)]
        got = np.einsum("ma,mb,mc,eabcx->emx", *B, ctrl, optimize=False)
        scale = np.maximum(np.ptp(vals, axis=1).max(axis=-1), np.abs(vals).max(axis=(1, 2)))
        res = np.abs(got - ref).max(axis=(1, 2))
        bad = res > 1e-9 * np.maximum(scale, 1e-300) + 1e-13
        return ctrl, float(res.max(initial=0.0)), [self.ids[i] for i in np.flatnonzero(bad)]

    def repeated_nodes(self, field) -> set:
        """Ids of cube elements with fewer distinct nodes than their basis has."""
        B = self.z.Elementbasis
        per_dir = {B.FUNCTION_TYPE_LINEAR_LAGRANGE: 2, B.FUNCTION_TYPE_CUBIC_HERMITE: 2,
                   B.FUNCTION_TYPE_CUBIC_HERMITE_SERENDIPITY: 2,
                   B.FUNCTION_TYPE_QUADRATIC_LAGRANGE: 3, B.FUNCTION_TYPE_CUBIC_LAGRANGE: 4}
        out = set()
        for e, i, s in zip(self.elements, self.ids, self.shapes):
            eft = e.getElementfieldtemplate(field, 1)
            if s != "cube" or not eft.isValid():
                continue
            basis = eft.getElementbasis()
            counts = [per_dir.get(basis.getFunctionType(d)) for d in (1, 2, 3)]
            if None in counts:
                continue
            ids = {e.getNode(eft, j).getIdentifier()
                   for j in range(1, eft.getNumberOfLocalNodes() + 1)}
            if len(ids) < int(np.prod(counts)):
                out.add(i)
        return out


# ---------------------------------------------------------------------- read
def read(path, *, coordinates: str | None = None, deformed: str | None = "auto",
         reference: bool = True, fields=None, degree: int = 3, tolerance: float = 0.01,
         times=None, elements=None, region: str | None = None, max_degree: int | None = None,
         max_splits: int = 8):
    """Read CMISS EX files into a time-varying Bézier :class:`~igavox.Model`.

    Parameters
    ----------
    path : str, path-like or list of them
        An ``.ex2`` / ``.exf`` / ``.ex`` file; an ``.exnode`` (its element
        file is the ``.exelem`` of the same name, else the only ``.exelem``
        in its folder); an ``.exelem`` (with the ``.exnode`` of the same name,
        else all ``.exnode`` files of its folder as a series); or a list of
        node files (one frame each) plus optional element files.
    coordinates : str, optional
        Geometric field; default ``"coordinates"`` if present, else the first
        coordinate-type field with 3 components.
    deformed : str or None
        A second geometric field (first 3 components) used as frame 1 after
        the reference frame 0 (or as the only frame with ``reference=False``;
        over a time series the frames are the deformed field at each time).
        ``"auto"`` picks a field named ``Dependent`` / ``deformed`` when the
        file has no time series; ``None`` turns this off.
    reference : bool
        Keep the reference frame before the deformed one.
    fields : list of str, optional
        Result fields to convert to model fields at control points; default
        all other real finite-element fields defined on every element whose
        conversion is exact (others go to ``metadata["skipped_fields"]``).
        Fields with 1 component are scalars, Cartesian ones with 3 vectors,
        others become one scalar per component (``name.component``).
    degree : int
        Degree per direction of the patches (3 to 10; >= 3 keeps every Zinc
        basis exact); curvilinear fits may raise it.
    tolerance : float
        Largest deviation of curvilinear fits relative to the element size.
    times : sequence of float, optional
        With several node files: their times (default: the number that varies
        in the file names, else 0, 1, ...).  Otherwise: the times at which the
        time-varying fields are evaluated (default: their node time sequences).
    elements : str or list of str, optional
        Element files to use with the node files.
    region : str, optional
        Region path (default: the first region with 3-D elements).
    max_degree, max_splits : int, optional
        Limits of the curvilinear refinement (see
        :func:`igavox.io.cmiss_convert.fit_curvilinear`).

    Returns
    -------
    Model
        One Bézier patch per element (``s`` C0 spans per direction after a
        split), ``metadata`` with ``format``, ``coordinate_system``,
        ``approximation_max_deviation`` (absolute, model units; for Cartesian
        geometry the largest residual against Zinc), ``element_ids``,
        ``degenerate_elements`` and more.

    Raises
    ------
    FormatError
        Missing, malformed or unsupported files, missing extra (the message
        tells how to install it).
    """
    nodes, elems = _plan(path, elements)
    label = nodes[0] if len(nodes) + len(elems) == 1 else \
        f"{nodes[0]} (+{len(nodes) + len(elems) - 1} more files)"
    z = _zinc(nodes[0])
    if not (isinstance(degree, (int, np.integer)) and 3 <= degree <= 10):
        raise FormatError(f"{label}: degree must be an integer from 3 to 10, got {degree!r}")
    if not tolerance > 0:
        raise FormatError(f"{label}: tolerance must be positive, got {tolerance!r}")
    ctx, root, file_times, frame_files = _read_region(z, nodes, elems, times, label)
    reg = _find_region(z, root, region, label)
    fm = reg.getFieldmodule()
    S = _Sampler(z, fm, label)
    fe = _fe_fields(z, fm)

    geo = _pick_geometry(z, fe, S, coordinates, label)
    dfield = _pick_deformed(z, fm, fe, S, geo, deformed, label)
    used = {geo.getName()} | ({dfield.getName()} if dfield is not None else set())
    auto = fields is None
    names = [n for n in fe if n not in used] if auto else list(fields)
    for n in names:
        if n not in fe:
            raise FormatError(f"{label}: no real finite-element field {n!r} "
                              f"(fields: {', '.join(fe)})")
    names = [n for n in names if not auto or S.defined(fe[n])]
    frames, model_times = _frames(z, fm, fe, geo, dfield, names, file_times, times, reference)
    if file_times is not None:
        _check_series(S, [geo] + ([dfield] if dfield is not None else [])
                      + [fe[n] for n in names], frame_files, file_times)

    native, systems, residual, bad = [], [], 0.0, []
    for t, f in frames:
        ctrl, res, b = S.native(f, t, components=[0, 1, 2])
        native.append(ctrl)
        systems.append(_system(z, f))
        residual, bad = max(residual, res), bad + b
        if systems[-1][0] not in cc.COORDINATE_SYSTEMS:
            raise FormatError(f"{label}: geometry field {f.getName()!r} is in the "
                              f"{systems[-1][0]!r} coordinate system, which cannot be "
                              "converted to Cartesian")
    if bad:
        raise FormatError(f"{label}: element {bad[0]}: geometry is not polynomial of degree "
                          "<= 3 per direction (Zinc and its Bézier form disagree)")
    native = np.stack(native)
    curvilinear = any(s != "rectangular cartesian" for s, _ in systems)
    if curvilinear:
        try:
            ap = cc.fit_curvilinear(native, systems, degree=degree, tolerance=tolerance,
                                    max_degree=max_degree, max_splits=max_splits)
        except ValueError as exc:
            raise FormatError(f"{label}: {exc}") from None
        p, s, ctrl = ap.degree, ap.splits, ap.control
        dev, rel = ap.max_deviation, ap.max_relative_deviation
    else:  # exact: the deviation is the measured residual against Zinc
        p, s = degree, 1
        ctrl = np.stack([cc.resample(c, p) for c in native])
        size = cc.element_size(ctrl[0])
        dev, rel = residual, float((residual / np.maximum(size, 1e-300)).max())

    E, T, n = len(S.elements), len(frames), s * p + 1
    degenerate = _degenerate(S, geo, ctrl[0], p, s)
    model_fields, skipped = _convert_fields(z, S, fe, names, dfield, frames, p, s, auto,
                                            label)
    knots = bezier_knots(p) if s == 1 else cc.span_knots(p, s)
    geo_sys, focus = systems[0]
    meta = {"format": "cmiss", "coordinate_system": geo_sys,
            "approximation_max_deviation": float(dev),
            "approximation_max_relative_deviation": float(rel),
            "approximation_degree": int(p), "approximation_splits": int(s),
            "exact": not curvilinear, "zinc_check_max_residual": float(residual),
            "element_ids": [int(i) for i in S.ids], "element_shapes": list(S.shapes),
            "degenerate_elements": sorted(int(i) for i in degenerate),
            "degenerate_reasons": [degenerate[i] for i in sorted(degenerate)],
            "frame_fields": [f.getName() for _, f in frames],
            "files": nodes + elems, "region": reg.getPath() or "/",
            "skipped_fields": skipped}
    if geo_sys in ("prolate spheroidal", "oblate spheroidal"):
        meta["focus"] = focus
    if curvilinear:
        meta["approximation_dense_lattice"] = ap.dense_points
    model = from_arrays(
        patches=[{"degrees": (p, p, p), "knots": (knots, knots, knots), "name": f"element {i}"}
                 for i in S.ids],
        control_points=ctrl.reshape(T, E * n ** 3, 3), times=model_times,
        fields=model_fields, source=label, metadata=meta)
    del S, fm, reg, root, ctx
    return model


def _pick_deformed(z, fm, fe, S, geo, deformed, label):
    if deformed == "auto":  # OpenCMISS results: "Dependent" = deformed geometry (+ pressure)
        cand = [fe[n] for n in fe if n.lower() in _DEFORMED_NAMES and n != geo.getName()]
        ok = cand and cand[0].getNumberOfComponents() >= 3 and S.defined(cand[0])
        return cand[0] if ok and not _times_of(z, fm, [geo]) else None
    if deformed is None:
        return None
    if deformed not in fe:
        raise FormatError(f"{label}: no field {deformed!r} to use as deformed geometry "
                          f"(fields: {', '.join(fe)})")
    f = fe[deformed]
    if f.getNumberOfComponents() < 3 or not S.defined(f):
        raise FormatError(f"{label}: field {deformed!r} needs 3 components defined on "
                          "every element to be a deformed geometry")
    return f


def _frames(z, fm, fe, geo, dfield, names, file_times, times, reference):
    """The frames as (time or None, geometry field) and the model's frame times."""
    if file_times is not None:
        eval_times = file_times
    elif times is not None:
        eval_times = [float(t) for t in np.asarray(times, dtype=np.float64).reshape(-1)]
    else:
        eval_times = _times_of(z, fm, [geo] + ([dfield] if dfield is not None else [])
                               + [fe[n] for n in names]) or [None]
    if dfield is None:
        frames = [(t, geo) for t in eval_times]
    elif len(eval_times) == 1:
        frames = ([(eval_times[0], geo)] if reference else []) + [(eval_times[0], dfield)]
    else:
        frames = [(t, dfield) for t in eval_times]
    timed = None not in eval_times and len(frames) == len(eval_times)
    return frames, ([t for t, _ in frames] if timed else list(range(len(frames))))


def _degenerate(S, geo, ctrl0, p, s) -> dict:
    """Element id -> reason, for repeated nodes, simplex shapes and collapsed edges."""
    size = cc.element_size(cc.evaluate_grid(ctrl0, p, s, np.linspace(0, 1, 9)))
    out = {i: "repeated nodes" for i in S.repeated_nodes(geo)}
    for i, sh, c in zip(S.ids, S.shapes, cc.collapsed_edges(ctrl0, size)):
        if sh != "cube":
            out.setdefault(i, f"{sh} collapsed to a hexahedron")
        elif c:
            out.setdefault(i, "collapsed edge")
    return out


def _pick_geometry(z, fe, S, coordinates, label):
    if coordinates is not None:
        f = fe.get(coordinates)
        if f is None:
            raise FormatError(f"{label}: no field {coordinates!r} (fields: {', '.join(fe)})")
    else:
        cands = ([fe["coordinates"]] if "coordinates" in fe else []) + \
            [f for n, f in fe.items() if f.isTypeCoordinate() and n != "coordinates"]
        cands = [f for f in cands if f.getNumberOfComponents() >= 3]
        if not cands:
            raise FormatError(f"{label}: no 3-component coordinate field (fields: "
                              f"{', '.join(fe) or 'none'}); pass coordinates=...")
        f = cands[0]
    if f.getNumberOfComponents() < 3:
        raise FormatError(f"{label}: field {f.getName()!r} has "
                          f"{f.getNumberOfComponents()} components, geometry needs 3")
    if not S.defined(f):
        raise FormatError(f"{label}: field {f.getName()!r} is not defined on every 3-D element")
    return f


def _convert_fields(z, S, fe, names, dfield, frames, p, s, auto, label):
    """Model fields ``{name: spec}`` at control points, converted exactly."""
    specs, skipped = [], []
    for n in names:
        specs.append((n, fe[n], None))
    if dfield is not None and dfield.getNumberOfComponents() > 3 and auto:
        specs.append((dfield.getName(), dfield, list(range(3, dfield.getNumberOfComponents()))))
    out = {}
    for name, f, comps in specs:
        per_frame, bad = [], []
        for t, _ in frames:
            ctrl, _, b = S.native(f, t, components=comps)
            per_frame.append(cc.resample(ctrl, p, s))
            bad += b
        if bad:
            if auto:
                skipped.append(name)
                continue
            raise FormatError(f"{label}: element {bad[0]}: field {name!r} is not polynomial "
                              "of degree <= 3 per direction and cannot be converted exactly")
        v = np.stack(per_frame)
        cnames = [f.getComponentName(i + 1) for i in
                  (comps if comps is not None else range(f.getNumberOfComponents()))]
        out.update(cc.field_specs(name, v.reshape(v.shape[0], -1, v.shape[-1]), cnames,
                                  whole=comps is None,
                                  cartesian=_system(z, f)[0] == "rectangular cartesian"))
    return out, skipped
