"""The offline ray caster (numba, all cores): images and movies of a voxel store.

``render_frame(store, spec)`` draws one frame of a :class:`~igavox.view.ViewSpec`
as an ``(H, W, 3)`` uint8 image with the colour bar and the time label;
:class:`Renderer` keeps the resolved view across frames; :func:`raycast`
is the bare ray caster on arrays.  The conventions (shared with the WebGL
viewer) are in docs/view.md; ``igavox render`` writes PNGs and movies.
"""

from .raycast import EARLY_STOP, Renderer, raycast, render_frame, to_rgb8

__all__ = ["render_frame", "Renderer", "raycast", "to_rgb8", "EARLY_STOP"]
