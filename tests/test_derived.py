"""Derived scalars against closed forms and invariance under rotation."""

import numpy as np
import pytest

from igavox.derived import derive, first_invariant, magnitude, von_mises
from igavox.errors import ModelError


def _voigt(S):
    return np.array([S[0, 0], S[1, 1], S[2, 2], S[1, 2], S[0, 2], S[0, 1]])


def test_von_mises_closed_forms():
    assert von_mises(_voigt(np.diag([7.0, 0, 0]))) == pytest.approx(7.0)  # uniaxial
    tau = 2.5
    shear = np.zeros((3, 3))
    shear[0, 1] = shear[1, 0] = tau
    assert von_mises(_voigt(shear)) == pytest.approx(np.sqrt(3) * tau)
    assert von_mises(_voigt(3.0 * np.eye(3))) == pytest.approx(0.0, abs=1e-14)  # hydrostatic


def test_invariants_do_not_depend_on_the_frame():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    S = A + A.T
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = Q @ S @ Q.T
    for f in (von_mises, first_invariant, magnitude):
        assert f(_voigt(R)) == pytest.approx(f(_voigt(S)), rel=1e-12)
    assert magnitude(_voigt(S)) == pytest.approx(np.linalg.norm(S))
    assert first_invariant(_voigt(S)) == pytest.approx(np.trace(S))


def test_derive_components_and_errors():
    v = np.array([[3.0, 4.0, 12.0]])
    assert derive(v, "vector", "magnitude") == pytest.approx([13.0])
    assert derive(v, "vector", "y") == pytest.approx([4.0])
    t = np.arange(6.0)[None]
    assert derive(t, "tensor", "yz") == pytest.approx([3.0])
    with pytest.raises(ModelError, match="not defined for a vector field"):
        derive(v, "vector", "von_mises")
