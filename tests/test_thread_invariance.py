"""Results do not depend on BLAS, OpenMP or numba thread counts.

A Dask worker runs with one BLAS thread, the driver with one per core; a store
resumed on another machine of the same architecture continues one written
here.  Both are only bit-identical when nothing on the model path sums in an
order that the thread count decides.  Three kinds of check:

* a static scan of igavox's source for NumPy calls that hand work to BLAS or
  LAPACK (``@``, ``dot``, ``tensordot``, ``einsum(optimize=True)``,
  ``linalg.inv`` ...), which must go through :mod:`igavox.linalg` instead;
* :mod:`igavox.linalg` against NumPy's BLAS-backed twins;
* demo builds and voxelize runs in subprocesses under varied thread settings,
  compared bit for bit.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from igavox import linalg

from _stores import store_arrays
from conftest import ROOT, SHARED, requires_shared

SRC = ROOT / "src" / "igavox"
PROBE = str(Path(__file__).with_name("_thread_probe.py"))
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
               "NUMBA_NUM_THREADS")


# ------------------------------------------------------------------ static scan
#: NumPy functions that call BLAS or LAPACK whatever their arguments
_BLAS_CALLS = {"dot", "matmul", "tensordot", "inner", "vdot", "kron"}


def _dotted(node) -> str:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return ".".join(reversed(parts))


def blas_calls(source: str) -> list[tuple[int, str]]:
    """``(line, what)`` of every BLAS- or LAPACK-backed NumPy operation in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.MatMult):
            found.append((node.lineno, "the @ operator"))
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        head, _, last = name.rpartition(".")
        kw = {k.arg: k.value for k in node.keywords}
        if head in ("np", "numpy") and last in _BLAS_CALLS:
            found.append((node.lineno, name))
        elif ".linalg" in f".{head}" and head.split(".")[0] in ("np", "numpy"):
            # norm along an axis is sqrt(add.reduce(x * x)); every other linalg call,
            # and norm of a flattened array (BLAS dot), goes to BLAS or LAPACK
            if not (last == "norm" and "axis" in kw):
                found.append((node.lineno, name))
        elif ".polynomial" in f".{head}" and head.split(".")[0] in ("np", "numpy"):
            found.append((node.lineno, name + " (companion-matrix eigenvalues)"))
        elif last == "einsum" and head in ("np", "numpy"):
            opt = kw.get("optimize")
            if opt is not None and not (isinstance(opt, ast.Constant) and opt.value is False):
                found.append((node.lineno, "einsum(optimize=...) (tensordot, BLAS)"))
    return sorted(found)


def test_the_scan_finds_each_kind_of_blas_call():
    src = "\n".join(["import numpy as np", "a @ b", "a @= b", "np.dot(a, b)",
                     "np.linalg.inv(a)", "np.linalg.norm(v)", "np.linalg.norm(v, axis=1)",
                     "np.einsum('ij,jk', a, b, optimize=True)",
                     "np.einsum('ij,jk', a, b, optimize=False)", "np.einsum('ij,jk', a, b)",
                     "np.polynomial.legendre.leggauss(4)", "numpy.tensordot(a, b)",
                     "linalg.matmul(a, b)"])
    lines = [line for line, _ in blas_calls(src)]
    assert lines == [2, 3, 4, 5, 6, 8, 11, 12]


def test_no_blas_or_lapack_on_the_model_path():
    """Every BLAS-backed operation in igavox's source goes through igavox.linalg."""
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        if path == SRC / "linalg.py":
            continue
        for line, what in blas_calls(path.read_text()):
            bad.append(f"{path.relative_to(ROOT)}:{line}: {what}")
    assert bad == [], "\n".join(bad)


