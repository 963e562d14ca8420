"""The SciPy-free sparse helpers against SciPy (a peer library used only here).

``igavox.spline.csr`` stores the extraction operators and
``igavox.voxelize.intersect.topology`` matches coincident faces, edges and corners
without SciPy; both must give SciPy's results exactly.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from igavox.demos import build as build_demo
from igavox.spline import csr
from igavox.spline.extraction import BezierMesh
from igavox.voxelize.intersect.topology import _components, _pairs


def _random(rng, shape, density):
    m = sp.random(*shape, density=density, random_state=rng, format="csr")
    m.data[rng.random(m.nnz) < 0.1] = 0.0   # explicit zeros, as in extraction
    return m


def _ours(m):
    coo = m.tocoo()
    return csr.from_triplets(coo.row, coo.col, coo.data, m.shape)


def _same(ours, ref):
    ref = ref.tocsr()
    ref.eliminate_zeros()
    ref.sort_indices()
    assert ours.shape == ref.shape
    assert ours.indptr.dtype == np.int32 and ours.indices.dtype == np.int32
    np.testing.assert_array_equal(ours.indptr, ref.indptr)
    np.testing.assert_array_equal(ours.indices, ref.indices)
    np.testing.assert_array_equal(ours.data, ref.data)   # bit for bit


@pytest.mark.parametrize("seed", range(4))
def test_csr_operations_equal_scipy(seed):
    rng = np.random.default_rng(seed)
    a, b, c = (_random(rng, s, d) for s, d in (((7, 9), 0.3), ((5, 4), 0.5), ((3, 6), 0.0)))
    A, B, C = (_ours(m) for m in (a, b, c))
    _same(A, a)
    np.testing.assert_array_equal(A.toarray(), a.toarray())
    # kron of three, as extraction builds a patch's operator (an empty factor too)
    _same(csr.kron(A, csr.kron(B, B)), sp.kron(a, sp.kron(b, b, format="csr"), format="csr"))
    _same(csr.kron(A, C), sp.kron(a, c, format="csr"))
    rows = rng.integers(0, 7, 12)           # any order, repeats
    _same(A.take_rows(rows), a[rows])
    _same(A.take_rows(np.zeros(0, np.int64)), a[np.zeros(0, np.int64)])
    shifted = A.shift_columns(3, 20)
    ref = sp.csr_matrix((a.data, a.indices + 3, a.indptr), shape=(7, 20))
    _same(shifted, ref)
    _same(csr.vstack([A, A.take_rows([2, 0])]), sp.vstack([a, a[[2, 0]]], format="csr"))


def test_csr_rejects_what_it_cannot_hold():
    with pytest.raises(ValueError, match="32-bit"):
        csr.from_triplets([0], [2**31], [1.0], (1, 2**31 + 1))
    for rows, cols in (([0], [3]), ([2], [0]), ([-1], [0])):
        with pytest.raises(ValueError, match="outside"):
            csr.from_triplets(rows, cols, [1.0], (2, 3))
    with pytest.raises(ValueError, match="different numbers of columns"):
        csr.vstack([_ours(sp.eye(2, format="csr")), _ours(sp.eye(3, format="csr"))])


def _scipy_operator(patch, offset, n_cp):
    """One patch's extraction operator built with scipy.sparse, as igavox did before."""
    from igavox.spline.extraction import extraction_operators_1d
    mats, spans = [], []
    for knots, degree, n in zip(patch.knots, patch.degrees, patch.shape):
        s, C = extraction_operators_1d(knots, degree)
        p1 = degree + 1
        rows = np.repeat(np.arange(len(s) * p1), p1)
        cols = (s[:, None, None] - degree + np.arange(p1)[None, None, :]).repeat(p1, 1)
        m = sp.csr_matrix((C.reshape(-1), (rows, cols.reshape(-1))), shape=(len(s) * p1, n))
        m.eliminate_zeros()
        mats.append(m)
        spans.append(s)
    K = sp.kron(mats[0], sp.kron(mats[1], mats[2], format="csr"), format="csr")
    (eu, ev, ew), d = (len(s) for s in spans), patch.degrees
    r = np.arange(K.shape[0]).reshape(eu, d[0] + 1, ev, d[1] + 1, ew, d[2] + 1)
    K = K[r.transpose(0, 2, 4, 1, 3, 5).reshape(-1)]
    return sp.csr_matrix((K.data, K.indices + offset, K.indptr), shape=(K.shape[0], n_cp))


