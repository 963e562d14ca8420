"""The browser viewer: ``igavox view STORE`` (an aiohttp server and WebGL2 ES
modules in ``static/``) and the Jupyter widget ``igavox.view(store)``.

See docs/viewer.md.  ``server`` needs aiohttp, ``widget`` anywidget (the
``jupyter`` extra); neither is imported until used.
"""

__all__ = ["ViewerServer", "make_app", "view", "ViewerWidget"]


def __getattr__(name):
    if name in ("ViewerServer", "make_app"):
        from . import server
        return getattr(server, name)
    if name in ("view", "ViewerWidget"):
        from . import widget
        return getattr(widget, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
