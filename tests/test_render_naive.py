"""The ray caster against a naive per-ray reference written from docs/view.md's rules.

The reference below is plain Python/NumPy, one pixel at a time, with none of
the kernel's machinery (no padding, no empty-space skipping, no block
tracking, no early-exit shortcuts besides rule 10's stop).  Small images and
grids keep it to seconds.
"""

import math

import numpy as np
import pytest

from igavox.render import raycast
from igavox.view import ViewSpec, label_table, transfer_function
from igavox.grid import VoxelGrid

STOP = 0.99


def _value(field, hidden_lab, u):
    """Rule 5: NaN-aware trilinear; None when empty (or nearest voxel in a hidden patch)."""
    Z, Y, X = field.shape
    i0 = np.floor(u).astype(int)
    f = u - i0
    acc = wsum = 0.0
    for dk in (0, 1):
        for dj in (0, 1):
            for di in (0, 1):
                i, j, k = i0[0] + di, i0[1] + dj, i0[2] + dk
                if not (0 <= i < X and 0 <= j < Y and 0 <= k < Z):
                    continue
                v = field[k, j, i]
                if np.isnan(v):
                    continue
                w = (f[0] if di else 1 - f[0]) * (f[1] if dj else 1 - f[1]) * \
                    (f[2] if dk else 1 - f[2])
                acc += w * v
                wsum += w
    if wsum < 0.5:
        return None
    if hidden_lab is not None and _label(hidden_lab[0], u) in hidden_lab[1]:
        return None
    return acc / wsum


def _label(labels, u):
    Z, Y, X = labels.shape
    i, j, k = (int(math.floor(c + 0.5)) for c in u)
    return int(labels[k, j, i]) if 0 <= i < X and 0 <= j < Y and 0 <= k < Z else 0


def _mask(labels, hidden, u):
    Z, Y, X = labels.shape
    i0 = np.floor(u).astype(int)
    f = u - i0
    acc = 0.0
    for dk in (0, 1):
        for dj in (0, 1):
            for di in (0, 1):
                i, j, k = i0[0] + di, i0[1] + dj, i0[2] + dk
                if 0 <= i < X and 0 <= j < Y and 0 <= k < Z and labels[k, j, i] > 0 and \
                        labels[k, j, i] - 1 not in hidden:
                    acc += (f[0] if di else 1 - f[0]) * (f[1] if dj else 1 - f[1]) * \
                        (f[2] if dk else 1 - f[2])
    return acc


def _lookup(table, x):
    s = 255 * min(max(x, 0.0), 1.0)
    i = min(int(math.floor(s)), 254)
    return table[i] * (1 - (s - i)) + table[i + 1] * (s - i)