# ------------------------------------------------------------------ the twins
def test_linalg_agrees_with_numpy():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(4, 5, 3, 3))
    B = rng.normal(size=(4, 5, 3, 2))
    np.testing.assert_allclose(linalg.matmul(A, B), A @ B, rtol=1e-14, atol=1e-14)
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(linalg.matvec(A, v), np.einsum("...ij,...j", A, v),
                               rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(linalg.dot(v, v), (v * v).sum(-1), rtol=1e-15)
    np.testing.assert_allclose(linalg.norm(v), np.linalg.norm(v, axis=-1), rtol=1e-15)
    np.testing.assert_allclose(linalg.det3(A), np.linalg.det(A), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(linalg.inv3(A), np.linalg.inv(A), rtol=1e-10, atol=1e-12)
    M = rng.normal(size=(9, 9)) + 3 * np.eye(9)
    np.testing.assert_allclose(linalg.inv(M), np.linalg.inv(M), rtol=1e-12, atol=1e-13)
    P = np.zeros((3, 3))
    P[0, 1] = P[1, 2] = P[2, 0] = 1.0           # needs pivoting
    np.testing.assert_array_equal(linalg.inv(P), P.T)
    with pytest.raises(ValueError, match="singular"):
        linalg.inv(np.ones((3, 3)))
    mats = [rng.normal(size=(m, n)) for m, n in ((5, 3), (4, 2), (6, 4))]
    x = rng.normal(size=(2, 3, 2, 4, 3))
    want = np.einsum("ai,bj,ck,tijkx->tabcx", *mats, x, optimize=True)
    np.testing.assert_allclose(linalg.tensor_apply(mats, x, (1, 2, 3)), want,
                               rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 16, 33, 64])
def test_gauss_legendre_integrates_polynomials_exactly(n):
    x, w = linalg.gauss_legendre(n)
    X, W = np.polynomial.legendre.leggauss(n)
    np.testing.assert_allclose(x, X, rtol=0, atol=4e-16)
    # leggauss's own weights are off by up to 5e-14 of the largest at n = 64
    np.testing.assert_allclose(w, W, rtol=0, atol=1e-13 * W.max())
    assert np.all(np.diff(x) > 0) and np.array_equal(x, -x[::-1])
    for k in range(2 * n):          # exact for degree 2n - 1
        exact = 0.0 if k % 2 else 2.0 / (k + 1)
        assert abs(float(np.sum(w * x ** k)) - exact) < 1e-14 * max(1, n / 8)


# ------------------------------------------------------------------ subprocesses
def _env(**threads):
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env.update({k: str(v) for k, v in threads.items()})
    return env


def _probe(args, **threads):
    r = subprocess.run([sys.executable, PROBE, *args], env=_env(**threads),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    return lines[:-1], json.loads(lines[-1])


BLAS_SETTINGS = [{}, {"OPENBLAS_NUM_THREADS": 1, "OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1},
                 {"OPENBLAS_NUM_THREADS": 2, "OMP_NUM_THREADS": 2, "MKL_NUM_THREADS": 2}]
DEMOS = ["heart", "aorta", "cube", "cylinder_shell", "torus_section", "twisted_bar"]


def test_demo_builds_do_not_depend_on_blas_threads():
    runs = [_probe(["demos", *DEMOS], **s) for s in BLAS_SETTINGS]
    used = [info["blas"] for _, info in runs]
    assert [1] in used and [2] in used, used     # the settings took effect
    for (digests, _), s in zip(runs[1:], BLAS_SETTINGS[1:]):
        assert digests == runs[0][0], s


@requires_shared
def test_cap_build_does_not_depend_on_blas_threads():
    pytest.importorskip("cmlibs.zinc")
    cap = str(SHARED / "cap_sunnybrook_SCD0000101")
    runs = [_probe(["demos", "cap"], PROBE_CAP=cap, **s) for s in BLAS_SETTINGS[1:]]
    assert runs[0][0] == runs[1][0]


def _arrays(path):
    arrays, meta = store_arrays(path)
    out = {k: np.ascontiguousarray(a).view(np.uint8) for k, a in arrays.items()}
    records = [{k: v for k, v in r.items() if k != "timings"} for r in meta["frames"]]
    return out, records, meta["field_stats"]


NUMBA_SETTINGS = [{"NUMBA_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1},
                  {"NUMBA_NUM_THREADS": 2},
                  {"NUMBA_NUM_THREADS": 3, "OPENBLAS_NUM_THREADS": 2}]


@pytest.mark.parametrize("model, res, frames, interp", [
    ("heart", 24, "0:3", "exact"), ("heart", 20, "5:7", "shepard"),
    ("aorta", 28, "0:2", "exact")])
def test_voxelize_does_not_depend_on_thread_counts(tmp_path, model, res, frames, interp):
    stores = []
    for i, s in enumerate(NUMBA_SETTINGS):
        path = str(tmp_path / f"s{i}.zarr")
        _, info = _probe(["voxelize", path, model, str(res), frames, interp], **s)
        assert info["numba"] == s["NUMBA_NUM_THREADS"]
        stores.append(_arrays(path))
    ref_arrays, ref_records, ref_stats = stores[0]
    inside = ref_arrays["labels/patches/0"] != 0
    assert inside.any() and not inside.all()
    for (arrays, records, stats), s in zip(stores[1:], NUMBA_SETTINGS[1:]):
        assert sorted(arrays) == sorted(ref_arrays)
        for name, a in ref_arrays.items():
            assert np.array_equal(a, arrays[name]), (name, s)
        assert records == ref_records, s
        assert stats == ref_stats, s


@requires_shared
def test_voxelize_of_a_gismo_model_does_not_depend_on_thread_counts(tmp_path):
    model = "gismo:" + str(SHARED / "gsElasticity" / "springMP.xml")
    stores = []
    for i, s in enumerate(NUMBA_SETTINGS[:2]):
        path = str(tmp_path / f"g{i}.zarr")
        _probe(["voxelize", path, model, "40", "0:1", "exact"], **s)
        stores.append(_arrays(path))
    for name, a in stores[0][0].items():
        assert np.array_equal(a, stores[1][0][name]), name
    assert stores[0][1] == stores[1][1]
