"""The colour bar (field name, units, ticks) and the time label, drawn with Pillow."""

from __future__ import annotations

import math

import numpy as np

from .. import linalg

__all__ = ["draw_overlays", "nice_ticks", "format_tick"]


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values (1, 2, 2.5 or 5 times a power of ten) in [lo, hi]."""
    if not hi > lo:
        return [lo]
    raw = (hi - lo) / max(n - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw * (1 - 1e-9))
    first = math.ceil(lo / step - 1e-9)
    ticks = []
    k = first
    while k * step <= hi * (1 + 1e-12) + 1e-300 and len(ticks) < 50:
        ticks.append(0.0 if abs(k) < 1e-12 else k * step)
        k += 1
    return ticks


def format_tick(v: float, ticks) -> str:
    """Shortest %g text that tells the ticks apart."""
    for digits in range(2, 8):
        texts = [f"{t:.{digits}g}" for t in ticks]
        if len(set(texts)) == len(texts):
            return f"{v:.{digits}g}"
    return f"{v:.8g}"


def _font(px: int):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=px)
    except TypeError:      # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def draw_overlays(img: np.ndarray, spec, store, frame: int) -> np.ndarray:
    """Draw the colour bar and the time label (as ``spec`` asks) into a copy of ``img``.

    Parameters
    ----------
    img : (H, W, 3) uint8
    spec : ViewSpec
        Resolved.
    store : VoxelStore
        For the field's units, the frame's time and the time unit.
    frame : int
        Stored frame index.
    """
    # an isosurface coloured by another field has no bar of the view's range
    want_bar = spec.colorbar and spec.field is not None and (
        spec.mode == "field" or (spec.mode == "iso" and spec.iso.color_field is None))
    if not (want_bar or spec.time_label):
        return img
    from PIL import Image, ImageDraw
    from ..view.tables import colormap_table
    H, W = img.shape[:2]
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    bg = np.asarray(spec.background)
    ink = (0, 0, 0) if float(linalg.dot(bg, np.array([0.2126, 0.7152, 0.0722]))) > 0.5 else (255, 255, 255)
    px = max(10, round(H / 45))
    font = _font(px)
    pad = max(4, round(H / 60))
    if spec.time_label:
        t = store.spec.times[frame]
        unit = store.spec.time_unit
        text = f"t = {t:.4g}{' ' + unit if unit else ''}"
        draw.text((pad, pad), text, fill=ink, font=font)
    if want_bar:
        lo, hi = spec.range
        ticks = nice_ticks(lo, hi)
        labels = [format_tick(v, ticks) for v in ticks]
        label_w = max(draw.textlength(s, font=font) for s in labels)
        bw = max(6, round(H / 50))
        bh = round(H * 0.45)
        x0 = int(W - pad - label_w - pad // 2 - bw - round(px * 0.5))
        y0 = int((H - bh) / 2)
        lut = (colormap_table(spec.colormap) * 255 + 0.5).astype(np.uint8)
        rows = lut[np.linspace(255, 0, bh).round().astype(int)]     # top = high values
        bar = np.repeat(rows[:, None, :], bw, axis=1)
        pil.paste(Image.fromarray(bar), (x0, y0))
        draw.rectangle((x0 - 1, y0 - 1, x0 + bw, y0 + bh), outline=ink)
        for v, s in zip(ticks, labels):
            y = y0 + (hi - v) / (hi - lo) * (bh - 1)
            draw.line((x0 + bw, y, x0 + bw + round(px * 0.4), y), fill=ink)
            draw.text((x0 + bw + round(px * 0.5), y), s, fill=ink, font=font, anchor="lm")
        units = next((f.units for f in store.fields if f.name == spec.field), "")
        title = f"{spec.field} [{units}]" if units else spec.field
        tw = draw.textlength(title, font=font)
        tx = min(x0 + bw / 2 - tw / 2, W - pad - tw)
        draw.text((max(tx, pad), y0 - px * 0.6), title, fill=ink, font=font, anchor="lb")
    return np.asarray(pil)
