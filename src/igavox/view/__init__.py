"""The view spec shared by the renderers (docs/view.md).

``igavox.view.ViewSpec`` says what is drawn (camera, field or labels,
colormap, range, opacity, planes, shading, frames); :func:`resolve` fills in
the defaults that depend on a store, :func:`transfer_function` and
:func:`label_table` build the colour/opacity tables that both the offline
ray caster (``igavox.render``) and the WebGL viewer use.

``igavox.view(store)`` (calling the package) opens the interactive viewer
(``igavox.viewer.widget.view``) where that is installed.
"""

import sys
import types

from .defaults import DEFAULT_SIZE, camera_basis, default_view, mean_chord, resolve
from .spec import (COLORMAP_PRESETS, OPACITY_PRESETS, SPEC_VERSION, Camera, FrameRange,
                   LabelStyle, Plane, Shading, ViewSpec, parse_color)
from .tables import (TABLE_SIZE, TransferFunction, colormap_table, label_table,
                     opacity_weights, transfer_function, visible_patches)

__all__ = ["ViewSpec", "Camera", "Plane", "Shading", "LabelStyle", "FrameRange",
           "SPEC_VERSION", "COLORMAP_PRESETS", "OPACITY_PRESETS", "TABLE_SIZE",
           "resolve", "default_view", "transfer_function", "TransferFunction",
           "colormap_table", "opacity_weights", "label_table", "visible_patches",
           "mean_chord", "camera_basis", "parse_color", "DEFAULT_SIZE"]


class _CallableModule(types.ModuleType):
    # ``igavox.view(store)`` is the Jupyter entry point; the widget
    # lives in its own module (the viewer's), loaded only when called
    def __call__(self, store, **options):
        """Show the interactive viewer of ``store``; see ``igavox.viewer.widget.view``."""
        try:
            from ..viewer.widget import view
        except ImportError as exc:
            from ..errors import IgavoxError
            raise IgavoxError(f"the interactive viewer is not available ({exc})") from None
        return view(store, **options)


sys.modules[__name__].__class__ = _CallableModule