@pytest.mark.parametrize("demo", ["cylinder_shell", "twisted_bar", "heart"])
def test_extraction_operators_equal_scipy_kron(demo):
    model = build_demo(demo)
    mesh = BezierMesh(model)
    for blk in mesh.blocks:
        pids = list(dict.fromkeys(blk.patch.tolist()))
        ref = sp.vstack([_scipy_operator(model.patches[p], model.cp_offsets[p],
                                         mesh.n_control_points) for p in pids], format="csr")
        _same(blk.operator, ref)


def test_pairs_and_components_equal_kdtree_and_csgraph():
    rng = np.random.default_rng(0)
    lattice = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3)
    cases = []
    for trial in range(40):
        n = int(rng.integers(2, 300))
        pts = [rng.random((n, 3)), 0.1 * lattice, rng.integers(0, 4, (n, 3)).astype(float),
               np.round(5 * rng.random((n, 3))) / 5][trial % 4]
        pts = pts + (trial % 2) * rng.normal(0, 1e-13, pts.shape)   # rounding noise
        cases.append((pts, [2e-12, 0.05, 1e-12, 0.3][trial % 4] if trial % 4 != 1 else 2e-12))
    nan = rng.random((30, 3))
    nan[[3, 7]] = np.nan
    cases.append((nan, 0.2))
    # far from the origin across the sweep's direction: the projections are small,
    # their rounding is that of the coordinates (a review found missed pairs here)
    far = np.array([[0.9350724237877682, 7746.782545968956, -6324.552581836589],
                    [0.9350724237885031, 7746.782545968957, -6324.552581836588]])
    u = np.array([1.0, np.sqrt(2.0), np.sqrt(3.0)]) / np.sqrt(6.0)
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    base = 1e4 * side + rng.normal(0, 1.0, (200, 3))
    cases += [(far, 2e-12), (np.concatenate([base, base + rng.normal(0, 5e-13, base.shape)]),
                             2e-12)]
    for pts, r in cases:
        finite = np.flatnonzero(np.isfinite(pts).all(1))
        ref = finite[cKDTree(pts[finite]).query_pairs(r, output_type="ndarray")]
        ref = np.sort(ref.reshape(-1, 2), axis=1)
        ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
        got = _pairs(pts, r)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, ref)
        n = len(pts)
        if len(ref):
            g = sp.coo_matrix((np.ones(len(ref)), (ref[:, 0], ref[:, 1])), shape=(n, n))
            _, lab = connected_components(g, directed=False)
        else:
            lab = np.arange(n)
        smallest = np.full(lab.max() + 1, n)
        np.minimum.at(smallest, lab, np.arange(n))
        np.testing.assert_array_equal(_components(n, ref), smallest[lab])
    assert (_components(4, np.zeros((0, 2), np.int64)) == np.arange(4)).all()


def test_components_of_long_chains_equal_csgraph():
    """Chains in random order (labels must travel far: hooking, not one link per round)."""
    rng = np.random.default_rng(3)
    for n in (2, 1000, 20000):
        perm = rng.permutation(n)
        pairs = np.stack([perm[:-1], perm[1:]], axis=1)
        g = sp.coo_matrix((np.ones(n - 1), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, lab = connected_components(g, directed=False)
        smallest = np.full(lab.max() + 1, n)
        np.minimum.at(smallest, lab, np.arange(n))
        np.testing.assert_array_equal(_components(n, pairs), smallest[lab])
