"""Sizes in bytes as people write them: ``2G``, ``2GB``, ``2GiB``, ``500MB``, ``512M``,
``1.5 GiB``, ``4000000``.

One parser for every option that takes a size (``igavox voxelize
--memory-limit``).  Decimal prefixes (``k``, ``M``, ``G``, ``T``, ``P``, with or
without ``B``) are powers of 1000 and binary ones (``KiB``, ``MiB``, ``GiB``,
``TiB``, ``PiB``, the ``B`` optional) powers of 1024, as in Dask's
``parse_bytes`` and the IEC; case does not matter; a plain number is bytes.
"""

from __future__ import annotations

import math
import re

from .errors import IgavoxError

__all__ = ["parse_size", "format_size"]

_PREFIX = {"": 1, "k": 10 ** 3, "m": 10 ** 6, "g": 10 ** 9, "t": 10 ** 12, "p": 10 ** 15,
           "ki": 2 ** 10, "mi": 2 ** 20, "gi": 2 ** 30, "ti": 2 ** 40, "pi": 2 ** 50}
_SIZE = re.compile(r"\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE]([+-]?[0-9]+))?\s*"
                   r"([kKmMgGtTpP][iI]?)?\s*[bB]?\s*")


def parse_size(text, *, option: str = "size", minimum: int = 1) -> int:
    """The number of bytes ``text`` means.

    Parameters
    ----------
    text : str or int
        ``"2G"`` (2 * 10**9), ``"2GiB"`` (2 * 2**30), ``"500MB"``, ``"512m"``,
        ``"1.5 GiB"``, ``"4000000"``, ``"4e9"``; an int is bytes already.
    option : str
        How to name the value in the message (e.g. ``"--memory-limit"``).
    minimum : int
        The least size accepted.

    Returns
    -------
    int
        Bytes (rounded down to a whole byte).

    Raises
    ------
    IgavoxError
        ``text`` is no size (one line naming it and saying what is expected), or
        below ``minimum``.
    """
    if isinstance(text, int) and not isinstance(text, bool):
        n = text
    else:
        m = _SIZE.fullmatch(str(text)) if isinstance(text, str) else None
        if m is None:
            raise IgavoxError(f"{option} {text!r}: not a size; expected bytes such as "
                              "500MB, 512M, 2G, 2GiB or 4000000")
        try:
            n = float(f"{m.group(1)}e{m.group(2) or 0}") * _PREFIX[(m.group(3) or "").lower()]
        except OverflowError:
            n = math.inf
        if not math.isfinite(n):
            raise IgavoxError(f"{option} {text!r}: too large")
        n = int(n)
    if n < minimum:
        raise IgavoxError(f"{option} {text!r}: {format_size(n)} is below the least "
                          f"{format_size(minimum)}")
    return n


def format_size(n: int) -> str:
    """``n`` bytes in the largest binary unit that keeps it at least 1 (``1.5 GiB``)."""
    for unit, k in (("PiB", 2 ** 50), ("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20),
                    ("KiB", 2 ** 10)):
        if abs(n) >= k:
            return f"{n / k:.4g} {unit}"
    return f"{n} B"
