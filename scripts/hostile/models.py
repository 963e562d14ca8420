"""Hostile model files: G+Smo XML, native .igv and CMISS variants.

Each variant is a function ``(ctx, folder) -> file name`` that writes one
file (or FIFO, folder, sparse file) into the case folder; the cases run
every reading command on it.  Random bytes come from a seeded generator so
that a run is repeatable.
"""

from __future__ import annotations

import os
import random
import shutil
from pathlib import Path

import numpy as np


def _grid(n=3):
    g = np.linspace(0.0, 1.0, n)
    # G+Smo orders coefficients with the first parameter fastest
    return [(x, y, z) for z in g for y in g for x in g]


def gismo(deg=(2, 2, 2), knots=None, coefs=None, weights=None, geo_dim=3, par_dim=3,
          kind="TensorBSpline3", header=True, body_extra="") -> bytes:
    """One G+Smo volume patch; the defaults give a valid unit-cube quadratic patch."""
    knots = knots or [[0, 0, 0, 1, 1, 1]] * 3
    coefs = _grid() if coefs is None else coefs
    basis = "".join(
        f'<Basis type="BSplineBasis" index="{i}"><KnotVector degree="{deg[i]}">'
        f'{" ".join(map(str, knots[i]))}</KnotVector></Basis>' for i in range(par_dim))
    if weights is not None:
        basis = (f'<Basis type="TensorBSplineBasis{par_dim}" parDim="{par_dim}">{basis}'
                 f'</Basis><weights>{" ".join(map(str, weights))}</weights>')
        btype = f"TensorNurbsBasis{par_dim}"
        kind = f"TensorNurbs{par_dim}"
    else:
        btype = f"TensorBSplineBasis{par_dim}"
    rows = "\n".join(" ".join(repr(float(v)) if isinstance(v, float) else str(v) for v in c)
                     for c in coefs)
    xml = (f'<xml>\n<Geometry type="{kind}" id="0">\n<Basis type="{btype}" parDim="{par_dim}">'
           f'{basis}</Basis>\n<coefs geoDim="{geo_dim}">\n{rows}\n</coefs>\n</Geometry>'
           f'{body_extra}\n</xml>\n')
    head = '<?xml version="1.0" encoding="UTF-8"?>\n' if header else ""
    return (head + xml).encode()


def _write(name, data):
    def make(ctx, d: Path):
        (d / name).write_bytes(data() if callable(data) else data)
        return name
    return make


def _copy_cut(src, name, frac):
    def make(ctx, d: Path):
        b = Path(ctx.f(src)).read_bytes()
        (d / name).write_bytes(b[:int(len(b) * frac)])
        return name
    return make


def _sparse(name, size, head=b""):
    def make(ctx, d: Path):
        with open(d / name, "wb") as f:
            f.write(head)
            f.truncate(size)          # a hole: no disk used
        return name
    return make


def _fifo(name):
    def make(ctx, d: Path):
        os.mkfifo(d / name)
        return name
    return make


def _folder(name):
    def make(ctx, d: Path):
        (d / name).mkdir()
        return name
    return make


def _device(path):
    return lambda ctx, d: path


def _rename(src, name):
    def make(ctx, d: Path):
        shutil.copy2(ctx.f(src), os.path.join(os.fsencode(d), name))
        return name
    return make


def _edit_igv(name, edit):
    """A copy of bar.igv edited with h5py (``edit(h5file)``)."""
    def make(ctx, d: Path):
        import h5py
        shutil.copy2(ctx.f("bar.igv"), d / name)
        with h5py.File(d / name, "r+") as f:
            edit(f)
        return name
    return make


def _set(path, value):
    def edit(f):
        data = f[path][()]
        f[path][...] = value(data) if callable(value) else value
    return edit


def _replace(path, value):
    def edit(f):
        del f[path]
        f[path] = value
    return edit


def _attr(path, key, value):
    def edit(f):
        f[path].attrs[key] = value
    return edit


def _rand(n, seed):
    return random.Random(seed).randbytes(n)


