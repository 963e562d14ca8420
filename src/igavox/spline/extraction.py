"""Bézier extraction: B-spline / NURBS patches to Bézier elements and faces.

Borden et al. (2011): for every knot span ``e`` in one direction an operator
``C_e`` of shape ``(p+1, p+1)`` maps the ``p+1`` B-spline control values that
act on the span to its Bézier control values.  A patch's element operator is
the Kronecker product of the three directions.  We assemble one sparse matrix
per group of patches sharing a degree triple (an :class:`ElementBlock`), once
per topology, and apply it to every frame in homogeneous coordinates
``(w x, w y, w z, w, w f...)`` with one sparse product.

The six boundary sides of every patch become Bézier faces (the paper's
preprocessing, NURBS Book A5.7): a face is a slice of its element's Bézier
control net, so faces cost a gather, not a second extraction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import csr
from .basis import unique_spans
from ._kernels import csr_matmul, gather_rows4, net_boxes

__all__ = ["extraction_operators_1d", "ElementBlock", "FaceBlock", "BezierMesh",
           "BezierFrame", "SIDES", "faces_bounds"]

#: Patch sides in G+Smo order: (axis, end), west/east = u, south/north = v, front/back = w.
SIDES = ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1))
#: ``sign * (x_s x x_t)`` is the outward normal of a right-handed patch on each side,
#: with face parameters (s, t) the two remaining axes in increasing order.
SIDE_SIGNS = (-1.0, 1.0, 1.0, -1.0, -1.0, 1.0)


def extraction_operators_1d(knots: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Element extraction operators of one knot vector (Borden et al. 2011, Alg. 1).

    Parameters
    ----------
    knots : (m + 1,) float64
        Open knot vector.
    degree : int

    Returns
    -------
    spans : (n_e,) int64
        Knot span index of each element.
    C : (n_e, p + 1, p + 1) float64
        ``bezier[a] = sum_i C[e, a, i] * control[spans[e] - p + i]``.
    """
    U = np.asarray(knots, dtype=np.float64)
    p = degree
    spans = unique_spans(U, p)
    n_e = len(spans)
    C = np.zeros((n_e, p + 1, p + 1))
    Ccur = np.eye(p + 1)
    m = len(U)
    a, b = p, p + 1
    e = 0
    while b < m and e < n_e:
        Cnext = np.eye(p + 1)
        i = b
        while b + 1 < m and U[b + 1] == U[b]:
            b += 1
        mult = b - i + 1
        if mult < p and b + 1 < m:
            numer = U[b] - U[a]
            alphas = np.zeros(p + 1)
            for j in range(p, mult, -1):
                alphas[j - mult - 1] = numer / (U[a + j] - U[a])
            r = p - mult
            for j in range(1, r + 1):
                save = r - j
                s = mult + j
                for k in range(p, s - 1, -1):
                    alpha = alphas[k - s]
                    Ccur[:, k] = alpha * Ccur[:, k] + (1.0 - alpha) * Ccur[:, k - 1]
                if b + 1 < m:
                    Cnext[save:j + save + 1, save] = Ccur[p - j:p + 1, p]
        C[e] = Ccur.T
        e += 1
        Ccur = Cnext
        if b + 1 < m:
            a = b
            b = b + 1
        else:
            break
    return spans, C


def _sparse_1d(knots, degree, n_cp):
    """``(n_e * (p+1), n_cp)`` CSR: all elements' 1-D extraction stacked."""
    spans, C = extraction_operators_1d(knots, degree)
    n_e, p1 = C.shape[0], degree + 1
    rows = np.repeat(np.arange(n_e * p1), p1)
    cols = (spans[:, None, None] - degree + np.arange(p1)[None, None, :]).repeat(p1, 1)
    m = csr.from_triplets(rows, cols, C, (n_e * p1, n_cp))
    return m, spans


