"""The one frame-selection syntax of every command: ``--frames START:STOP:STEP``.

Python slice syntax with every part optional, or one index (negative counts
from the end).  Unlike a Python slice, a start or stop past the frames is an
error rather than silently clamped (``0:100`` of 8 frames would store 8 and
look complete), the step must be positive, and a selection of no frame is an
error.
"""

from __future__ import annotations

from .errors import IgavoxError

__all__ = ["parse_frames"]


def parse_frames(spec: str | None, n_frames: int, *, of: str = "model") -> list[int]:
    """Frame numbers selected by ``spec`` among ``n_frames``.

    Parameters
    ----------
    spec : str or None
        ``"start:stop:step"`` or ``"i"``; ``None`` or ``""``: every frame.
    n_frames : int
    of : str
        Whose frames, for the messages (``"model"``, ``"store"``).

    Returns
    -------
    list of int
        Increasing frame numbers in ``0 .. n_frames - 1``.

    Raises
    ------
    IgavoxError
        A malformed spec, a start or stop past the frames, a step that is not
        positive, or a selection of no frame; the message quotes the spec.
    """
    if spec is None or spec == "":
        return list(range(n_frames))
    text = str(spec)
    parts = text.split(":")
    try:
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        vals = None
    if not vals or len(vals) > 3 or (len(vals) == 1 and vals[0] is None):
        raise IgavoxError(f"--frames {text!r}: expected START:STOP:STEP")
    if len(vals) == 1:
        i = vals[0]
        vals = [i, i + 1 if i != -1 else None]
    last = f"(0..{n_frames - 1})"
    for what, v in zip(("start", "stop"), vals):
        if v is not None and not -n_frames <= v <= n_frames:
            raise IgavoxError(f"--frames {text!r}: {what} {v} is past the {of}'s {n_frames} "
                              f"frames {last}; use e.g. --frames 0:{n_frames} or leave "
                              f"{what} out")
    if len(vals) == 3 and vals[2] is not None and vals[2] <= 0:
        raise IgavoxError(f"--frames {text!r}: the step must be positive")
    frames = list(range(n_frames))[slice(*vals)]
    if not frames:
        raise IgavoxError(f"--frames {text!r} selects no frame of the {of}'s {n_frames} "
                          f"{last}")
    return frames
