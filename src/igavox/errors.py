"""Exceptions raised by igavox for bad input.

Library code raises these; only the CLI turns them into one line on stderr and
exit code 2.  Every message names where the problem is (file, patch or element)
and what is wrong, so that a user can fix the input without a traceback.
"""

from __future__ import annotations

__all__ = ["IgavoxError", "ModelError", "FormatError", "where"]


class IgavoxError(Exception):
    """Base class of every user-facing igavox error."""


class ModelError(IgavoxError, ValueError):
    """A model (patches, frames, fields) is inconsistent or invalid."""


class FormatError(IgavoxError, ValueError):
    """A file cannot be read: unknown format, malformed content, missing parts."""


def where(source: str | None = None, *, patch: int | None = None,
          element: int | None = None, frame: int | None = None,
          field: str | None = None) -> str:
    """Build the location prefix of an error message.

    >>> where("a.xml", patch=3, frame=0)
    'a.xml: frame 0: patch 3'
    """
    parts = []
    if source:
        parts.append(str(source))
    if frame is not None:
        parts.append(f"frame {frame}")
    if field is not None:
        parts.append(f"field {field!r}")
    if patch is not None:
        parts.append(f"patch {patch}")
    if element is not None:
        parts.append(f"element {element}")
    return ": ".join(parts) if parts else "model"