@dataclass(frozen=True, kw_only=True, eq=False)
class ElementBlock:
    """All Bézier elements of one degree triple.

    Attributes
    ----------
    degrees : (3,) int
    elements : (E,) int64
        Global element ids (model order).
    patch : (E,) int64
    ijk : (E, 3) int64
        Element index inside its patch.
    domain : (E, 3, 2) float64
        Parametric interval of the element in its patch, per direction.
    operator : igavox.spline.csr.CSR, (E * n_b, N)
        Rows in element order then Bézier point ``(a, b, c)`` C order;
        ``n_b = (p+1)(q+1)(r+1)``.
    """

    degrees: tuple[int, int, int]
    elements: np.ndarray
    patch: np.ndarray
    ijk: np.ndarray
    domain: np.ndarray
    operator: csr.CSR

    @property
    def n_elements(self) -> int:
        return len(self.elements)

    @property
    def patch_starts(self) -> np.ndarray:
        """First element of each patch's run in this block: (n_runs,) int64."""
        if not hasattr(self, "_patch_starts"):
            p = self.patch
            object.__setattr__(self, "_patch_starts",
                               np.flatnonzero(np.r_[True, p[1:] != p[:-1]]))
        return self._patch_starts

    @property
    def net_shape(self) -> tuple[int, int, int]:
        return tuple(d + 1 for d in self.degrees)


@dataclass(frozen=True, kw_only=True, eq=False)
class FaceBlock:
    """Bézier faces on patch boundaries sharing one degree pair and element block.

    Attributes
    ----------
    degrees : (2,) int
        Degrees in the face parameters (s, t).
    block : int
        Index of the :class:`ElementBlock` the faces are cut from.
    element : (F,) int64
        Element index inside that block.
    patch, side : (F,) int64
        Patch id and side (0..5 in :data:`SIDES` order).
    sign : (F,) float64
        Orientation: ``sign * (x_s x x_t)`` points out of a right-handed patch.
    rows : (F, a+1, b+1) int64
        Rows of the block's extracted array that form each face's control net.
    """

    degrees: tuple[int, int]
    block: int
    element: np.ndarray
    patch: np.ndarray
    side: np.ndarray
    sign: np.ndarray
    rows: np.ndarray

    @property
    def n_faces(self) -> int:
        return len(self.element)


@dataclass(frozen=True, kw_only=True, eq=False)
class BezierFrame:
    """One frame's Bézier data.

    Attributes
    ----------
    elements : list of (E_b, p+1, q+1, r+1, 4 + C) float64
        Homogeneous element nets per block: ``(w x, w y, w z, w, w f_1 ...)``.
    faces : list of (F_k, a+1, b+1, 4) float64
        Homogeneous face nets per face block (geometry only).
    """

    elements: list
    faces: list

    def element_points(self, block: int) -> np.ndarray:
        """Euclidean control points ``(E_b, p+1, q+1, r+1, 3)`` of a block."""
        h = self.elements[block]
        return h[..., :3] / h[..., 3:4]

    def face_points(self, k: int) -> np.ndarray:
        h = self.faces[k]
        return h[..., :3] / h[..., 3:4]


def faces_bounds(faces) -> np.ndarray:
    """``(2, 3)`` box of homogeneous face nets (contains the surfaces they define).

    Parameters
    ----------
    faces : list of (F_k, a+1, b+1, 4) float64
    """
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for H in faces:
        if len(H):
            b = np.empty((H.shape[0], 2, 3))
            net_boxes(np.ascontiguousarray(H.reshape(H.shape[0], -1, 4)), b)
            lo = np.minimum(lo, b[:, 0].min(axis=0))
            hi = np.maximum(hi, b[:, 1].max(axis=0))
    return np.stack([lo, hi])


