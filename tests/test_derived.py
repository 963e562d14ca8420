"""Derived scalars against closed forms and invariance under rotation."""

import numpy as np
import pytest

from igavox.derived import (derive, first_invariant, magnitude, second_invariant,
                            third_invariant, von_mises)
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
    for f in (von_mises, first_invariant, second_invariant, third_invariant, magnitude):
        assert f(_voigt(R)) == pytest.approx(f(_voigt(S)), rel=1e-12)
    # the invariants from the eigenvalues (independent of the Voigt formulas)
    e = np.linalg.eigvalsh(S)
    assert second_invariant(_voigt(S)) == pytest.approx(e[0] * e[1] + e[1] * e[2] + e[2] * e[0])
    assert third_invariant(_voigt(S)) == pytest.approx(np.linalg.det(S))
    assert derive(_voigt(S)[None], "tensor", "det") == pytest.approx([np.prod(e)])
    # J2 = I1^2 / 3 - I2, so von Mises = sqrt(3 J2)
    i1, i2 = first_invariant(_voigt(S)), second_invariant(_voigt(S))
    assert von_mises(_voigt(S)) == pytest.approx(np.sqrt(i1 ** 2 - 3 * i2), rel=1e-12)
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
