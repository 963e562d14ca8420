"""Colour and opacity tables: the one definition both renderers use.

The WebGL viewer receives these tables from the server as data, and the
offline ray caster reads the same arrays, so a colormap, an opacity curve or
a density means exactly the same in both.  Colour tables come from the
``cmap`` package (never typed in here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import IgavoxError
from .spec import COLORMAP_PRESETS, OPACITY_PRESETS, ViewSpec

__all__ = ["TransferFunction", "transfer_function", "colormap_table", "opacity_weights",
           "label_table", "iso_value", "TABLE_SIZE", "HIGHLIGHT_DIM"]

#: entries of the transfer-function table; entry i is the value at x = i / 255
TABLE_SIZE = 256
#: opacity factor of the patches that are not highlighted (when some are)
HIGHLIGHT_DIM = 0.25


def _cmap(name_or_colors):
    from cmap import Colormap
    if isinstance(name_or_colors, str):
        base, rev = name_or_colors, ""
        if base not in COLORMAP_PRESETS and base.endswith("_r") and base[:-2] in COLORMAP_PRESETS:
            base, rev = base[:-2], "_r"
        return Colormap(COLORMAP_PRESETS.get(base, base) + rev)
    return Colormap([tuple(float(c) for c in rgb) for rgb in name_or_colors])


def colormap_table(colormap, n: int = TABLE_SIZE) -> np.ndarray:
    """The ``(n, 3)`` float32 RGB table of a colormap; row i is the colour at x = i / (n - 1).

    Parameters
    ----------
    colormap : str or sequence of (3,) float
        A preset, ``<preset>_r``, a ``cmap`` catalog name or a list of colours.
    """
    return np.ascontiguousarray(_cmap(colormap).lut(n)[:, :3], dtype=np.float32)


def opacity_weights(opacity, n: int = TABLE_SIZE) -> np.ndarray:
    """``(n,)`` float64 opacity weights at x = i / (n - 1): linear between control points.

    Outside the first and last control point the weight stays at their values.
    """
    pts = OPACITY_PRESETS[opacity] if isinstance(opacity, str) else opacity
    xp = np.array([p[0] for p in pts], float)
    wp = np.array([p[1] for p in pts], float)
    x = np.arange(n) / (n - 1)
    # np.interp needs increasing x; equal x (a step) take the later weight on the right
    return np.interp(x, xp + np.arange(len(xp)) * 1e-12, wp)


@dataclass(frozen=True, kw_only=True)
class TransferFunction:
    """A resolved transfer function.

    Attributes
    ----------
    table : (256, 4) float32
        RGB in [0, 1] and the opacity of a one-voxel step,
        ``alpha = 1 - exp(-density * weight)``.  A sample of value ``v`` reads
        the table at ``x = clip((v - vmin) / (vmax - vmin), 0, 1)``, linearly
        between rows ``floor(255 x)`` and the next (docs/view.md).
    vmin, vmax : float
        The value range (``vmax > vmin``).
    """

    table: np.ndarray
    vmin: float
    vmax: float

    def to_dict(self) -> dict[str, Any]:
        return {"table": self.table.tolist(), "vmin": self.vmin, "vmax": self.vmax}

    @classmethod
    def from_dict(cls, d) -> "TransferFunction":
        t = np.asarray(d["table"], dtype=np.float32)
        if t.shape != (TABLE_SIZE, 4):
            raise IgavoxError(f"transfer function table is {t.shape}, expected "
                              f"({TABLE_SIZE}, 4)")
        return cls(table=t, vmin=float(d["vmin"]), vmax=float(d["vmax"]))


def transfer_function(spec: ViewSpec, store=None) -> TransferFunction:
    """The transfer function of a view: colour and per-voxel opacity over the value range.

    Parameters
    ----------
    spec : ViewSpec
        Resolved (:func:`igavox.view.resolve`), or give ``store`` to resolve it.
    store : VoxelStore, optional

    Returns
    -------
    TransferFunction
        ``table`` (256, 4) float32 and the range ``vmin``, ``vmax``.
    """
    if store is not None:
        from .defaults import resolve
        spec = resolve(spec, store)
    if spec.range is None or spec.density is None:
        raise IgavoxError("transfer function: the view has no range or density yet; "
                          "resolve it against a store first (igavox.view.resolve)")
    table = np.empty((TABLE_SIZE, 4), np.float32)
    table[:, :3] = colormap_table(spec.colormap)
    weights = opacity_weights(spec.opacity)
    if spec.threshold is not None:
        # rows whose value lies outside the band draw nothing (the lerp between a row
        # inside and one outside fades over 1/255 of the range: both renderers alike)
        lo, hi = spec.range
        v = lo + (hi - lo) * np.arange(TABLE_SIZE) / (TABLE_SIZE - 1)
        weights = np.where((v >= spec.threshold[0]) & (v <= spec.threshold[1]), weights, 0.0)
    table[:, 3] = -np.expm1(-spec.density * weights)
    return TransferFunction(table=table, vmin=float(spec.range[0]), vmax=float(spec.range[1]))


def iso_value(spec: ViewSpec) -> float:
    """The isosurface value of a resolved view: ``iso.value``, or the middle of its range."""
    if spec.iso.value is not None:
        return float(spec.iso.value)
    if spec.range is None:
        raise IgavoxError("iso value: the view has no range yet; resolve it first")
    return 0.5 * (float(spec.range[0]) + float(spec.range[1]))


def label_table(spec: ViewSpec, n_patches: int) -> np.ndarray:
    """``(n_patches + 1, 4)`` float32 RGBA of the labels: row ``p + 1`` is patch ``p``.

    Row 0 (outside) is transparent.  Alpha is the opacity of a one-voxel step:
    ``labels.opacity``, 0 for hidden patches, times :data:`HIGHLIGHT_DIM` for
    the patches not highlighted when some are.
    """
    n = int(n_patches)
    lut = colormap_table(spec.labels.colormap)
    out = np.zeros((n + 1, 4), np.float32)
    p = np.arange(n)
    out[1:, :3] = lut[p % TABLE_SIZE]
    alpha = np.full(n, spec.labels.opacity, np.float32)
    if spec.labels.highlight:
        keep = np.isin(p, spec.labels.highlight)
        alpha[~keep] *= HIGHLIGHT_DIM
    alpha[np.isin(p, spec.labels.hidden)] = 0.0
    out[1:, 3] = alpha
    return out


def visible_patches(spec: ViewSpec, n_patches: int) -> np.ndarray:
    """``(n_patches + 1,)`` uint8: 1 where a label is drawn (0 outside and hidden patches)."""
    vis = np.ones(int(n_patches) + 1, np.uint8)
    vis[0] = 0
    hidden = [h for h in spec.labels.hidden if h < n_patches]
    vis[np.asarray(hidden, int) + 1] = 0
    return vis
