"""One way to write any output: beside the target, checked, renamed, never over an input.

Every igavox writer (the exports, ``export-mesh``, ``render``'s images and
movies, the native ``.igv`` writer) goes through this package:

* :func:`prepare_target` refuses a target whose folder is missing or that is,
  or lies inside, one of the command's inputs (symlinks resolved), before
  anything is read or written;
* :func:`atomic_output` yields a temporary name beside the target, runs the
  writer's own check of what it wrote, flushes it to disk and renames it to
  the target only when complete; on any failure the temporary is removed
  and an :class:`OSError` becomes one line naming the path and the reason;
* :func:`remove_stale` removes the temporaries a killed run left (their
  process is gone) before a new run writes the same target;
* :func:`target_lock` keeps two igavox processes from writing one target at once;
* :class:`GuardedFile` lets HDF5 close a file it failed to write (full disk).
"""

from __future__ import annotations

from .atomic import (atomic_output, fsync_path, promote, remove_stale, temporary_name,
                     write_error, writing)
from .h5guard import GuardedFile
from .targets import prepare_target, refuse_inside, refuse_inside_store, target_lock

__all__ = ["atomic_output", "fsync_path", "promote", "remove_stale", "temporary_name", "write_error",
           "writing", "GuardedFile", "prepare_target", "refuse_inside", "refuse_inside_store",
           "target_lock"]
