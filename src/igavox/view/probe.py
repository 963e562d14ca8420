"""``igavox.probe(store, point)``: what is at a point of a voxel store, frame by frame.

One record per frame: the store's voxel values at the voxel containing the
point, the patch and parametric coordinates there, and, given the model the
store was voxelized from, the exact ones: the point inverted in the model
(``patch``, ``xi`` to rounding) and the model's field values at it.  With
``follow``, the material point found in the first frame is tracked: its
position in every frame is the model's map at ``(patch, xi)`` in that frame
(without the model: the voxel of that patch whose stored ``xi`` is nearest,
searched around the previous position).

A record (JSON)::

    {"frame": int, "time": float, "inside": bool, "patch": int | None,
     "xi": [u, v, w] | None, "position": [x, y, z],
     "fields": {name: voxel value | None}, "exact": {name: value | None}}

``exact`` only when a model is given or found: by default the model comes from
the store's recorded source (:mod:`igavox.io.recorded`: the input
``igavox voxelize`` loaded, when it is still there and unchanged).
"""

from __future__ import annotations

import collections
import math
import os
import threading
from typing import Any, Sequence

import numpy as np

from ..errors import IgavoxError
from .exact import ModelPoint, check_model

__all__ = ["probe", "Prober", "parse_point", "parse_frames"]

_SEARCH = 6          # voxels around the previous position searched when following by xi


