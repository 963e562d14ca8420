"""Ray–face intersection: the crossings of a frame's boundary faces with the ray grid.

:func:`~.faces.find_crossings` prepares the faces in ray coordinates, runs
the paper's Newton method (:mod:`.newton`) or the watertight rasterization of
a certified tessellation (:mod:`.tessellate`, :mod:`.chord_bounds`,
:mod:`.edges`, :mod:`.watertight`), reports every hit of a shared face for
each of its copies (:mod:`.topology`) and orders the crossings along each ray
(:mod:`.order`) into :class:`~.crossings.Crossings`.
"""

from .crossings import Crossings
from .faces import DEFAULT_METHOD, METHODS, find_crossings, watertight_mesh

__all__ = ["Crossings", "find_crossings", "watertight_mesh", "METHODS", "DEFAULT_METHOD"]
