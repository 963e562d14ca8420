"""Adapters: objects of other spline and IGA libraries to an igavox Model, exactly.

One module per library (:mod:`.geomdl`, :mod:`.splinepy`, :mod:`.pygismo`,
:mod:`.nutils`), each with one public ``from_*`` function that
:mod:`igavox` re-exports lazily.  Modules never import each other; the few
things they share (frame and field assembly, error wording) live in
:mod:`._common`.  An adapter copies knots, degrees, weights and control
points; it never samples or fits, and it raises :class:`~igavox.errors.ModelError`
for anything it cannot represent exactly.  See docs/adapters.md.
"""
