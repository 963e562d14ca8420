"""What the adapters share: lazy imports, a missing library, demos through igavox.load."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import igavox
from igavox.errors import FormatError, IgavoxError
from igavox.io.adapters._common import require


def test_import_igavox_imports_no_adapter_library():
    code = ("import sys, igavox; "
            "print([m for m in ('geomdl', 'splinepy', 'pygismo', 'nutils') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
    assert all(callable(getattr(igavox, f"from_{n}"))
               for n in ("geomdl", "splinepy", "pygismo", "nutils"))


def test_a_missing_library_names_the_extra():
    with pytest.raises(IgavoxError, match=r"pip install 'igavox\[nolib\]'"):
        require("igavox_no_such_library", "nolib", "igavox.from_nolib")


def test_load_builds_a_demo_like_the_command_line():
    from igavox.demos import build
    m = igavox.load("demo:cube")
    ref = build("cube")
    assert m.source == ref.source and m.n_frames == ref.n_frames
    for t in range(m.n_frames):
        assert np.array_equal(m.control_points(t), ref.control_points(t))
    with pytest.raises(IgavoxError, match="unknown demo 'nope'"):
        igavox.load("demo:nope")
    with pytest.raises(FormatError, match="does not apply to a demo"):
        igavox.load("demo:cube", format="gismo")
