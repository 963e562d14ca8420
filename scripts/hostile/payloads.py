"""What the viewer's binary and JSON answers must hold, computed from the store by zarr.

Each builder returns ``validate(status, headers, body) -> problem | None``
for :func:`server.judge`; ``store`` is a callable giving the store read by
:func:`validate.read_store` at the time of the request (the store may have
been rewritten since the server started).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from server import payload


def _pad_mask(inside):
    m = np.zeros(tuple(s + 2 for s in inside.shape), bool)
    m[1:-1, 1:-1, 1:-1] = inside
    return m


def field(store, name, t, bits=8, level=0):
    def check(status, headers, body):
        s = store()
        meta, raw = payload(headers, body)
        v = s["arrays"][name][t]
        inside = ~np.isnan(v)
        if level:
            f = 1 << level
            shape = tuple(-(-k // f) + 2 for k in v.shape) + (2,)
        else:
            shape = tuple(k + 2 for k in v.shape) + (2,)
        dt = np.uint8 if bits == 8 else np.float16
        if list(meta.get("shape", [])) != list(shape):
            return f"payload shape {meta.get('shape')}, the store's frame gives {list(shape)}"
        if len(raw) != int(np.prod(shape)) * np.dtype(dt).itemsize:
            return f"payload {len(raw)} bytes, its shape needs " \
                   f"{int(np.prod(shape)) * np.dtype(dt).itemsize}"
        a = np.frombuffer(raw, dt).reshape(shape)
        if level:
            return None      # block means: the shape and size are what can be checked simply
        one = 255 if bits == 8 else 1.0
        mask = _pad_mask(inside)
        if not np.array_equal(a[..., 1] == one, mask):
            return f"mask channel differs from the store's frame {t} " \
                   f"({int(((a[..., 1] == one) != mask).sum())} voxels)"
        lo, hi = meta["range"]
        want = (v[inside].astype(np.float64) - lo) / (hi - lo)
        got = a[1:-1, 1:-1, 1:-1][inside][:, 0].astype(np.float64)
        got = got / 254.0 if bits == 8 else got
        err = float(np.abs(np.clip(want, 0, 1) - got).max()) if got.size else 0.0
        tol = 1.5 / 254 if bits == 8 else 2e-3
        if err > tol:
            return f"values differ from the store's frame {t} (max {err:.3g} of the range)"
        return None
    return check


def labels(store, t):
    def check(status, headers, body):
        s = store()
        meta, raw = payload(headers, body)
        want = s["arrays"]["labels"][t]
        a = np.frombuffer(raw, np.dtype(meta.get("dtype", "uint8")))
        if a.size != want.size:
            return f"labels payload {a.size} voxels, the store's frame has {want.size}"
        if not np.array_equal(a.reshape(want.shape), want):
            return f"labels differ from the store's frame {t} " \
                   f"({int((a.reshape(want.shape) != want).sum())} voxels)"
        return None
    return check


def occupancy(store, t, block=8):
    def check(status, headers, body):
        s = store()
        meta, raw = payload(headers, body)
        lab = s["arrays"]["labels"][t] > 0
        grown = lab.copy()
        Z, Y, X = lab.shape
        for dz in (-1, 0, 1):                  # a 3x3x3 dilation, written out plainly
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    src = lab[max(0, dz):Z + min(0, dz), max(0, dy):Y + min(0, dy),
                              max(0, dx):X + min(0, dx)]
                    grown[max(0, -dz):Z + min(0, -dz), max(0, -dy):Y + min(0, -dy),
                          max(0, -dx):X + min(0, -dx)] |= src
        nb = [-(-k // block) for k in lab.shape]
        want = np.zeros(nb, np.uint8)
        for k in range(nb[0]):
            for j in range(nb[1]):
                for i in range(nb[2]):
                    want[k, j, i] = grown[k * block:(k + 1) * block, j * block:(j + 1) * block,
                                          i * block:(i + 1) * block].any()
        a = np.frombuffer(raw, np.uint8)
        if a.size != want.size or not np.array_equal(a.reshape(want.shape), want):
            return f"occupancy differs from the store's frame {t} labels"
        return None
    return check


def meta(store):
    def check(status, headers, body):
        s = store()
        m = json.loads(body)
        if list(m["array_shape"]) != list(s["shape"][1:]):
            return f"meta array_shape {m['array_shape']}, the store has {list(s['shape'][1:])}"
        if m["n_frames"] != len(s["done"]):
            return f"meta n_frames {m['n_frames']}, the store has {len(s['done'])}"
        names = sorted(f["name"] for f in m["fields"])
        if names != sorted(a for a in s["arrays"] if a != "labels"):
            return f"meta fields {names}"
        return None
    return check


def file_bytes(path):
    def check(status, headers, body):
        want = Path(path).read_bytes()
        return None if body == want else f"body ({len(body)} bytes) differs from the file"
    return check


def json_with(*keys):
    def check(status, headers, body):
        obj = json.loads(body)
        missing = [k for k in keys if k not in obj]
        return f"answer lacks {missing}" if missing else None
    return check


def not_leaking(status, headers, body):
    """A refused traversal must not carry a file from outside the store."""
    if b"root:" in body or b"import " in body or b"def " in body:
        return "the answer holds a file from outside the store"
    return None


not_leaking.on_refusal = True      # judged on refusals too (the body of a 403 or 404)
