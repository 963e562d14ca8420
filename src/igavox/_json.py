"""JSON conversion of NumPy values, shared by the writers of metadata."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["json_default"]


def json_default(o):
    """``json.dumps(default=...)`` hook: NumPy scalars and arrays, paths, sets."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    raise TypeError(f"{type(o).__name__} is not JSON serializable")
