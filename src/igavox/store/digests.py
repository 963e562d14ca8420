"""Digests of what a store holds: its chunk files and its spec.

A chunk's crc32c checksum tells a corrupted chunk from a sound one, not which
frame a sound chunk belongs to: a chunk of frame 4 copied over frame 3's
passes it.  So every frame record holds the digest of each chunk file it
wrote (its bytes as stored, compressed), and ``igavox check`` compares them.
Equal data give equal bytes (the codecs are deterministic), so a frame
rewritten with the same content gets the same digests and keeps its
:meth:`~igavox.store.VoxelStore.frame_identity`.

The spec has no independent copy in the store, so the root metadata holds the
digest of each of its keys at creation and each frame record the digest of
the whole spec it was written with: a spec edited by hand no longer matches
either.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Mapping

from . import fsio

__all__ = ["DIGEST_CHARS", "file_digest", "chunk_digests", "differing", "spec_digest",
           "spec_key_digests", "array_dir"]

#: hex digits kept of a chunk's sha256 (128 bits; sha256 rather than blake2b: with
#: the CPU's SHA instructions it hashes about 1.4 GB/s, blake2b 0.65 GB/s)
DIGEST_CHARS = 32


def array_dir(store_path: str, name: str) -> str:
    """The directory of array ``name`` (``fields/height``) inside a store."""
    return fsio.join(store_path, *name.split("/"))


def file_digest(path: str) -> str:
    """The digest of a file's bytes (the first :data:`DIGEST_CHARS` hex digits of sha256)."""
    if fsio.is_url(path):
        return hashlib.sha256(fsio.read_bytes(path)).hexdigest()[:DIGEST_CHARS]
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()[:DIGEST_CHARS]


def chunk_digests(top: str, keys) -> dict[str, str]:
    """Chunk key -> digest of each chunk file ``keys`` names under array directory ``top``."""
    return {k: file_digest(fsio.join(top, *k.split("/"))) for k in keys}


def differing(top: str, want: Mapping[str, str]) -> list[tuple[str, str | None]]:
    """``(key, digest on disk, None if missing)`` of each chunk not of ``want``'s digest."""
    out = []
    remote = fsio.is_url(top)
    for k, d in sorted(want.items()):
        p = fsio.join(top, *k.split("/"))
        if remote:          # one request: the bytes, or nothing there
            try:
                got = file_digest(p)
            except FileNotFoundError:
                got = None
        else:
            got = file_digest(p) if os.path.isfile(p) else None
        if got != d:
            out.append((k, got))
    return out


def _digest(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:DIGEST_CHARS]


def spec_digest(spec: Mapping[str, Any]) -> str:
    """Digest of a spec dict (``StoreSpec.to_dict()``): held by every frame record."""
    return _digest(dict(spec))


def spec_key_digests(spec: Mapping[str, Any]) -> dict[str, str]:
    """Digest of each key of a spec dict: held by the root metadata from creation on."""
    return {k: _digest(v) for k, v in spec.items()}