def parse_point(point) -> np.ndarray:
    """A world point from ``(x, y, z)`` numbers or ``"X,Y,Z"``: (3,) float64.

    Raises
    ------
    IgavoxError
        Not three finite numbers.
    """
    text = point
    if isinstance(point, str):
        parts = [s.strip() for s in point.split(",")]
        try:
            point = [float(s) for s in parts]
        except ValueError:
            raise IgavoxError(f"point {text!r}: expected three numbers X,Y,Z") from None
    try:
        p = np.asarray(point, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise IgavoxError(f"point {text!r}: expected three numbers X,Y,Z") from None
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise IgavoxError(f"point {text!r}: expected three finite numbers X,Y,Z")
    return p


def parse_frames(frames, store) -> list[int]:
    """Stored frames selected by ``None`` (every written one), an int, a slice,
    ``"A:B[:S]"`` or a sequence of ints.

    Raises
    ------
    IgavoxError
        A frame out of range or not written, an empty selection, a malformed text.
    """
    n, done = store.n_frames, store.done_frames()
    given = frames
    if frames is None:
        out = [int(i) for i in np.flatnonzero(done)]
        if not out:
            raise IgavoxError(f"{store.path}: no frame is written yet")
        return out
    if isinstance(frames, str):
        parts = frames.split(":")
        try:
            vals = [int(s) if s.strip() else None for s in parts]
        except ValueError:
            vals = None
        if vals is None or not 1 <= len(vals) <= 3:
            raise IgavoxError(f"frames {given!r}: expected A, A:B or A:B:S (integers)")
        if len(vals) == 1:
            frames = vals[0]
        else:
            frames = slice(*vals)
            if vals[0] is not None and not 0 <= vals[0] < n:
                raise IgavoxError(f"frames {given!r}: start {vals[0]} out of range "
                                  f"({store.path} has {n} frames, 0 to {n - 1})")
            if vals[1] is not None and not 0 <= vals[1] <= n:
                raise IgavoxError(f"frames {given!r}: stop {vals[1]} out of range "
                                  f"({store.path} has {n} frames, stop at most {n})")
    if isinstance(frames, slice):
        if frames.step is not None and frames.step < 1:
            raise IgavoxError(f"frames {given!r}: the step must be a positive integer")
        out = list(range(n))[frames]
    elif isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
        out = [int(frames)]
    else:
        try:
            out = [int(i) for i in frames]
        except (TypeError, ValueError):
            raise IgavoxError(f"frames {given!r}: expected integers") from None
    if not out:
        raise IgavoxError(f"frames {given!r}: selects no frame of {store.path} ({n} frames)")
    for i in out:
        if not 0 <= i < n:
            raise IgavoxError(f"frames {given!r}: frame {i} out of range ({store.path} has "
                              f"{n} frames, 0 to {n - 1})")
        if not done[i]:
            raise IgavoxError(f"{store.path}: frame {i} is not written yet")
    return out


def _field_names(store, fields) -> list[str]:
    have = [f.name for f in store.fields]
    names = [fields] if isinstance(fields, str) else list(fields)
    for n in names:
        if n not in have:
            raise IgavoxError(f"{store.path}: no field {n!r}; the store has "
                              f"{', '.join(have) or 'no fields'}")
    return names


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


class Prober:
    """Probes of one store (and optionally its model), checked once.

    Parameters
    ----------
    store : VoxelStore, str or path-like
    model : Model, optional
        The model the store was voxelized from (its checksum must match the
        store's ``input_checksum``).
    fields : sequence of str, optional
        The fields a record holds (default: every field of the store); fewer
        fields read fewer arrays.
    cache_bytes : int
        Keep decoded frame arrays up to this many bytes (least recently used
        dropped).  A store's chunk is usually a whole frame, so one voxel costs
        a frame's decoding (85 ms for a 256R float32 frame); a viewer probing
        the same frames again keeps them.  0 (default): read each voxel afresh.

    Raises
    ------
    IgavoxError
        Not a store, or a model that is not the store's input.
    """

    def __init__(self, store, model=None, *, fields=None, cache_bytes: int = 0):
        from ..store import VoxelStore
        self.store = store if isinstance(store, VoxelStore) else VoxelStore.open(os.fspath(store))
        self.names = None if fields is None else _field_names(self.store, fields)
        self.exact = None
        if model is not None:
            check_model(model, self.store)
            self.exact = model if isinstance(model, ModelPoint) else ModelPoint(model)
        self._cache = _Arrays(cache_bytes) if cache_bytes > 0 else None

    def with_store(self, store) -> "Prober":
        """The same model's probes (and cache) of another version of the store."""
        p = Prober.__new__(Prober)
        p.store, p.exact, p._cache, p.names = store, self.exact, self._cache, self.names
        return p

    def only(self, fields) -> "Prober":
        """The same probes with records of ``fields`` only (None: every field)."""
        p = self.with_store(self.store)
        p.names = None if fields is None else _field_names(self.store, fields)
        return p

    @property
    def fields(self):
        """The store's fields the records hold (FieldSpec)."""
        fs = self.store.fields
        return fs if self.names is None else tuple(f for f in fs if f.name in self.names)

    # -- voxels
    def voxel(self, point) -> tuple[int, int, int] | None:
        """``(k, j, i)`` of the voxel containing ``point``, None outside the grid."""
        g = self.store.spec.grid
        ijk = np.floor((np.asarray(point, np.float64) - np.asarray(g.origin)) / g.spacing)
        if not np.all(np.isfinite(ijk)) or np.any(ijk < 0) or np.any(ijk >= np.asarray(g.shape)):
            return None
        i, j, k = (int(v) for v in ijk)
        return k, j, i

    def _read(self, name: str, i: int, index):
        s = self.store
        try:
            if self._cache is not None:
                key = (os.path.realpath(s.path), name, i, s.frame_identity(i))
                return self._cache.get(key, lambda: np.asarray(s._array(name)[i]))[index]
            return np.asarray(s._array(name)[(i, *index)])
        except IgavoxError:
            raise
        except Exception as exc:       # a damaged chunk: say where, no traceback
            raise IgavoxError(f"{s.path}: frame {i}: {name}: cannot be read "
                              f"({type(exc).__name__}: {exc})") from None

    def voxel_values(self, i: int, idx) -> dict[str, Any]:
        """Label, stored ``xi`` and field values of voxel ``idx`` of frame ``i``."""
        from ..store import LABELS_PATH
        names = [f.name for f in self.fields]
        if idx is None:
            return {"label": 0, "xi": None, "fields": {n: None for n in names}}
        label = int(self._read(LABELS_PATH, i, idx))
        xi = None
        if self.store.spec.store_xi and label:
            xi = [float(v) for v in self._read("xi", i, idx)]
        return {"label": label, "xi": xi,
                "fields": {n: _num(self._read(f"fields/{n}", i, idx)) for n in names}}

    def _neighbour_labels(self, i: int, idx) -> list[int]:
        from ..store import LABELS_PATH
        if idx is None:
            return []
        sl = tuple(slice(max(c - 1, 0), c + 2) for c in idx)
        lab = self._read(LABELS_PATH, i, sl)
        vals, counts = np.unique(lab[lab > 0], return_counts=True)
        return [int(v) - 1 for v in vals[np.argsort(-counts, kind="stable")]]

    # -- records
    def _locate(self, point, i: int, idx, vox):
        """(patch, xi) of ``point`` in stored frame ``i`` by the model, or None."""
        t = self.store.spec.frame_indices[i]
        start = (vox["label"] - 1, vox["xi"]) if vox["label"] and vox["xi"] else None
        cands = ([vox["label"] - 1] if vox["label"] else []) + self._neighbour_labels(i, idx)
        if not cands:
            return None
        return self.exact.invert(point, t, cands, start)

    def _record(self, i: int, position, vox, patch, xi, inside, exact=None) -> dict[str, Any]:
        rec = {"frame": int(i), "time": float(self.store.spec.times[i]), "inside": bool(inside),
               "patch": None if patch is None else int(patch),
               "xi": None if xi is None else [float(v) for v in xi],
               "position": None if position is None else [float(v) for v in position],
               "fields": vox["fields"]}
        if self.exact is not None:
            rec["exact"] = exact if exact is not None else {f.name: None
                                                            for f in self.fields}
        return rec

    def at(self, point, i: int) -> dict[str, Any]:
        """The record of ``point`` in stored frame ``i`` (a fixed world point)."""
        point = parse_point(point)
        idx = self.voxel(point)
        vox = self.voxel_values(i, idx)
        if self.exact is None:
            lab = vox["label"]
            return self._record(i, point, vox, lab - 1 if lab else None, vox["xi"], lab > 0)
        found = self._locate(point, i, idx, vox)
        if found is None:
            return self._record(i, point, vox, None, None, False)
        p, u = found
        t = self.store.spec.frame_indices[i]
        return self._record(i, point, vox, p, u, True,
                            self.exact.fields(p, u, t, self.fields))

    def records(self, point, frames=None, *, follow: bool = False) -> list[dict[str, Any]]:
        """One record per selected frame (see the module doc)."""
        point = parse_point(point)
        sel = parse_frames(frames, self.store)
        if not follow:
            return [self.at(point, i) for i in sel]
        if self.exact is None and not self.store.spec.store_xi:
            raise IgavoxError(f"{self.store.path}: following a material point needs the model "
                              "(--model) or a store voxelized with --store-xi")
        first = self.at(point, sel[0])
        if not first["inside"] or first["xi"] is None:
            out = [first]
            for i in sel[1:]:
                vox = self.voxel_values(i, None)
                out.append(self._record(i, None, vox, None, None, False))
            return out
        p, u = first["patch"], np.asarray(first["xi"], np.float64)
        out, prev = [first], point
        for i in sel[1:]:
            if self.exact is not None:
                t = self.store.spec.frame_indices[i]
                pos = self.exact.position(p, u, t)
                vox = self.voxel_values(i, self.voxel(pos))
                out.append(self._record(i, pos, vox, p, u, True,
                                        self.exact.fields(p, u, t, self.fields)))
            else:
                pos = self._nearest_xi(i, p, u, prev)
                if pos is None:
                    out.append(self._record(i, None, self.voxel_values(i, None), None, None,
                                            False))
                    continue
                vox = self.voxel_values(i, self.voxel(pos))
                out.append(self._record(i, pos, vox, p, vox["xi"], True))
                prev = pos
        return out

    def _nearest_xi(self, i: int, p: int, u, prev):
        """Centre of the voxel of patch ``p`` near ``prev`` whose stored xi is nearest ``u``."""
        from ..store import LABELS_PATH
        idx = self.voxel(prev)
        if idx is None:
            return None
        sl = tuple(slice(max(c - _SEARCH, 0), c + _SEARCH + 1) for c in idx)
        lab = self._read(LABELS_PATH, i, sl)
        mine = np.argwhere(lab == p + 1)
        if not len(mine):
            return None
        xi = self._read("xi", i, sl)[tuple(mine.T)].astype(np.float64)
        best = mine[int(np.argmin(np.sum((xi - u) ** 2, axis=1)))]
        k, j, ii = (int(s.start) + int(b) for s, b in zip(sl, best))
        g = self.store.spec.grid
        return np.asarray(g.origin) + (np.array([ii, j, k]) + 0.5) * g.spacing


class _Arrays:
    """Decoded frame arrays within a byte budget, least recently used dropped (thread safe)."""

    def __init__(self, budget: int):
        self.budget, self.used = budget, 0
        self.items: collections.OrderedDict = collections.OrderedDict()
        self.lock = threading.Lock()

    def get(self, key, read):
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        a = read()
        with self.lock:
            if key not in self.items and a.nbytes <= self.budget:
                self.items[key] = a
                self.used += a.nbytes
                while self.used > self.budget:
                    _, old = self.items.popitem(last=False)
                    self.used -= old.nbytes
        return a


def probe(store, point, *, frames=None, model=None, follow: bool = False, fields=None
          ) -> list[dict[str, Any]]:
    """What a voxel store (and its model) holds at a point, one record per frame.

    Parameters
    ----------
    store : str, path-like or VoxelStore
    point : (3,) float or "X,Y,Z"
        World coordinates (the grid's units).
    frames : None, int, slice, "A:B[:S]" or sequence of int
        Stored frames (default: every written one).
    model : Model, str or False, optional
        The model the store was voxelized from (a path is read with
        :func:`igavox.load`); its checksum must match the store's.  Gives
        ``exact``, and refines ``patch`` and ``xi`` by point inversion.
        Default: the model of the store's recorded source, when there is one
        that loads and has the store's checksum
        (:func:`igavox.io.recorded.recorded_model`; none otherwise).  False:
        no model.
    follow : bool
        Track the material point found in the first selected frame.
    fields : sequence of str, optional
        The fields of the records (default: every field of the store).

    Returns
    -------
    list of dict
        See the module doc.

    Raises
    ------
    IgavoxError
        A bad point or frame selection, a model that does not match the store,
        ``follow`` with neither a model nor stored ``xi``.

    Examples
    --------
    >>> igavox.probe("ball.zarr", (0.1, 0.2, 0.0), frames="0:2")   # doctest: +SKIP
    [{'frame': 0, 'time': 0.0, 'inside': True, 'patch': 0, ...}, ...]
    """
    if isinstance(model, (str, os.PathLike)):
        from ..io import load
        model = load(model)
    if model is None or model is False:
        from ..store import VoxelStore
        store = store if isinstance(store, VoxelStore) else VoxelStore.open(os.fspath(store))
        if model is None:
            from ..io.recorded import recorded_model
            model = recorded_model(store)[0]
    return Prober(store, model or None, fields=fields).records(point, frames, follow=follow)


def table(records: Sequence[dict[str, Any]]) -> str:
    """The records as a readable text table (one line per frame)."""
    if not records:
        return ""
    names = list(records[0]["fields"])
    exact = "exact" in records[0]
    head = ["frame", "time", "inside", "patch", "xi", "position"] + names
    if exact:
        head += [f"{n} (exact)" for n in names]

    def f(v):
        if v is None:
            return "-"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.6g}"
        if isinstance(v, list):
            return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"
        return str(v)
    rows = [head]
    for r in records:
        row = [f(r["frame"]), f(r["time"]), f(r["inside"]), f(r["patch"]), f(r["xi"]),
               f(r["position"])] + [f(r["fields"][n]) for n in names]
        if exact:
            row += [f(r["exact"].get(n)) for n in names]
        rows.append(row)
    w = [max(len(r[c]) for r in rows) for c in range(len(head))]
    return "\n".join("  ".join(c.ljust(w[k]) for k, c in enumerate(r)).rstrip() for r in rows)
