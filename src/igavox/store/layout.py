"""How the store lays out its arrays: chunks, shards, codecs, OME-NGFF metadata.

Kept apart from :mod:`.zarrstore` (which creates, resumes and writes stores)
so that other writers of the same layout (exports, a Dask writer over frames)
can share it.  See docs/store.md for the figures behind the choices.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from zarr.codecs import BloscCodec, Crc32cCodec

from .spec import LABELS_PATH, StoreSpec

__all__ = ["codec_args", "ome_attribute", "label_attributes", "label_color"]

_MAX_CHUNK_BYTES = 256 << 20    # larger frames become one shard of z-slab chunks
_INNER_CHUNK_BYTES = 64 << 20
_BLOCK_BYTES = 16 << 20         # Blosc block: the whole chunk up to this size
_AUTO_SHARD_BYTES = 64 << 20    # shards="auto": frames over this are sharded into bricks
# blosc compresses at most 2 GiB per buffer: larger frames are sharded whatever was asked
_MAX_UNSHARDED_BYTES = 1 << 30
# OME-NGFF unit names of the model's length and time units
_OME_UNITS = {"m": "meter", "cm": "centimeter", "mm": "millimeter", "um": "micrometer",
              "µm": "micrometer", "nm": "nanometer", "s": "second", "ms": "millisecond",
              "us": "microsecond", "min": "minute", "h": "hour"}
_OME_UNITS.update({v: v for v in list(_OME_UNITS.values())})


def codec_args(shape: tuple[int, ...], dtype: str, shards: str = "legacy",
               chunks: int = 128) -> dict[str, Any]:
    """One frame per chunk, or one shard per frame of smaller chunks.

    ``shards`` (see :class:`~igavox.store.StoreSpec`): ``"frame"`` shards every
    frame into bricks of ``chunks`` voxels a side (clipped to the grid; the
    shard is the frame rounded up to whole bricks, so still one file per
    frame), ``"auto"`` those over 64 MiB, ``"none"`` none below 1 GiB;
    ``"legacy"``: frames over 256 MiB as shards of z-slab chunks.
    Codecs: blosc (zstd, byte shuffle) then a crc32c checksum of each chunk.
    """
    item = np.dtype(dtype).itemsize
    frame = (1,) + tuple(shape[1:])
    frame_bytes = math.prod(frame) * item
    args: dict[str, Any] = {"chunks": frame}
    chunk_bytes = frame_bytes
    if shards != "legacy":
        brick = shards == "frame" or frame_bytes > (
            _AUTO_SHARD_BYTES if shards == "auto" else _MAX_UNSHARDED_BYTES)
        if brick:
            inner = tuple(min(int(chunks), n) for n in shape[1:4]) + tuple(shape[4:])
            outer = tuple(-(-n // c) * c for n, c in zip(shape[1:], inner))
            args = {"shards": (1,) + outer, "chunks": (1,) + inner}
            chunk_bytes = math.prod(inner) * item
    elif frame_bytes > _MAX_CHUNK_BYTES:
        slab = math.prod(shape[2:]) * item
        limit = max(1, _INNER_CHUNK_BYTES // slab)
        cz = max(d for d in range(1, min(limit, shape[1]) + 1) if shape[1] % d == 0)
        args = {"shards": frame, "chunks": (1, cz) + tuple(shape[2:])}
        chunk_bytes = cz * slab
    block = max(item, min(chunk_bytes, _BLOCK_BYTES) // item * item)
    # crc32c after compression: every stored chunk carries its checksum, so a flipped
    # byte is an error on read instead of garbage that blosc happily decodes
    # zstd level 2: on the heart's 256R frame 2.4-2.9x faster than level 3 for 2-8 %
    # more bytes (benchmarks/codecs.py, docs/store.md); the write runs beside the
    # compute on the same cores, so its CPU time is the frame's time (level 1: 19 %
    # more bytes in float16)
    args["compressors"] = [BloscCodec(cname="zstd", clevel=2, shuffle="shuffle",
                                      blocksize=block), Crc32cCodec()]
    return args


def _multiscale(spec: StoreSpec, name: str, base: str, prefix: str = "") -> dict[str, Any]:
    """One multiscale: a dataset per level of array ``base`` (paths below ``prefix``)."""
    from .pyramid import level_path, n_levels_of
    g, t = spec.grid, spec.times
    dt = (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 and t[-1] > t[0] else 1.0
    h = g.spacing
    axes = [{"name": "t", "type": "time"}] + [{"name": a, "type": "space"} for a in "zyx"]
    for ax, unit in ((axes[0], spec.time_unit), *((a, spec.length_unit) for a in axes[1:])):
        if _OME_UNITS.get(unit):
            ax["unit"] = _OME_UNITS[unit]
    datasets = []
    for lev in range(n_levels_of(spec)):
        # a level-l voxel spans 2**l fine ones: its centre lies (2**l - 1) h/2 beyond
        # the centre of fine voxel 0
        hl = h * (1 << lev)
        ox, oy, oz = (o + 0.5 * hl for o in g.origin)
        datasets.append({"path": level_path(base, lev)[len(prefix):],
                         "coordinateTransformations": [
                             {"type": "scale", "scale": [dt, hl, hl, hl]},
                             {"type": "translation", "translation": [t[0], oz, oy, ox]}]})
    return {"name": name, "axes": axes, "datasets": datasets}


def ome_attribute(spec: StoreSpec, window: tuple[float, float] | None = None
                  ) -> dict[str, Any]:
    """OME-NGFF 0.5 ``ome`` attribute of the root: the first field (else the labels).

    ``window``: the first field's ``(min, max)`` over the done frames; with it
    the attribute holds an ``omero`` display setting (what OME readers such as
    napari-ome-zarr take their contrast limits and colour from), else none.
    """
    if spec.fields:
        ms = _multiscale(spec, spec.fields[0].name, f"fields/{spec.fields[0].name}")
    else:
        ms = _multiscale(spec, "patches", LABELS_PATH)
    out: dict[str, Any] = {"version": "0.5", "multiscales": [ms]}
    if window is not None and spec.fields:
        lo, hi = float(window[0]), float(window[1])
        if hi <= lo:                     # a constant field: a window around its value
            pad = abs(lo) * 1e-3 or 1.0
            lo, hi = lo - pad, hi + pad
        out["omero"] = {"name": spec.fields[0].name, "version": "0.5", "channels": [{
            "label": spec.fields[0].name, "color": _FIELD_COLOR, "active": True,
            "coefficient": 1.0, "family": "linear", "inverted": False,
            "window": {"min": lo, "max": hi, "start": lo, "end": hi}}],
            "rdefs": {"model": "color", "defaultT": 0,
                      "defaultZ": spec.grid.array_shape[0] // 2}}
    return out


#: the field's colour (OME readers ramp black to it: napari-ome-zarr matches it to
#: napari's "yellow"), bright on the black background around the model
_FIELD_COLOR = "FFFF00"
#: label colours listed at most (beyond, napari draws the extra labels transparent)
MAX_LABEL_COLORS = 4096


def label_color(value: int) -> list[int]:
    """A distinct RGBA (0-255) for label ``value``: golden-ratio hues, half transparent
    so that the field under the label layer shows through."""
    import colorsys
    h = (value * 0.6180339887498949) % 1.0
    s, v = (0.65, 0.95) if value % 2 else (0.85, 0.8)
    return [int(round(c * 255)) for c in colorsys.hsv_to_rgb(h, s, v)] + [_LABEL_ALPHA]


_LABEL_ALPHA = 110


def label_attributes(spec: StoreSpec, top: int = 0) -> tuple[dict[str, Any], dict[str, Any]]:
    """OME-NGFF 0.5 ``ome`` attributes of the ``labels`` group and its ``patches`` image.

    ``top``: the largest label in the done frames (layout 3); with it the
    image lists a colour per label 1 to ``top`` (at most 4096) and an
    ``omero`` channel marked active, so that napari-ome-zarr shows the label
    layer (it hides label layers without one).
    """
    group = {"version": "0.5", "labels": ["patches"]}
    image: dict[str, Any] = {"version": "0.5", "multiscales": [_multiscale(spec, "patches", LABELS_PATH,
                                                                     "labels/patches/")],
                             "image-label": {"source": {"image": "../../"}}}
    if top > 0:
        n = min(int(top), MAX_LABEL_COLORS)
        image["image-label"]["colors"] = [{"label-value": k, "rgba": label_color(k)}
                                          for k in range(1, n + 1)]
        image["omero"] = {"channels": [{"label": "patches", "color": "FFFFFF",
                                        "active": True}]}
    return group, image
