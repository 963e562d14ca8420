"""The real Sunnybrook left ventricle (Cardiac Atlas Project case SCD0000101).

Ten cine-MRI phases (1, 3, ..., 19 of 20) of a left-ventricle model fitted by
the Cardiac Atlas Project: 40 nodes, 16 elements sharing one element file,
prolate spheroidal coordinates (lambda cubic Hermite x cubic Hermite x linear,
mu and theta trilinear).  :func:`build` reads them through
:func:`igavox.io.cmiss.read` into one 10-frame Bézier model (frame times are
the phase numbers).  Needs the optional extra ``igavox[cmiss]`` and the
shared data folder (``../shared/data/cap_sunnybrook_SCD0000101``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from ..errors import IgavoxError

__all__ = ["build", "find_data", "FOLDER", "ELEMENT_FILE"]

FOLDER = "cap_sunnybrook_SCD0000101"
ELEMENT_FILE = "GlobalHermiteParam.exelem"
_NODE_FILE = re.compile(r"^SCD0000101_(\d+)\.model\.exnode$")


def _candidates(path) -> list[Path]:
    if path is not None:
        p = Path(path)
        return [p, p / FOLDER]
    out = []
    env = os.environ.get("IGAVOX_DATA")
    if env:
        out += [Path(env), Path(env) / FOLDER]
    repo = Path(__file__).resolve().parents[3]
    for base in (Path.cwd(), repo):
        out.append(base.parent / "shared" / "data" / FOLDER)
    return out


def find_data(path=None) -> Path:
    """The folder holding the CAP files.

    Parameters
    ----------
    path : str or path-like, optional
        The CAP folder itself or a data folder containing it.  By default:
        ``$IGAVOX_DATA`` (or its ``cap_sunnybrook_SCD0000101`` subfolder), then
        ``../shared/data/cap_sunnybrook_SCD0000101`` relative to the current
        directory and to the repository.

    Raises
    ------
    IgavoxError
        When no candidate holds ``GlobalHermiteParam.exelem``.
    """
    tried = _candidates(path)
    for d in tried:
        if (d / ELEMENT_FILE).is_file():
            return d
    raise IgavoxError("CAP demo data not found (looked for " + ELEMENT_FILE + " in "
                      + ", ".join(str(d) for d in tried)
                      + "); pass path=... or set IGAVOX_DATA to the shared data folder")


def build(path=None, **options):
    """Load the ten CAP phases as one time-varying Bézier model.

    Parameters
    ----------
    path : str or path-like, optional
        See :func:`find_data`.
    **options
        Passed to :func:`igavox.io.cmiss.read` (``degree``, ``tolerance``, ...).

    Returns
    -------
    Model
        16 patches, one frame per phase, ``times`` = phase numbers
        (1, 3, ..., 19), ``metadata["phases"]`` the same as integers.
    """
    folder = find_data(path)
    found = sorted(((int(m.group(1)), folder / f) for f in os.listdir(folder)
                    if (m := _NODE_FILE.match(f))))
    if not found:
        raise IgavoxError(f"{folder}: no SCD0000101_<phase>.model.exnode files")
    from ..io.cmiss import read
    phases = [p for p, _ in found]
    model = read([str(f) for _, f in found], elements=str(folder / ELEMENT_FILE),
                 times=phases, **options)
    model.metadata["phases"] = phases
    model.metadata["demo"] = "cap"
    model.metadata.setdefault("time_unit", "cine phase (20 per cardiac cycle)")
    return model