def naive(spec, grid, field, labels, W, H):
    c = spec.camera
    f = np.subtract(c.focal_point, c.position)
    f = f / np.linalg.norm(f)
    r = np.cross(f, c.up)
    r /= np.linalg.norm(r)
    up = np.cross(r, f)
    origin, h = np.asarray(grid.origin), grid.spacing
    hi = origin + np.asarray(grid.shape) * h
    lv = spec.mode == "labels"
    hidden = set(spec.labels.hidden)
    if lv:
        ltab = label_table(spec, int(labels.max())).astype(float)
    else:
        tf = transfer_function(spec)
        table = tf.table.astype(float)
    sh = spec.shading
    hl = (labels, {p + 1 for p in hidden}) if hidden and not lv else None

    def sample(p):
        u = (p - origin) / h - 0.5
        if lv:
            L = _label(labels, u)
            if L == 0 or L - 1 in hidden:
                return None, None
            return ltab[L], u
        v = _value(field, hl, u)
        if v is None:
            return None, None
        return _lookup(table, (v - tf.vmin) / (tf.vmax - tf.vmin)), (u, v)

    def shade_value(u, centre):
        if lv:
            return _mask(labels, hidden, u)
        v = _value(field, hl, u)
        return centre if v is None else v

    out = np.zeros((H, W, 4))
    t = math.tan(math.radians(c.fov) / 2)
    for j in range(H):
        for i in range(W):
            sx = (2 * (i + 0.5) / W - 1) * W / H
            sy = 1 - 2 * (j + 0.5) / H
            if c.projection == "orthographic":
                o = np.asarray(c.position) + c.ortho_scale * (sx * r + sy * up)
                d = f
            else:
                o = np.asarray(c.position, float)
                d = f + t * (sx * r + sy * up)
                d = d / np.linalg.norm(d)
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (origin - o) / d, (hi - o) / d
            t0 = np.max(np.minimum(ta, tb))
            t1 = np.min(np.maximum(ta, tb))
            if c.projection == "perspective":
                t0 = max(t0, 0.0)
            if not t0 < t1:
                continue
            ca, cb = t0, t1
            events = []
            for pl in spec.planes:
                if not pl.enabled:
                    continue
                n, q = np.asarray(pl.normal), np.asarray(pl.point)
                num, den = (o - q) @ n, d @ n
                if pl.mode == "clip":
                    if abs(den) < 1e-12:
                        if num < 0:
                            cb = -np.inf
                    elif den > 0:
                        ca = max(ca, -num / den)
                    else:
                        cb = min(cb, -num / den)
                elif abs(den) >= 1e-12 and t0 <= -num / den <= t1:
                    events.append((-num / den, 0, pl.opacity))
            dt = spec.step * h
            if spec.volume:
                k = 0
                while t0 + (k + 0.5) * dt <= t1:
                    tk = t0 + (k + 0.5) * dt
                    if ca <= tk <= cb:
                        events.append((tk, 1, None))
                    k += 1
            events.sort(key=lambda e: (e[0], e[1]))
            C, A = np.zeros(3), 0.0
            for tk, kind, op in events:
                if A >= STOP:
                    break
                p = o + tk * d
                if kind == 0:
                    kept = all((p - np.asarray(q.point)) @ np.asarray(q.normal) >= -1e-4 * h
                               for q in spec.planes if q.enabled and q.mode == "clip")
                    rgba, _ = sample(p)
                    if kept and rgba is not None:
                        C += op * (1 - A) * rgba[:3]
                        A += op * (1 - A)
                    continue
                rgba, info = sample(p)
                if rgba is None or rgba[3] <= 0:
                    continue
                a = 1 - (1 - rgba[3]) ** spec.step
                rgb = rgba[:3].copy()
                if sh.enabled:
                    u, centre = (info, 0.0) if lv else info
                    g = np.array([shade_value(u + e, centre) - shade_value(u - e, centre)
                                  for e in np.eye(3)])
                    gn = np.linalg.norm(g)
                    if gn > 0:
                        cos = abs(g @ d) / gn
                        rgb = np.minimum(rgb * (sh.ambient + sh.diffuse * cos)
                                         + sh.specular * cos ** sh.shininess, 1.0)
                C += a * (1 - A) * rgb
                A += a * (1 - A)
            out[j, i, :3], out[j, i, 3] = C, A
    return out


def _scene(n=(11, 9, 10)):
    X, Y, Z = n
    grid = VoxelGrid(origin=(-0.3, 0.1, 0.2), spacing=0.1, shape=(X, Y, Z))
    k, j, i = np.meshgrid(np.arange(Z), np.arange(Y), np.arange(X), indexing="ij")
    x, y, z = (i + 0.5) / X - 0.5, (j + 0.5) / Y - 0.5, (k + 0.5) / Z - 0.5
    rr = np.sqrt(x * x + y * y + z * z)
    field = (np.sin(3 * x + 1) * np.cos(2 * y) + z).astype(np.float32)
    field[rr > 0.45] = np.nan
    field[(np.abs(x) < 0.1) & (y > 0)] = np.nan               # a hole
    labels = np.where(np.isnan(field), 0, 1 + (x > 0) + 2 * (z > 0.1)).astype(np.uint16)
    return grid, field, labels