_laughs = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lollollollollollollollol">'
           + "".join(f'<!ENTITY lol{i} "{("&lol" + (str(i - 1) if i > 1 else "") + ";") * 10}">'
                     for i in range(1, 10))
           + ']>\n<xml><Geometry type="TensorBSpline3" id="0">&lol9;</Geometry></xml>\n')
_xxe = ('<?xml version="1.0"?>\n<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/hostname">]>\n'
        '<xml><Geometry type="TensorBSpline3" id="0">&e;</Geometry></xml>\n')
_deep = "<xml>" + "<a>" * 200000 + "</a>" * 200000 + "</xml>"
_kn = [[0, 0, 0, 1, 1, 1]] * 3

#: name -> (maker, what a refusal must name).  The first entries are not XML at all.
VARIANTS = {
    "empty-xml": (_write("m.xml", b""), "m.xml"),
    "empty-igv": (_write("m.igv", b""), "m.igv"),
    "text-garbage": (_write("m.xml", b"hello, this is not a model\n"), "m.xml"),
    "binary-xml": (_write("m.xml", lambda: _rand(4096, 1)), "m.xml"),
    "binary-igv": (_write("m.igv", lambda: _rand(4096, 2)), "m.igv"),
    "hdf5-not-igv": (_write("m.igv", lambda: _h5_foreign()), "m.igv"),
    "xml-cut-half": (_copy_cut("one.xml", "m.xml", 0.5), "m.xml"),
    "xml-cut-90": (_copy_cut("one.xml", "m.xml", 0.9), "m.xml"),
    "igv-cut-half": (_copy_cut("bar.igv", "m.igv", 0.5), "m.igv"),
    "igv-cut-99": (_copy_cut("bar.igv", "m.igv", 0.99), "m.igv"),
    "sparse-1g-xml": (_sparse("m.xml", 1 << 30), "m.xml"),
    "sparse-1g-igv": (_sparse("m.igv", 1 << 30, b"\x89HDF\r\n\x1a\n"), "m.igv"),
    "sparse-xml-head": (_sparse("m.xml", 1 << 30, b'<?xml version="1.0"?>\n<xml>'), "m.xml"),
    "fifo": (_fifo("m.xml"), "m.xml"),
    "folder": (_folder("m.xml"), "m.xml"),
    "dev-zero": (_device("/dev/zero"), "/dev/zero"),
    "dev-null": (_device("/dev/null"), "/dev/null"),
    "missing": (lambda ctx, d: "nothere.xml", "nothere.xml"),
    "non-utf8-name": (_rename("one.xml", b"m\xff\xfe.xml"), "m"),
    "knots-decreasing": (_write("m.xml", gismo(knots=[[0, 0, 0, 1, 0.5, 1]] * 3)), "knot"),
    "degree-0": (_write("m.xml", gismo(deg=(0, 2, 2),
                                       knots=[[0, 0.5, 1]] + _kn[:2])), "degree"),
    "degree-11": (_write("m.xml", gismo(deg=(11, 2, 2))), "degree"),
    "degree-neg": (_write("m.xml", gismo(deg=(-1, 2, 2))), "degree"),
    "degree-text": (_write("m.xml", gismo(deg=("two", 2, 2))), "degree"),
    "coefs-few": (_write("m.xml", gismo(coefs=_grid()[:20])), "coef"),
    "coefs-many": (_write("m.xml", gismo(coefs=_grid() + _grid()[:5])), "coef"),
    "coefs-nan": (_write("m.xml", gismo(coefs=[(c[0], "nan", c[2]) for c in _grid()])), "nan"),
    "coefs-inf": (_write("m.xml", gismo(coefs=[("inf", c[1], c[2]) for c in _grid()])), "inf"),
    "coefs-1e308": (_write("m.xml", gismo(coefs=[(c[0] * 1e308, c[1] * -1e308, c[2])
                                                 for c in _grid()])), "m.xml"),
    "coefs-text": (_write("m.xml", gismo(coefs=[("x", "y", "z")] * 27)), "coef"),
    "coefs-degenerate": (_write("m.xml", gismo(coefs=[(0.5, 0.5, 0.5)] * 27)), "m.xml"),
    "geo-dim-2": (_write("m.xml", gismo(coefs=[c[:2] for c in _grid()], geo_dim=2)), "geoDim"),
    "par-dim-2": (_write("m.xml", gismo(kind="TensorBSpline2", par_dim=2, coefs=_grid()[:9])),
                  "m.xml"),
    "no-geometry": (_write("m.xml", b"<xml></xml>\n"), "m.xml"),
    "weights-zero": (_write("m.xml", gismo(weights=[0.0] * 27)), "weight"),
    "weights-neg": (_write("m.xml", gismo(weights=[1.0] * 13 + [-1.0] + [1.0] * 13)), "weight"),
    "billion-laughs": (_write("m.xml", _laughs.encode()), "m.xml"),
    "xxe": (_write("m.xml", _xxe.encode()), "m.xml"),
    "deep-nesting": (_write("m.xml", _deep.encode()), "m.xml"),
    "knots-nan": (_write("m.xml", gismo(knots=[[0, 0, 0, "nan", 1, 1]] + _kn[:2])), "knot"),
    "knots-unclamped": (_write("m.xml", gismo(knots=[[0, 1, 2, 3, 4, 5]] * 3)), "knot"),
    "knots-all-equal": (_write("m.xml", gismo(knots=[[0, 0, 0, 0, 0, 0]] * 3)), "knot"),
    "knots-huge-count": (_write("m.xml", gismo(deg=(1, 2, 2), knots=[
        [0] + list(range(200000)) + [199999]] + _kn[:2])), "m.xml"),
    "bad-utf8-body": (_write("m.xml", gismo().replace(b'id="0"', b'id="\xff\xfe"')), "m.xml"),
    "folded-patch": (_write("m.xml", gismo(coefs=[(1 - x, y, z) if z > 0.6 else (x, y, z)
                                                  for x, y, z in _grid()])), "m.xml"),
    "igv-version-99": (_edit_igv("m.igv", _attr("/", "format_version", 99)), "version"),
    "igv-points-nan": (_edit_igv("m.igv", _set("control_points",
                                               lambda a: np.where(a > 0.5, np.nan, a))), "m.igv"),
    "igv-times-backwards": (_edit_igv("m.igv", _set("times", lambda a: a[::-1].copy())),
                            "time"),
    "igv-degree-99": (_edit_igv("m.igv", _attr("patches/0000", "degrees", [99, 3, 3])),
                      "degree"),
    "igv-points-shape": (_edit_igv("m.igv", _replace("control_points", np.zeros((8, 5, 3)))),
                         "control"),
    "igv-no-patches": (_edit_igv("m.igv", lambda f: f.__delitem__("patches")), "patch"),
    "igv-knots-decreasing": (_edit_igv("m.igv", _set("patches/0000/knot_u",
                                                     lambda a: a[::-1].copy())), "knot"),
    "igv-field-nan": (_edit_igv("m.igv", _set("fields/height", np.nan)), "m.igv"),
    "igv-times-text": (_edit_igv("m.igv", _replace("times", np.array([b"a"] * 8))), "time"),
}


def _h5_foreign() -> bytes:
    import io
    import h5py
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f["x"] = np.arange(10)
    return buf.getvalue()


def cmiss_variants(have: bool) -> dict:
    """CMISS variants from the reference data's small two-cube file (when present)."""
    if not have:
        return {}

    def edit(name, fn):
        def make(ctx, d: Path):
            text = Path(ctx.f("cubes.ex2")).read_text()
            (d / name).write_text(fn(text))
            return name
        return make
    return {
        "ex2-cut-half": (_copy_cut("cubes.ex2", "m.ex2", 0.5), "m.ex2"),
        "ex2-garbage-values": (edit("m.ex2", lambda t: t.replace("0.000000000000000e+00",
                                                                 "zz", 5)), "m.ex2"),
        "ex2-nan": (edit("m.ex2", lambda t: t.replace("1.000000000000000e+00", "nan")),
                    "m.ex2"),
        "ex2-header-only": (edit("m.ex2", lambda t: t.split("Node:")[0]), "m.ex2"),
    }
