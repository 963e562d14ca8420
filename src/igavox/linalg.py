"""Dense algebra with a fixed summation order: the same bits for any BLAS and thread count.

NumPy's ``@``, ``dot``, ``tensordot``, ``einsum(..., optimize=True)`` and
``linalg.inv`` / ``det`` / ``eigvalsh`` hand their work to BLAS and LAPACK,
whose blocking, and with it the order in which a sum's terms are added,
changes with the library, its version and its thread count (OpenBLAS splits
the work differently for one thread and for two).  A value that ends up in a
store, an export or an image would then depend on the machine's thread
settings, and a Dask worker (one BLAS thread) would write other bits than the
driver (one per core).  Everything on the model path goes through these
functions instead: NumPy's own ``einsum`` loops (``optimize=False`` never
calls BLAS), elementwise products and pairwise sums, whose order is fixed by
the array shapes alone.  They are meant for small matrices and short
contractions; none of them is on a voxel-sized hot path.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["matmul", "matvec", "dot", "norm", "det3", "inv3", "inv", "tensor_apply",
           "gauss_legendre"]


def matmul(a, b) -> np.ndarray:
    """``a @ b`` with broadcasting over leading axes.

    Parameters
    ----------
    a : (..., n, k) float64
    b : (..., k, m) float64

    Returns
    -------
    (..., n, m) float64
    """
    return np.einsum("...ij,...jk->...ik", a, b, optimize=False)


def matvec(a, x) -> np.ndarray:
    """``a @ x`` for a vector ``x``: ``(..., n, k), (..., k) -> (..., n)``."""
    return np.einsum("...ij,...j->...i", a, x, optimize=False)


def dot(a, b) -> np.ndarray:
    """Inner product over the last axis: ``(..., k), (..., k) -> (...)``."""
    return np.einsum("...i,...i->...", a, b, optimize=False)


def norm(x, axis: int = -1) -> np.ndarray:
    """Euclidean norm along ``axis`` (``np.linalg.norm`` of a 1-d array calls BLAS ``dot``)."""
    x = np.asarray(x, dtype=np.float64)
    return np.sqrt(np.sum(x * x, axis=axis))


def det3(a) -> np.ndarray:
    """Determinants of 3x3 matrices by the cofactors of the first row: ``(..., 3, 3) -> (...)``."""
    a = np.asarray(a, dtype=np.float64)
    return (a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
            - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
            + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]))


def inv3(a) -> np.ndarray:
    """Inverses of 3x3 matrices, adjugate over determinant: ``(..., 3, 3) -> (..., 3, 3)``.

    Singular matrices give ``inf``/``nan`` entries; callers check :func:`det3` first.
    """
    a = np.asarray(a, dtype=np.float64)
    out = np.empty(a.shape)
    for i in range(3):
        for j in range(3):
            # cofactor C[j, i] (the adjugate is the transposed cofactor matrix)
            r0, r1 = [r for r in range(3) if r != j]
            c0, c1 = [c for c in range(3) if c != i]
            minor = a[..., r0, c0] * a[..., r1, c1] - a[..., r0, c1] * a[..., r1, c0]
            out[..., i, j] = minor if (i + j) % 2 == 0 else -minor
    with np.errstate(divide="ignore", invalid="ignore"):
        return out / det3(a)[..., None, None]


def inv(a) -> np.ndarray:
    """Inverse of one small square matrix by Gauss-Jordan elimination with partial pivoting.

    Parameters
    ----------
    a : (n, n) float64

    Raises
    ------
    ValueError
        ``a`` is not square or is singular to working precision.
    """
    a = np.array(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"inv needs a square matrix, got shape {a.shape}")
    n = a.shape[0]
    m = np.concatenate([a, np.eye(n)], axis=1)
    scale = float(np.abs(a).max(initial=0.0))
    for k in range(n):
        p = k + int(np.argmax(np.abs(m[k:, k])))
        if not abs(m[p, k]) > 1e-14 * scale:
            raise ValueError("matrix is singular to working precision")
        if p != k:
            m[[k, p]] = m[[p, k]]
        m[k] = m[k] / m[k, k]
        others = np.arange(n) != k
        m[others] -= m[others, k, None] * m[k][None, :]
    return m[:, n:].copy()


def tensor_apply(mats, x, axes) -> np.ndarray:
    """Apply one matrix along each of several axes: ``y[.., a, ..] = sum_i M[a, i] x[.., i, ..]``.

    The twin of ``np.einsum("ai,bj,ck,...ijk...->...abc...", *mats, x, optimize=True)``
    (one axis at a time, the cheap order), in NumPy's own loops.

    Parameters
    ----------
    mats : sequence of (m_d, n_d) float64
    x : array with ``x.shape[axes[d]] == n_d``
    axes : sequence of int, one per matrix
    """
    y = np.asarray(x, dtype=np.float64)
    for M, axis in zip(mats, axes):
        M = np.asarray(M, np.float64)
        # the contracted axis first and contiguous: whole contiguous slices at a time
        ys = np.ascontiguousarray(np.moveaxis(y, axis, 0))
        if M.ndim != 2 or M.shape[1] != ys.shape[0]:
            raise ValueError(f"matrix of shape {M.shape} does not apply to an axis of "
                             f"length {ys.shape[0]}")
        out = np.empty((M.shape[0],) + ys.shape[1:])
        for a in range(M.shape[0]):          # terms added in the order i = 0, 1, ...
            np.multiply(ys[0], M[a, 0], out=out[a])
            for i in range(1, M.shape[1]):
                out[a] += M[a, i] * ys[i]
        y = np.moveaxis(out, 0, axis)
    return y


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre points and weights on [-1, 1], by Newton on the three-term recurrence.

    ``np.polynomial.legendre.leggauss`` starts from the eigenvalues of the
    companion matrix (LAPACK); this starts from the classical asymptotic guess
    and iterates to the fixed point, so the bits depend on ``n`` alone.  Agrees
    with ``leggauss`` to a few units in the last place.

    Returns
    -------
    points : (n,) float64, increasing
    weights : (n,) float64
    """
    if n < 1:
        raise ValueError(f"gauss_legendre needs n >= 1, got {n}")
    k = np.arange(1, n + 1, dtype=np.float64)
    x = -np.cos(math.pi * (k - 0.25) / (n + 0.5))
    for _ in range(100):
        p, dp = _legendre(n, x)
        dx = p / dp
        x = x - dx
        if np.all(np.abs(dx) <= 1e-16 * np.maximum(1.0, np.abs(x))):
            break
    p, dp = _legendre(n, x)
    w = 2.0 / ((1.0 - x * x) * dp * dp)
    # symmetric about 0 and summing to 2 exactly, as the rule is
    x = (x - x[::-1]) / 2.0
    w = (w + w[::-1]) / 2.0
    return x, w * (2.0 / w.sum())


def _legendre(n: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P_n(x)`` and ``P_n'(x)`` by Bonnet's recurrence."""
    p0 = np.ones_like(x)
    p1 = x.copy()
    for j in range(2, n + 1):
        p0, p1 = p1, ((2 * j - 1) * x * p1 - (j - 1) * p0) / j
    if n == 1:
        return p1, np.ones_like(x)
    return p1, n * (x * p1 - p0) / (x * x - 1.0)
