"""Hostile view specs: one list for ``render --view``, ``view --view`` and the HTTP bodies.

Each entry is ``name -> (bytes, expected)``; expected is ``ok`` for specs
that are valid and ``any`` where a renderer may reasonably accept a value
at the edge of its domain (then the picture must still be a good file).
"""

from __future__ import annotations

import json

NAN = float("nan")
INF = float("inf")


def _j(obj) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()


def _spec(**kw) -> dict:
    base = {"version": 1}
    base.update(kw)
    return base


def _cam(**kw) -> dict:
    return _spec(camera=kw)


SPECS: dict[str, tuple[bytes, str]] = {
    "minimal": (_j(_spec()), "ok"),
    "labels-mode": (_j(_spec(mode="labels")), "ok"),
    "clip-plane": (_j(_spec(planes=[{"normal": "x", "mode": "clip"}])), "ok"),
    "empty-file": (b"", "error"),
    "not-json": (b"{version: 1,", "error"),
    "json-array": (_j([1, 2, 3]), "error"),
    "json-string": (_j("view"), "error"),
    "json-null": (b"null", "error"),
    "non-utf8": (b'{"version": 1, "field": "\xff\xfe"}', "error"),
    "utf16-bom": ('{"version": 1}'.encode("utf-16"), "any"),
    "deep-nesting": (b'{"camera": ' + b"[" * 100000 + b"]" * 100000 + b"}", "error"),
    "deep-nesting-dicts": (b'{"a":' * 50000 + b"1" + b"}" * 50000, "error"),
    "huge-number": (b'{"version": 1, "fps": 1' + b"0" * 5000 + b"}", "error"),
    "version-2": (_j(_spec(version=2)), "error"),
    "version-text": (_j(_spec(version="1")), "error"),
    "unknown-key": (_j(_spec(colour="red")), "error"),
    "fov-1e-300": (_j(_cam(fov=1e-300)), "any"),
    "fov-0": (_j(_cam(fov=0)), "error"),
    "fov-180": (_j(_cam(fov=180)), "error"),
    "fov-nan": (_j(_cam(fov=NAN)), "error"),
    "fov-inf": (_j(_cam(fov=INF)), "error"),
    "fov-text": (_j(_cam(fov="wide")), "error"),
    "fov-bool": (_j(_cam(fov=True)), "error"),
    "fov-list": (_j(_cam(fov=[30])), "error"),
    "projection-bogus": (_j(_cam(projection="fisheye")), "error"),
    "ortho-scale-0": (_j(_cam(projection="orthographic", ortho_scale=0)), "error"),
    "ortho-scale-1e300": (_j(_cam(projection="orthographic", ortho_scale=1e300)), "any"),
    "position-nan": (_j(_cam(position=[NAN, 0, 0])), "error"),
    "position-1e300": (_j(_cam(position=[1e300, 1e300, 1e300])), "any"),
    "position-2d": (_j(_cam(position=[1, 2])), "error"),
    "position-is-focal": (_j(_cam(position=[1, 1, 1], focal_point=[1, 1, 1])), "error"),
    "up-zero": (_j(_cam(up=[0, 0, 0])), "error"),
    "up-along-view": (_j(_cam(position=[0, 0, 10], focal_point=[0, 0, 0], up=[0, 0, 1])),
                      "any"),
    "up-bogus-axis": (_j(_cam(up="w")), "error"),
    "mode-bogus": (_j(_spec(mode="xray")), "error"),
    "field-unknown": (_j(_spec(field="nosuch")), "error"),
    "field-number": (_j(_spec(field=3)), "error"),
    "colormap-unknown": (_j(_spec(colormap="rainbow_unicorn")), "error"),
    "colormap-one-colour": (_j(_spec(colormap=["red"])), "error"),
    "colormap-garbage-colours": (_j(_spec(colormap=["red", "notacolour"])), "error"),
    "colormap-empty-list": (_j(_spec(colormap=[])), "error"),
    "range-reversed": (_j(_spec(range=[1, 0])), "error"),
    "range-equal": (_j(_spec(range=[1, 1])), "error"),
    "range-nan": (_j(_spec(range=[NAN, 1])), "error"),
    "range-inf": (_j(_spec(range=[-INF, INF])), "error"),
    "range-1e308": (_j(_spec(range=[-1e308, 1e308])), "any"),
    "range-three": (_j(_spec(range=[0, 1, 2])), "error"),
    "opacity-bogus": (_j(_spec(opacity="glow")), "error"),
    "opacity-x-decreasing": (_j(_spec(opacity=[[0.8, 1], [0.2, 0]])), "error"),
    "opacity-weight-2": (_j(_spec(opacity=[[0, 2], [1, 2]])), "error"),
    "opacity-nan": (_j(_spec(opacity=[[0, NAN], [1, 1]])), "error"),
    "opacity-empty": (_j(_spec(opacity=[])), "error"),
    "density-neg": (_j(_spec(density=-1)), "error"),
    "density-nan": (_j(_spec(density=NAN)), "error"),
    "density-1e300": (_j(_spec(density=1e300)), "any"),
    "step-0": (_j(_spec(step=0)), "error"),
    "step-1e-300": (_j(_spec(step=1e-300)), "error"),
    "step-1e9": (_j(_spec(step=1e9)), "error"),
    "planes-four": (_j(_spec(planes=[{"normal": "x"}] * 4)), "error"),
    "plane-normal-zero": (_j(_spec(planes=[{"normal": [0, 0, 0]}])), "error"),
    "plane-normal-nan": (_j(_spec(planes=[{"normal": [NAN, 0, 0]}])), "error"),
    "plane-mode-bogus": (_j(_spec(planes=[{"mode": "cut"}])), "error"),
    "plane-not-object": (_j(_spec(planes=["x"])), "error"),
    "plane-opacity-5": (_j(_spec(planes=[{"mode": "slice", "opacity": 5}])), "error"),
    "hidden-negative": (_j(_spec(labels={"hidden": [-1]})), "error"),
    "hidden-huge": (_j(_spec(labels={"hidden": [10 ** 20]})), "error"),
    "highlight-text": (_j(_spec(labels={"highlight": ["a"]})), "error"),
    "labels-colormap-bogus": (_j(_spec(mode="labels", labels={"colormap": "nosuch"})), "error"),
    "frame-999": (_j(_spec(frame=999)), "error"),
    "frame-neg": (_j(_spec(frame=-1)), "error"),
    "frame-float": (_j(_spec(frame=1.5)), "error"),
    "frames-stride-0": (_j(_spec(frames={"start": 0, "stop": None, "stride": 0})), "error"),
    "frames-stop-neg": (_j(_spec(frames={"start": 0, "stop": -5, "stride": 1})), "any"),
    "frames-start-past": (_j(_spec(frames={"start": 50, "stop": None, "stride": 1})), "error"),
    "fps-0": (_j(_spec(fps=0)), "error"),
    "fps-nan": (_j(_spec(fps=NAN)), "error"),
    "fps-1e300": (_j(_spec(fps=1e300)), "error"),
    "size-zero": (_j(_spec(size=[0, 0])), "error"),
    "size-huge": (_j(_spec(size=[10 ** 9, 10 ** 9])), "error"),
    "size-float": (_j(_spec(size=[64.5, 48])), "error"),
    "background-2": (_j(_spec(background=[2, 2, 2])), "error"),
    "background-text": (_j(_spec(background="black")), "any"),
    "shininess-0": (_j(_spec(shading={"enabled": True, "shininess": 0})), "error"),
    "shading-ambient-nan": (_j(_spec(shading={"enabled": True, "ambient": NAN})), "error"),
    "colorbar-text": (_j(_spec(colorbar="yes")), "error"),
    "loop-number": (_j(_spec(loop=2)), "error"),
}