CENTRE = (0.25, 0.55, 0.7)
SPECS = {
    "perspective": dict(camera={"position": [2.0, -1.5, 1.8], "focal_point": CENTRE}),
    "orthographic": dict(camera={"projection": "orthographic", "position": [0.2, 0.5, 3.0],
                                 "focal_point": CENTRE, "up": "y", "ortho_scale": 0.7}),
    "planes": dict(camera={"position": [-1.5, -1.0, 1.2], "focal_point": CENTRE},
                   step=0.37, planes=[{"normal": [1, 0.3, 0], "point": [0.2, 0.5, 0.7]},
                                      {"normal": [1, 0.3, 0], "point": [0.2, 0.5, 0.7],
                                       "mode": "slice", "opacity": 0.8},
                                      {"normal": "z", "point": [0, 0, 0.5], "mode": "slice",
                                       "opacity": 0.6}]),
    "shading": dict(camera={"position": [2.0, 1.5, -1.0], "focal_point": CENTRE},
                    shading={"enabled": True, "specular": 0.4}, step=0.8,
                    labels={"hidden": [1]}),
    "labels": dict(mode="labels", camera={"position": [1.5, -1.5, 2.0],
                                          "focal_point": CENTRE},
                   labels={"opacity": 0.3, "hidden": [2]}, step=0.6,
                   planes=[{"normal": "-x", "point": [0.4, 0, 0]}]),
    "labels_shaded": dict(mode="labels", camera={"position": [1.5, 2.0, 2.0],
                                                 "focal_point": CENTRE},
                          shading={"enabled": True}, labels={"opacity": 0.5}),
    "inside": dict(camera={"position": [0.25, 0.5, 0.7], "focal_point": [1, 1, 1],
                           "fov": 80}),            # the camera inside the box
}


@pytest.mark.parametrize("name", sorted(SPECS))
def test_matches_naive_reference(name):
    grid, field, labels = _scene()
    spec = ViewSpec.from_dict(dict(SPECS[name], range=[-1.2, 1.4], density=0.8,
                                   colormap="turbo", opacity=[[0, 0.1], [0.6, 0.9],
                                                              [1, 0.3]]))
    W, H = 14, 11
    ours = raycast(spec, grid, field=field, labels=labels, size=(W, H))
    ref = naive(spec, grid, field, labels, W, H)
    assert ref[..., 3].max() > 0.3                       # a real picture
    assert (ref[..., 3] == 0).any() or name == "inside"
    np.testing.assert_allclose(ours, ref, atol=2e-6)


def _far_scene():
    """A 44^3 grid, mostly empty: a small ball and a thin slab far apart, a NaN hole in
    the ball; rays cross long empty stretches (jumps over cubes of empty blocks), graze
    the objects and pass through partly filled and all-finite blocks."""
    n = 44
    grid = VoxelGrid(origin=(0.0, 0.0, 0.0), spacing=1.0 / n, shape=(n, n, n))
    k, j, i = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    x, y, z = (i + 0.5) / n, (j + 0.5) / n, (k + 0.5) / n
    field = (np.cos(4 * x) + y * z).astype(np.float32)
    ball = (x - 0.75) ** 2 + (y - 0.7) ** 2 + (z - 0.3) ** 2 < 0.16 ** 2
    slab = (np.abs(z - 0.8) < 0.04) & (x < 0.5) & (y < 0.6)
    keep = (ball | slab) & ~((np.abs(x - 0.75) < 0.03) & (y > 0.7))
    field[~keep] = np.nan
    labels = np.where(keep, 1 + ball, 0).astype(np.uint16)
    return grid, field, labels


