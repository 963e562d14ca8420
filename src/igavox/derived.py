"""Derived scalars of vector and symmetric-tensor fields.

Arrays in, arrays out: every function takes values with the component axis
last and returns one scalar per point.  Magnitude and von Mises are
non-linear, so they must be applied to values *evaluated at points* (voxel
centres, Gauss points), never to spline coefficients; components and the
first invariant are linear and commute with evaluation (the second and third
invariants are not).

Quantity names, as used on the command line (``--field stress:von_mises``):

========================  =======================================================
``magnitude``             Euclidean norm of a vector; Frobenius norm of a tensor
``x`` ``y`` ``z``         a vector component
``xx`` ``yy`` ... ``xy``  a tensor component (Voigt order xx, yy, zz, yz, xz, xy)
``i1`` (``trace``)        first invariant of a tensor
``i2``                    second invariant (sum of the principal 2x2 minors)
``i3`` (``det``)          third invariant, the determinant
``von_mises``             sqrt(3 J2) of a tensor
========================  =======================================================
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .jit import HOT_EXACT

from .errors import ModelError
from .model import TENSOR_COMPONENTS, VECTOR_COMPONENTS

__all__ = ["QUANTITIES", "derive", "magnitude", "first_invariant", "second_invariant",
           "third_invariant", "von_mises",
           "is_linear", "parse_field_spec", "quantity_code", "derive_point"]

QUANTITIES = {
    "scalar": ("value",),
    "vector": ("magnitude",) + VECTOR_COMPONENTS,
    "tensor": ("magnitude", "i1", "trace", "i2", "i3", "det", "von_mises") + TENSOR_COMPONENTS,
}
_LINEAR = {"value", "i1", "trace"} | set(VECTOR_COMPONENTS) | set(TENSOR_COMPONENTS)


def magnitude(values: np.ndarray) -> np.ndarray:
    """Norm of vectors ``(..., 3)`` or Frobenius norm of Voigt tensors ``(..., 6)``."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape[-1] == 6:
        return np.sqrt((v[..., :3] ** 2).sum(-1) + 2.0 * (v[..., 3:] ** 2).sum(-1))
    return np.sqrt((v ** 2).sum(-1))


def first_invariant(values: np.ndarray) -> np.ndarray:
    """Trace of Voigt tensors ``(..., 6)``."""
    v = np.asarray(values, dtype=np.float64)
    return v[..., 0] + v[..., 1] + v[..., 2]


def second_invariant(values: np.ndarray) -> np.ndarray:
    """``xx yy + yy zz + zz xx - yz^2 - xz^2 - xy^2`` of Voigt tensors ``(..., 6)``."""
    v = np.asarray(values, dtype=np.float64)
    xx, yy, zz, yz, xz, xy = (v[..., i] for i in range(6))
    return xx * yy + yy * zz + zz * xx - yz ** 2 - xz ** 2 - xy ** 2


def third_invariant(values: np.ndarray) -> np.ndarray:
    """Determinant of Voigt tensors ``(..., 6)``."""
    v = np.asarray(values, dtype=np.float64)
    xx, yy, zz, yz, xz, xy = (v[..., i] for i in range(6))
    return xx * yy * zz + 2.0 * yz * xz * xy - xx * yz ** 2 - yy * xz ** 2 - zz * xy ** 2


def von_mises(values: np.ndarray) -> np.ndarray:
    """Von Mises equivalent ``sqrt(3 J2)`` of Voigt tensors ``(..., 6)``.

    ``sqrt(((s_xx - s_yy)^2 + (s_yy - s_zz)^2 + (s_zz - s_xx)^2) / 2
    + 3 (s_yz^2 + s_xz^2 + s_xy^2))``.
    """
    v = np.asarray(values, dtype=np.float64)
    flat = np.ascontiguousarray(v.reshape(-1, 6))
    out = np.empty(flat.shape[0])
    _von_mises(flat, out)  # one pass instead of a dozen NumPy temporaries
    return out.reshape(v.shape[:-1])


@njit(parallel=True, cache=True)
def _von_mises(v, out):
    for i in prange(v.shape[0]):
        out[i] = derive_point(v[i], 6, CODE_VON_MISES, 0)


def is_linear(quantity: str) -> bool:
    """Whether the quantity commutes with spline evaluation."""
    return quantity in _LINEAR


