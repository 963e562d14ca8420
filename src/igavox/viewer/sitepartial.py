"""A site being published, kept between runs: a stopped publish resumes.

A 512R heart of 200 frames takes over an hour to publish on two cores; a run
stopped by Ctrl-C, SIGTERM, SIGKILL or a power cut keeps the frames it finished.
The site is written in ``.<SITE>.publishing`` beside ``SITE`` (hidden, the same
file system, so the final rename is atomic):

``plan.json``
    What fixes the site's content: the store (its path and the identity of every
    selected frame, so a frame rewritten since starts the site over), the frames,
    bit depths, levels, brick edge, the site format and igavox's version.  A run with another plan
    removes the folder and starts afresh.
``progress/<frame>.json``
    Written (and flushed to the disk) once every file of the site's frame
    ``<frame>`` is on the disk: what the manifest and the histograms need of it
    (its labels' dtype, shape and largest label, its default density, its
    histogram counts, its volumes' shapes).  Frames finish in order, so a resumed
    run goes on from the first frame without a record and writes its files anew.

When every frame is written, ``plan.json`` and ``progress/`` are removed and the
folder is renamed to ``SITE``: a finished site holds only what a host serves.
"""

from __future__ import annotations

import json
import os
import shutil
from typing import Any

from ..output.atomic import fsync_path

__all__ = ["PartialSite", "partial_name"]

PLAN = "plan.json"
PROGRESS = "progress"
_FORMAT = "igavox-site-partial"


def partial_name(final: str) -> str:
    """``.<name>.publishing`` in the folder of ``final``."""
    d, base = os.path.split(os.path.abspath(final))
    return os.path.join(d, f".{base}.publishing")


def _write_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, separators=(",", ":"), allow_nan=False)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class PartialSite:
    """The folder a site is published into, and the frames it holds already.

    Parameters
    ----------
    final : str
        The site's path.
    plan : dict
        JSON: what fixes the site's content (compared with a folder left before).

    Attributes
    ----------
    root : str
        The folder being written.
    records : list of dict
        The records of the frames finished before, site frames ``0 .. len - 1``.
    finished : int
        Frames finished so far, by the runs before and this one.
    """

    def __init__(self, final: str, plan: dict[str, Any]):
        self.root = partial_name(final)
        self.plan = {"format": _FORMAT, **plan}
        self.records: list[dict[str, Any]] = []
        if os.path.isdir(self.root) and not os.path.islink(self.root) and self._same_plan():
            self.records = self._finished()
        else:
            self._discard()
            os.mkdir(self.root)
            os.mkdir(os.path.join(self.root, PROGRESS))
            _write_json(os.path.join(self.root, PLAN), self.plan)
            fsync_path(self.root)
            fsync_path(os.path.dirname(self.root))
        self.finished = len(self.records)     # frames on the disk, this run's too

    def _same_plan(self) -> bool:
        try:
            with open(os.path.join(self.root, PLAN)) as fh:
                return json.load(fh) == self.plan
        except (OSError, ValueError):
            return False

    def _finished(self) -> list[dict[str, Any]]:
        out = []
        while True:
            path = os.path.join(self.root, PROGRESS, f"{len(out)}.json")
            try:
                with open(path) as fh:
                    out.append(json.load(fh))
            except (OSError, ValueError):    # absent, or cut short (its .tmp): not finished
                return out

    def _discard(self) -> None:
        if os.path.islink(self.root) or os.path.isfile(self.root):
            os.remove(self.root)
        elif os.path.isdir(self.root):
            shutil.rmtree(self.root)

    def done(self, frame: int, record: dict[str, Any]) -> None:
        """Record site frame ``frame`` as finished (every one of its files on the disk)."""
        _write_json(os.path.join(self.root, PROGRESS, f"{frame}.json"), record)
        fsync_path(os.path.join(self.root, PROGRESS))
        self.finished = max(self.finished, frame + 1)

    def seal(self) -> None:
        """Remove the plan and the progress records before the rename to the site."""
        shutil.rmtree(os.path.join(self.root, PROGRESS))
        os.remove(os.path.join(self.root, PLAN))
        fsync_path(self.root)
