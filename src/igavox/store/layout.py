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

__all__ = ["codec_args", "ome_attribute", "label_attributes"]

_MAX_CHUNK_BYTES = 256 << 20    # larger frames become one shard of z-slab chunks
_INNER_CHUNK_BYTES = 64 << 20
_BLOCK_BYTES = 16 << 20         # Blosc block: the whole chunk up to this size
# OME-NGFF unit names of the model's length and time units
_OME_UNITS = {"m": "meter", "cm": "centimeter", "mm": "millimeter", "um": "micrometer",
              "µm": "micrometer", "nm": "nanometer", "s": "second", "ms": "millisecond",
              "us": "microsecond", "min": "minute", "h": "hour"}
_OME_UNITS.update({v: v for v in list(_OME_UNITS.values())})


def codec_args(shape: tuple[int, ...], dtype: str) -> dict[str, Any]:
    """One frame per chunk, or per shard of z-slab chunks for frames over 256 MiB.

    Codecs: blosc (zstd, byte shuffle) then a crc32c checksum of each chunk.
    """
    item = np.dtype(dtype).itemsize
    frame = (1,) + tuple(shape[1:])
    frame_bytes = math.prod(frame) * item
    args: dict[str, Any] = {"chunks": frame}
    chunk_bytes = frame_bytes
    if frame_bytes > _MAX_CHUNK_BYTES:
        slab = math.prod(shape[2:]) * item
        limit = max(1, _INNER_CHUNK_BYTES // slab)
        cz = max(d for d in range(1, min(limit, shape[1]) + 1) if shape[1] % d == 0)
        args = {"shards": frame, "chunks": (1, cz) + tuple(shape[2:])}
        chunk_bytes = cz * slab
    block = max(item, min(chunk_bytes, _BLOCK_BYTES) // item * item)
    # crc32c after compression: every stored chunk carries its checksum, so a flipped
    # byte is an error on read instead of garbage that blosc happily decodes
    args["compressors"] = [BloscCodec(cname="zstd", clevel=3, shuffle="shuffle",
                                      blocksize=block), Crc32cCodec()]
    return args


def _multiscale(spec: StoreSpec, name: str, path: str) -> dict[str, Any]:
    g, t = spec.grid, spec.times
    dt = (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 and t[-1] > t[0] else 1.0
    h = g.spacing
    axes = [{"name": "t", "type": "time"}] + [{"name": a, "type": "space"} for a in "zyx"]
    for ax, unit in ((axes[0], spec.time_unit), *((a, spec.length_unit) for a in axes[1:])):
        if _OME_UNITS.get(unit):
            ax["unit"] = _OME_UNITS[unit]
    ox, oy, oz = (o + 0.5 * h for o in g.origin)     # centre of voxel 0
    return {"name": name, "axes": axes, "datasets": [{"path": path, "coordinateTransformations": [
        {"type": "scale", "scale": [dt, h, h, h]},
        {"type": "translation", "translation": [t[0], oz, oy, ox]}]}]}


def ome_attribute(spec: StoreSpec) -> dict[str, Any]:
    """OME-NGFF 0.5 ``ome`` attribute of the root: the first field (else the labels)."""
    if spec.fields:
        ms = _multiscale(spec, spec.fields[0].name, f"fields/{spec.fields[0].name}")
    else:
        ms = _multiscale(spec, "patches", LABELS_PATH)
    return {"version": "0.5", "multiscales": [ms]}


def label_attributes(spec: StoreSpec) -> tuple[dict[str, Any], dict[str, Any]]:
    """OME-NGFF 0.5 ``ome`` attributes of the ``labels`` group and its ``patches`` image."""
    group = {"version": "0.5", "labels": ["patches"]}
    image = {"version": "0.5", "multiscales": [_multiscale(spec, "patches", "0")],
             "image-label": {"source": {"image": "../../"}}}
    return group, image
