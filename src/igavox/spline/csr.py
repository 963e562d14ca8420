"""Compressed sparse row matrices: the storage of the extraction operators.

Extraction needs five operations on sparse matrices (build from triplets, the
Kronecker product of the 1-D operators, row selection, a column shift and
vertical stacking) and one product, :func:`igavox.spline._kernels.csr_matmul`.
They are written here on plain NumPy arrays so that a voxelize run does not
import SciPy (0.3 s of a 2 s warm start).  The layout and entry order are those
of ``scipy.sparse.csr_matrix`` with sorted indices; the tests check the
operators against SciPy's.

Index arrays are int32, as SciPy's for matrices of this size: the kernels that
read them have one compiled signature, whatever the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CSR", "from_triplets", "kron", "vstack"]

_INDEX_MAX = np.iinfo(np.int32).max


def _index_array(a: np.ndarray, what: str) -> np.ndarray:
    if len(a) and int(a.max()) > _INDEX_MAX:
        raise ValueError(f"extraction operator too large: its {what} exceeds the 32-bit "
                         f"index range ({int(a.max())} > {_INDEX_MAX})")
    return np.ascontiguousarray(a, dtype=np.int32)


@dataclass(frozen=True, kw_only=True, eq=False)
class CSR:
    """A sparse matrix in compressed sparse row form.

    Attributes
    ----------
    indptr : (R + 1,) int32
        Row ``r``'s entries are ``indptr[r]:indptr[r + 1]``.
    indices : (nnz,) int32
        Column of each entry, ascending within a row.
    data : (nnz,) float64
    shape : (R, N)
    """

    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    shape: tuple[int, int]

    @property
    def nnz(self) -> int:
        return int(self.indptr[-1])

    def take_rows(self, rows: np.ndarray) -> CSR:
        """The matrix of rows ``rows`` (any order, repeats allowed): ``(len(rows), N)``."""
        rows = np.asarray(rows, np.int64).reshape(-1)
        start = self.indptr[:-1].astype(np.int64)[rows]
        count = np.diff(self.indptr).astype(np.int64)[rows]
        ptr = np.zeros(len(rows) + 1, np.int64)
        np.cumsum(count, out=ptr[1:])
        src = np.arange(ptr[-1]) + np.repeat(start - ptr[:-1], count)
        return CSR(indptr=_index_array(ptr, "number of entries"),
                   indices=self.indices[src], data=self.data[src],
                   shape=(len(rows), self.shape[1]))

    def shift_columns(self, offset: int, n_cols: int) -> CSR:
        """The same entries ``offset`` columns to the right, in ``n_cols`` columns."""
        return CSR(indptr=self.indptr,
                   indices=_index_array(self.indices.astype(np.int64) + offset, "columns"),
                   data=self.data, shape=(self.shape[0], int(n_cols)))

    def toarray(self) -> np.ndarray:
        """The dense matrix: ``(R, N)`` float64."""
        out = np.zeros(self.shape)
        rows = np.repeat(np.arange(self.shape[0]), np.diff(self.indptr))
        np.add.at(out, (rows, self.indices), self.data)
        return out


def from_triplets(rows: np.ndarray, cols: np.ndarray, values: np.ndarray,
                  shape: tuple[int, int], *, drop_zeros: bool = True) -> CSR:
    """CSR from one ``(row, col, value)`` entry per matrix position.

    Entries are sorted by row, then column; with ``drop_zeros`` the exact zeros
    are left out (``eliminate_zeros``).  Positions must not repeat.
    """
    rows = np.asarray(rows, np.int64).reshape(-1)
    cols = np.asarray(cols, np.int64).reshape(-1)
    values = np.asarray(values, np.float64).reshape(-1)
    for idx, n, what in ((rows, shape[0], "row"), (cols, shape[1], "column")):
        if len(idx) and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"from_triplets: a {what} index outside 0..{n - 1}")
    if drop_zeros:
        keep = values != 0.0
        rows, cols, values = rows[keep], cols[keep], values[keep]
    order = np.lexsort((cols, rows))
    ptr = np.zeros(shape[0] + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=shape[0]), out=ptr[1:])
    return CSR(indptr=_index_array(ptr, "number of entries"),
               indices=_index_array(cols[order], "columns"),
               data=np.ascontiguousarray(values[order]), shape=(int(shape[0]), int(shape[1])))


def kron(a: CSR, b: CSR) -> CSR:
    """Kronecker product ``a (x) b``: ``(Ra Rb, Na Nb)``.

    Row ``i Rb + k`` holds ``a[i, j] * b[k, l]`` at column ``j Nb + l``, for the
    entries of ``a``'s row ``i`` in order, each with ``b``'s row ``k`` in order
    (ascending columns, as ``scipy.sparse.kron``; the products round the same).
    """
    ra, rb = a.shape[0], b.shape[0]
    ia = np.repeat(np.arange(ra), rb)
    ib = np.tile(np.arange(rb), ra)
    na = np.diff(a.indptr).astype(np.int64)[ia]
    nb = np.diff(b.indptr).astype(np.int64)[ib]
    count = na * nb
    ptr = np.zeros(ra * rb + 1, np.int64)
    np.cumsum(count, out=ptr[1:])
    row = np.repeat(np.arange(ra * rb), count)
    p = np.arange(ptr[-1]) - ptr[row]
    q = nb[row]
    ea = a.indptr[ia].astype(np.int64)[row] + p // q
    eb = b.indptr[ib].astype(np.int64)[row] + p % q
    cols = a.indices[ea].astype(np.int64) * b.shape[1] + b.indices[eb]
    return CSR(indptr=_index_array(ptr, "number of entries"),
               indices=_index_array(cols, "columns"), data=a.data[ea] * b.data[eb],
               shape=(ra * rb, a.shape[1] * b.shape[1]))


def vstack(mats: list[CSR]) -> CSR:
    """The matrices one under the other (same number of columns)."""
    if not mats:
        raise ValueError("vstack of no matrices")
    n_cols = mats[0].shape[1]
    if any(m.shape[1] != n_cols for m in mats):
        raise ValueError("vstack: the matrices have different numbers of columns")
    starts = np.cumsum([0] + [m.nnz for m in mats])
    ptr = np.concatenate([np.zeros(1, np.int64)] + [
        m.indptr[1:].astype(np.int64) + s for m, s in zip(mats, starts[:-1])])
    return CSR(indptr=_index_array(ptr, "number of entries"),
               indices=np.concatenate([m.indices for m in mats]),
               data=np.concatenate([m.data for m in mats]),
               shape=(sum(m.shape[0] for m in mats), n_cols))