class BezierMesh:
    """Extraction operators and face tables of a model's topology.

    Built once (``BezierMesh(model)``), then :meth:`extract` turns any frame's
    control points (and control-point fields) into Bézier nets.

    Parameters
    ----------
    model : igavox.Model
    """

    def __init__(self, model):
        self.n_control_points = model.n_control_points
        self.weights = model.weights_flat()
        groups: dict[tuple[int, int, int], list[int]] = {}
        for i, p in enumerate(model.patches):
            groups.setdefault(tuple(int(d) for d in p.degrees), []).append(i)
        self.blocks: list[ElementBlock] = []
        self.face_blocks: list[FaceBlock] = []
        self.element_block = np.zeros(model.n_elements, np.int64)
        self.element_row = np.zeros(model.n_elements, np.int64)
        for degrees, pids in groups.items():
            self._add_block(model, degrees, pids)

    def _add_block(self, model, degrees, pids):
        ops, elems, patch, ijk, dom = [], [], [], [], []
        n_b = int(np.prod([d + 1 for d in degrees]))
        faces: dict[tuple[int, int], list] = {}
        row0 = 0
        # patches with the same knot vectors share one local operator (a Hermite mesh:
        # every element; a multipatch model of equal patches): built once
        local_ops: dict[tuple, tuple] = {}
        for pid in pids:
            p = model.patches[pid]
            key = tuple((np.asarray(k).tobytes(), int(d), int(n))
                        for k, d, n in zip(p.knots, p.degrees, p.shape))
            if key not in local_ops:
                mats, spans = zip(*(_sparse_1d(k, d, n) for k, d, n in
                                    zip(p.knots, p.degrees, p.shape)))
                eu, ev, ew = (len(s) for s in spans)
                K = csr.kron(mats[0], csr.kron(mats[1], mats[2]))
                # rows of K are ((e_u, a), (e_v, b), (e_w, c)); reorder to (e, a, b, c)
                r = np.arange(K.shape[0]).reshape(eu, degrees[0] + 1, ev, degrees[1] + 1,
                                                  ew, degrees[2] + 1)
                order = r.transpose(0, 2, 4, 1, 3, 5).reshape(-1)
                local_ops[key] = (spans, K.take_rows(order))
            spans, K = local_ops[key]
            eu, ev, ew = (len(s) for s in spans)
            off = model.cp_offsets[pid]
            K = K.shift_columns(off, self.n_control_points)
            ops.append(K)
            E = eu * ev * ew
            g = np.stack(np.meshgrid(np.arange(eu), np.arange(ev), np.arange(ew),
                                     indexing="ij"), -1).reshape(-1, 3)
            elems.append(model.element_offsets[pid] + np.arange(E))
            patch.append(np.full(E, pid))
            ijk.append(g)
            d = np.empty((E, 3, 2))
            for ax in range(3):
                U = p.knots[ax]
                s = spans[ax][g[:, ax]]
                d[:, ax, 0], d[:, ax, 1] = U[s], U[s + 1]
            dom.append(d)
            local = row0 // n_b + np.arange(E)
            self._collect_faces(faces, degrees, pid, g, (eu, ev, ew), local)
            row0 += E * n_b
        b = len(self.blocks)
        elems = np.concatenate(elems)
        self.element_block[elems] = b
        self.element_row[elems] = np.arange(len(elems))
        self.blocks.append(ElementBlock(
            degrees=degrees, elements=elems, patch=np.concatenate(patch),
            ijk=np.concatenate(ijk), domain=np.concatenate(dom),
            operator=csr.vstack(ops)))
        for fdeg, parts in faces.items():
            el, pa, si, rows = (np.concatenate(x) for x in zip(*parts))
            self.face_blocks.append(FaceBlock(
                degrees=fdeg, block=b, element=el, patch=pa, side=si,
                sign=np.asarray(SIDE_SIGNS)[si], rows=rows))

    @staticmethod
    def _collect_faces(faces, degrees, pid, g, eshape, local):
        net = np.arange(int(np.prod([d + 1 for d in degrees]))).reshape(
            *(d + 1 for d in degrees))
        n_b = net.size
        for side, (axis, end) in enumerate(SIDES):
            sel = g[:, axis] == (0 if end == 0 else eshape[axis] - 1)
            idx = np.take(net, -1 if end else 0, axis=axis)  # (a+1, b+1)
            fdeg = tuple(d for k, d in enumerate(degrees) if k != axis)
            el = local[sel]
            rows = el[:, None, None] * n_b + idx[None]
            faces.setdefault(fdeg, []).append(
                (el, np.full(len(el), pid), np.full(len(el), side), rows))

    # ------------------------------------------------------------------ sizes
    @property
    def face_offsets(self) -> np.ndarray:
        """``(n_face_blocks + 1,)``: global face id = ``face_offsets[k] + local index``."""
        return np.cumsum([0] + [fb.n_faces for fb in self.face_blocks]).astype(np.int64)

    @property
    def n_elements(self) -> int:
        return sum(b.n_elements for b in self.blocks)

    @property
    def n_faces(self) -> int:
        return sum(f.n_faces for f in self.face_blocks)

    # ------------------------------------------------------------- extraction
    def homogeneous_input(self, points: np.ndarray, fields: np.ndarray | None = None
                          ) -> np.ndarray:
        """``(N, 4 + C)`` array ``(w x, w y, w z, w, w f)`` for one frame."""
        w = self.weights
        C = 0 if fields is None else int(np.prod(np.shape(fields)[1:]))
        X = np.empty((len(w), 4 + C))
        np.multiply(points, w[:, None], out=X[:, :3])
        X[:, 3] = w
        if C:
            np.multiply(np.asarray(fields, dtype=np.float64).reshape(len(w), C), w[:, None],
                        out=X[:, 4:])
        return X

    def extract(self, points: np.ndarray, fields: np.ndarray | None = None, *,
                out: BezierFrame | None = None) -> BezierFrame:
        """Extract one frame.

        Parameters
        ----------
        points : (N, 3) float64
            Control points of the frame.
        fields : (N, C) float64, optional
            Control-point field values stacked as columns; they are extracted in
            homogeneous form with the geometry weights (rational fields).
        out : BezierFrame, optional
            A frame returned by an earlier call whose buffers are overwritten
            (saves the allocation when looping over many frames).

        Returns
        -------
        BezierFrame
        """
        X = self.homogeneous_input(points, fields)
        elements = []
        for b, blk in enumerate(self.blocks):
            buf = None if out is None else out.elements[b].reshape(-1, out.elements[b].shape[-1])
            Y = csr_matmul(blk.operator.indptr, blk.operator.indices, blk.operator.data, X,
                           out=buf)
            elements.append(Y.reshape(blk.n_elements, *blk.net_shape, X.shape[1]))
        faces = []
        for k, fb in enumerate(self.face_blocks):
            flat = elements[fb.block].reshape(-1, X.shape[1])
            shape = fb.rows.shape + (4,)
            H = (out.faces[k] if out is not None and out.faces[k].shape == shape
                 else np.empty(shape))
            gather_rows4(flat, fb.rows.reshape(-1), H.reshape(-1, 4))
            faces.append(H)
        return BezierFrame(elements=elements, faces=faces)

    def face_operators(self) -> list:
        """CSR operators (one per face block) from control points to face net points."""
        if not hasattr(self, "_face_ops"):
            self._face_ops = [self.blocks[fb.block].operator.take_rows(fb.rows.reshape(-1))
                              for fb in self.face_blocks]
        return self._face_ops

    def extract_faces(self, points: np.ndarray) -> list:
        """Only the boundary faces of one frame: list of (F_k, a+1, b+1, 4) float64.

        Cheaper than :meth:`extract` when the interior is not needed: only the
        operator rows that form faces are applied.
        """
        X = self.homogeneous_input(points)
        out = []
        for fb, op in zip(self.face_blocks, self.face_operators()):
            Y = csr_matmul(op.indptr, op.indices, op.data, X)
            out.append(Y.reshape(*fb.rows.shape, 4))
        return out
