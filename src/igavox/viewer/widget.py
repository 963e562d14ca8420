"""``igavox.view(store)``: the viewer inline in Jupyter, as an anywidget widget.

The widget's ES module is the viewer's own code (``static/*.js``), bundled
here into one module: each module becomes a function scope whose exports
the importing modules destructure, in dependency order (no build tool).  The
browser asks for data with widget messages that this module answers with the
same payloads as the HTTP server (:mod:`.data`, :mod:`.views`).  ``.spec`` is
the live :class:`~igavox.view.ViewSpec` (mouse, sliders and keys update it;
setting it redraws).
"""

from __future__ import annotations

import functools
import re
from importlib import resources
from typing import Any

from ..errors import IgavoxError
from . import views
from .data import StoreSource

__all__ = ["view", "bundle_esm"]   # and ViewerWidget (built on first use: anywidget is optional)

_IMPORT = re.compile(r'^import\s*\{([^}]*)\}\s*from\s*"\./([\w-]+)\.js";\s*$', re.M)
_EXPORT = re.compile(r"^export\s+(?:async\s+)?(?:function\*?|const|let|class)\s+([A-Za-z_$][\w$]*)",
                     re.M)


def bundle_esm(entry: str = "widget.js") -> str:
    """One ES module of the viewer's modules, ``entry`` last (its exports kept).

    The static modules use only ``import { a, b } from "./x.js"`` and
    ``export function|const|class NAME`` (and the entry ``export default``),
    which this rewrites; anything else is refused.
    """
    root = resources.files("igavox.viewer") / "static"
    src = {p.name[:-3]: p.read_text(encoding="utf-8") for p in root.iterdir()
           if p.name.endswith(".js")}
    order: list[str] = []

    def visit(name, stack=()):
        if name in order:
            return
        if name in stack:
            raise IgavoxError(f"viewer modules import each other in a cycle: {stack + (name,)}")
        if name not in src:
            raise IgavoxError(f"viewer module {name}.js is missing")
        for _, dep in _IMPORT.findall(src[name]):
            visit(dep, stack + (name,))
        order.append(name)

    top = entry[:-3]
    visit(top)
    parts = ["// igavox viewer: static/*.js bundled by igavox.viewer.widget.bundle_esm"]
    for name in order:
        text = _IMPORT.sub(lambda m: f"const {{{m.group(1)}}} = __m_{m.group(2)};", src[name])
        if re.search(r"^\s*(import|export)\s", text.replace("export default", ""), re.M) \
                and name != top:
            names = _EXPORT.findall(text)
            text = _EXPORT.sub(lambda m: m.group(0)[len("export "):], text)
            if re.search(r"^\s*(import|export)\s", text, re.M):
                raise IgavoxError(f"viewer module {name}.js uses an import/export form the "
                                  "bundler does not know")
            parts.append(f"const __m_{name} = (() => {{\n{text}\nreturn {{ {', '.join(names)} }};"
                         "\n})();")
        else:
            parts.append(text)
    return "\n".join(parts) + "\n"


@functools.lru_cache(maxsize=None)
def _widget_class():
    try:
        import anywidget
        import traitlets
    except ImportError as exc:
        raise IgavoxError(f"igavox.view needs anywidget (pip install 'igavox[jupyter]'): "
                          f"{exc}") from None

    class ViewerWidget(anywidget.AnyWidget):
        """The viewer of one store; ``.spec`` is the live view spec."""

        _esm = traitlets.Unicode(bundle_esm()).tag(sync=True)
        spec_json = traitlets.Dict().tag(sync=True)
        options = traitlets.Dict().tag(sync=True)
        store_name = traitlets.Unicode().tag(sync=True)

        def __init__(self, store, *, spec=None, width: int = 640, height: int = 480,
                     bits: int = 8, budget_mb: int = 1024):
            if bits not in (8, 16):
                raise IgavoxError(f"bits must be 8 or 16, not {bits!r}")
            source = store if isinstance(store, StoreSource) else StoreSource(store)
            start = views.normalize(views.given(spec, source), source,
                                    size=(int(width), int(height)))
            super().__init__(spec_json=start, store_name=source.name,
                             options={"width": int(width), "height": int(height),
                                      "bits": int(bits), "budgetMB": int(budget_mb)})
            self._source = source
            self.on_msg(self._on_msg)

        @property
        def spec(self):
            """The live view (a :class:`~igavox.view.ViewSpec`)."""
            return views.parse(self.spec_json)

        @spec.setter
        def spec(self, value):
            self.spec_json = views.normalize(value, self._source)

        def handle(self, content: dict[str, Any]) -> tuple[dict[str, Any], list[bytes]]:
            """Answer one viewer request: ``(reply, buffers)`` (as sent to the browser)."""
            rid = content.get("id")
            try:
                kind, out = _answer(self, content)
            except IgavoxError as exc:
                return {"kind": "igavox-reply", "id": rid, "ok": False, "error": str(exc)}, []
            except Exception as exc:   # a bug: its kind, never a traceback
                return {"kind": "igavox-reply", "id": rid, "ok": False,
                        "error": f"internal error ({type(exc).__name__})"}, []
            if kind == "json":
                return {"kind": "igavox-reply", "id": rid, "ok": True, "json": out}, []
            arr, meta = out
            raw = arr.tobytes()
            meta["nbytes"] = len(raw)
            return {"kind": "igavox-reply", "id": rid, "ok": True, "meta": meta}, [raw]

        def _on_msg(self, _widget, content, _buffers):
            if isinstance(content, dict) and content.get("kind") == "igavox-request":
                reply, buffers = self.handle(content)
                self.send(reply, buffers)

    return ViewerWidget


