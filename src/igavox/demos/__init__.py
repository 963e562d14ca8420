"""Built-in demo models, deterministic, each with analytic truth for the tests.

``igavox.demos.build(name, **options)`` builds one; :data:`DEMOS` lists them.
Each entry is ``"module:function"`` inside this package, imported lazily so
that building the small shapes never pays for the heart or the aorta.
"""

from __future__ import annotations

import importlib

__all__ = ["DEMOS", "build", "names"]

#: name -> (module:function, one-line description)
DEMOS: dict[str, tuple[str, str]] = {
    "heart": ("heart:build", "cardiac-like shell, 162 tricubic-Hermite elements, 200 frames, "
                             "Green-Lagrange strain at 3x3x3 Gauss points"),
    "aorta": ("aorta:build", "aortic root and arch, 27 quadratic NURBS patches, ~146k control "
                             "points, 161 frames, velocity and pressure"),
    "cube": ("shapes:cube", "unit cube, trilinear"),
    "cylinder_shell": ("shapes:cylinder_shell", "thick rational cylinder shell (quadratic NURBS)"),
    "torus_section": ("shapes:torus_section", "quarter torus section (rational)"),
    "twisted_bar": ("shapes:twisted_bar", "bar twisted about its axis (cubic B-spline)"),
    "cap": ("cap:build", "real Sunnybrook left ventricle (CAP SCD0000101), 10 cardiac phases, "
                         "needs igavox[cmiss] and the shared data"),
}


def names() -> list[str]:
    return list(DEMOS)


def build(name: str, **options):
    """Build demo ``name`` (see :data:`DEMOS`) and return its Model."""
    from ..errors import IgavoxError
    if name not in DEMOS:
        raise IgavoxError(f"unknown demo {name!r}; choose one of {', '.join(DEMOS)}")
    mod, func = DEMOS[name][0].split(":")
    return getattr(importlib.import_module(f".{mod}", __name__), func)(**options)