def derive(values: np.ndarray, kind: str, quantity: str) -> np.ndarray:
    """One scalar per point from field values.

    Parameters
    ----------
    values : (..., C) float64
        ``C`` = 1, 3 or 6 for kind scalar, vector, tensor.
    kind : {"scalar", "vector", "tensor"}
    quantity : str
        One of :data:`QUANTITIES` ``[kind]``.

    Returns
    -------
    (...,) float64
    """
    if quantity not in QUANTITIES.get(kind, ()):
        raise ModelError(f"quantity {quantity!r} is not defined for a {kind} field; "
                         f"choose one of {', '.join(QUANTITIES.get(kind, ()))}")
    v = np.asarray(values, dtype=np.float64)
    if quantity == "value":
        return v[..., 0]
    if quantity == "magnitude":
        return magnitude(v)
    if quantity in ("i1", "trace"):
        return first_invariant(v)
    if quantity == "i2":
        return second_invariant(v)
    if quantity in ("i3", "det"):
        return third_invariant(v)
    if quantity == "von_mises":
        return von_mises(v)
    names = VECTOR_COMPONENTS if kind == "vector" else TENSOR_COMPONENTS
    return v[..., names.index(quantity)]


# codes of the derived quantities for the fused voxel kernels (see derive_point)
CODE_COMPONENT, CODE_MAGNITUDE, CODE_TRACE, CODE_VON_MISES, CODE_I2, CODE_I3 = 0, 1, 2, 3, 4, 5


def quantity_code(kind: str, quantity: str) -> tuple[int, int]:
    """``(code, component)`` of a quantity for :func:`derive_point`."""
    if quantity not in QUANTITIES.get(kind, ()):
        raise ModelError(f"quantity {quantity!r} is not defined for a {kind} field")
    if quantity == "value":
        return CODE_COMPONENT, 0
    if quantity == "magnitude":
        return CODE_MAGNITUDE, 0
    if quantity in ("i1", "trace"):
        return CODE_TRACE, 0
    if quantity == "i2":
        return CODE_I2, 0
    if quantity in ("i3", "det"):
        return CODE_I3, 0
    if quantity == "von_mises":
        return CODE_VON_MISES, 0
    names = VECTOR_COMPONENTS if kind == "vector" else TENSOR_COMPONENTS
    return CODE_COMPONENT, names.index(quantity)


@njit(**HOT_EXACT)
def derive_point(v, n, code, comp):
    """One derived scalar of the ``n`` values ``v[:n]`` of one point (the twin of
    :func:`derive` for the kernels that evaluate, derive and store in one pass)."""
    if code == CODE_COMPONENT:
        return v[comp]
    if code == CODE_MAGNITUDE:
        s = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if n == 6:
            s += 2.0 * (v[3] * v[3] + v[4] * v[4] + v[5] * v[5])
        return math.sqrt(s)
    if code == CODE_TRACE:
        return v[0] + v[1] + v[2]
    xx, yy, zz, yz, xz, xy = v[0], v[1], v[2], v[3], v[4], v[5]
    if code == CODE_I2:
        return xx * yy + yy * zz + zz * xx - yz * yz - xz * xz - xy * xy
    if code == CODE_I3:
        return (xx * yy * zz + 2.0 * yz * xz * xy - xx * yz * yz - yy * xz * xz
                - zz * xy * xy)
    return math.sqrt(0.5 * ((xx - yy) ** 2 + (yy - zz) ** 2 + (zz - xx) ** 2)
                   + 3.0 * (yz * yz + xz * xz + xy * xy))


def parse_field_spec(spec: str, fields: dict) -> tuple[str, str]:
    """``"stress:von_mises"`` -> ``("stress", "von_mises")``; bare names keep all components.

    Raises
    ------
    ModelError
        Unknown field or quantity; the message lists what exists.
    """
    name, _, quantity = spec.partition(":")
    if name not in fields:
        raise ModelError(f"no field {name!r}; the model has "
                         f"{', '.join(fields) if fields else 'no fields'}")
    if quantity:
        kind = fields[name].kind
        if quantity not in QUANTITIES[kind]:
            raise ModelError(f"field {name!r} ({kind}): no quantity {quantity!r}; choose "
                             f"one of {', '.join(QUANTITIES[kind])}")
    return name, quantity