def _answer(w, c: dict[str, Any]):
    from .data import BadRequest
    s, method, path = w._source, c.get("method"), c.get("path")
    p = c.get("params") or {}
    if not isinstance(p, dict):
        raise BadRequest("params must be an object")
    size = (p["width"], p["height"]) if "width" in p and "height" in p else None
    if (method, path) == ("GET", "/api/meta"):
        return "json", views.metadata(s)
    if (method, path) == ("GET", "/api/view"):
        return "json", views.normalize(w.spec_json, s, size=size)
    if (method, path) == ("GET", "/api/view/default"):
        return "json", views.default_view(s, size=size)
    if (method, path) == ("PUT", "/api/view"):
        w.spec_json = views.normalize(c.get("body"), s)
        return "json", w.spec_json
    if (method, path) == ("POST", "/api/tf"):
        return "json", views.transfer_function(c.get("body"), s)
    if method == "GET" and path == "/api/frame":
        bits = str(p.get("bits", "8"))
        if bits not in ("8", "16"):
            raise BadRequest(f"bits must be 8 or 16, not {bits!r}")
        level = str(p.get("level", "0"))
        if level not in ("0", "1", "2"):
            raise BadRequest(f"level must be 0, 1 or 2, not {level!r}")
        return "binary", s.field_frame(p.get("field"), str(p.get("t")), int(bits), int(level))
    if method == "GET" and path == "/api/brick":
        from .bricks import BRICK, field_brick
        bits, level, size = (str(p.get(k, d)) for k, d in (("bits", "8"), ("level", "0"),
                                                            ("size", str(BRICK))))
        if bits not in ("8", "16") or level not in ("0", "1", "2") or not size.isdigit():
            raise BadRequest(f"bits {bits!r}, level {level!r} or size {size!r} is malformed")
        return "binary", field_brick(s, p.get("field"), str(p.get("t")), int(bits), int(level),
                                     str(p.get("b")), int(size))
    if method == "GET" and path == "/api/labels":
        return "binary", s.labels_frame(str(p.get("t")))
    if method == "GET" and path == "/api/occupancy":
        return "binary", s.occupancy_frame(str(p.get("t")))
    if path in ("/api/pick", "/api/probe", "/api/probe/series"):
        return "json", _probe(w, method, path, p, c.get("body"))
    raise BadRequest(f"unknown request {method} {path}")


def _probe(w, method: str, path: str, p: dict, body):
    """The probe requests (:mod:`.probing`), as the server answers them."""
    from .data import BadRequest
    from .probing import Probes
    if getattr(w, "_probes", None) is None:
        w._probes = Probes(w._source)
    if (method, path) == ("POST", "/api/pick"):
        return w._probes.pick(body)
    if method != "GET":
        raise BadRequest(f"unknown request {method} {path}")
    try:
        point = [float(p[k]) for k in ("x", "y", "z")]
    except (KeyError, TypeError, ValueError):
        raise BadRequest("x, y and z must be numbers") from None
    follow = str(p.get("follow", "0")) == "1"
    if path == "/api/probe":
        return w._probes.record(point, str(p.get("t")), follow)
    names = p.get("fields")
    names = None if names is None else [n for n in str(names).split(",") if n]
    return {"exact": w._probes.exact, "records": w._probes.series(point, follow, names)}


def __getattr__(name):
    if name == "ViewerWidget":
        return _widget_class()
    raise AttributeError(name)


def view(store, *, spec=None, width: int = 640, height: int = 480, bits: int = 8,
         budget_mb: int = 1024):
    """Show the viewer of a voxel store inline in Jupyter.

    Parameters
    ----------
    store : str or path-like
        The voxel store.
    spec : ViewSpec, dict or JSON text, optional
        The first view (default: the store's default view).
    width, height : int
        Canvas size in pixels.
    bits : {8, 16}
        Quantization of the field frames sent to the browser.
    budget_mb : int
        GPU memory for cached frames.

    Returns
    -------
    ViewerWidget
        Display it (the last expression of a cell); ``.spec`` is the live view.
    """
    return _widget_class()(store, spec=spec, width=width, height=height, bits=bits,
                  budget_mb=budget_mb)