@pytest.mark.parametrize("name", ["perspective", "orthographic", "labels"])
def test_matches_naive_reference_across_empty_space(name):
    grid, field, labels = _far_scene()
    cams = {"perspective": {"position": [2.3, -1.4, 1.9], "focal_point": [0.5, 0.5, 0.5]},
            "orthographic": {"projection": "orthographic", "position": [0.45, 0.5, -2.5],
                             "focal_point": [0.55, 0.5, 0.5], "up": "y", "ortho_scale": 0.6},
            "labels": {"position": [-1.5, 2.5, 1.2], "focal_point": [0.5, 0.5, 0.5]}}
    spec = ViewSpec.from_dict({"camera": cams[name], "range": [-0.8, 2.0], "density": 0.5,
                               "colormap": "magma", "opacity": [[0, 0.2], [1, 1]],
                               "step": 0.9 if name == "perspective" else 1.0,
                               "mode": "labels" if name == "labels" else "field",
                               "labels": {"opacity": 0.2}})
    W, H = 24, 18
    ours = raycast(spec, grid, field=field, labels=labels, size=(W, H))
    ref = naive(spec, grid, field, labels, W, H)
    assert ref[..., 3].max() > 0.3 and (ref[..., 3] == 0).mean() > 0.2
    np.testing.assert_allclose(ours, ref, atol=2e-6)


def test_block_table_against_brute_force():
    """Block codes: 0 drawn (a NaN in the window), 1 drawn and finite, 1 + d empty with d
    the chessboard distance to the nearest drawn block; windows [B b, B b + B]."""
    from igavox.render.occupancy import BLOCK as B, block_occupancy
    from igavox.render.raycast import _padded
    grid, field, labels = _far_scene()
    field[5:9, 30:33, 2:4] = -5.0                     # below the range, opacity 0 there
    field[20:31, 3:15, 4:16] = 1.3                    # a solid box: all-finite blocks
    spec = ViewSpec.from_dict({"range": [-0.8, 2.0], "opacity": [[0, 0], [0.1, 0], [0.2, 1]],
                               "density": 1.0})
    tf = transfer_function(spec)
    # the padded copy is written by the same pass (its border stays NaN)
    vol = _padded(None, "f", tuple(n + 2 for n in field.shape), np.float32, np.nan)
    nb = tuple(-(-n // B) for n in vol.shape)
    out = np.zeros(nb, np.uint8)
    lab = np.zeros((1, 1, 1), np.uint32)
    block_occupancy(np.ascontiguousarray(field, np.float32), lab, np.ones(1, np.uint8), False,
                    vol, B, np.ascontiguousarray(tf.table), float(tf.vmin), float(tf.vmax), out)
    np.testing.assert_array_equal(vol, np.pad(field.astype(np.float32), 1,
                                              constant_values=np.nan))
    drawn = np.zeros(nb, bool)          # exact: opacity somewhere over the window's range
    rows = np.zeros(nb, bool)           # the kernel's rule: a table row around it has opacity
    finite = np.zeros(nb, bool)
    xs = np.linspace(0, 1, 4001)
    alpha = tf.table[:, 3]
    for b in np.ndindex(*nb):
        w = vol[tuple(slice(B * c, B * c + B + 1) for c in b)]
        v = w[np.isfinite(w)]
        finite[b] = np.isfinite(w).all()
        if not v.size:
            continue
        x0, x1 = np.clip((np.array([v.min(), v.max()]) - tf.vmin) / (tf.vmax - tf.vmin), 0, 1)
        sel = np.concatenate([[x0], xs[(xs > x0) & (xs < x1)], [x1]])
        drawn[b] = (np.interp(sel, np.arange(256) / 255, alpha) > 0).any()
        i0 = min(int(255 * x0), 254)
        i1 = min(int(np.ceil(255 * x1)), 255)
        rows[b] = (alpha[i0:max(i1, i0 + 1) + 1] > 0).any()
    # never skips a block that can show something, and skips all the rule allows
    ours = out <= 1
    assert not (drawn & ~ours).any()
    np.testing.assert_array_equal(ours, rows)
    assert (drawn != rows).sum() <= 0.02 * drawn.size       # the rule is tight
    np.testing.assert_array_equal(out[ours], np.where(finite[ours], 1, 0))
    idx = np.argwhere(ours)
    for b in zip(*np.nonzero(~ours)):
        d = np.abs(idx - np.array(b)).max(axis=1).min()
        assert out[b] == min(1 + d, 255), (b, out[b], d)
    assert (out > 3).any() and (out == 1).any() and (out == 0).any()
