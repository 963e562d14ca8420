"""Built demo models kept on disk, so that a command line's ``demo:heart`` builds it once.

Building the demo heart (200 frames of a heartbeat, its strain at every Gauss
point) takes about a second here, as long as loading every kernel of a warm
``igavox voxelize``: :func:`build_cached` builds a demo once and keeps the model
in the user's cache folder (``IGAVOX_CACHE_DIR``, else
``$XDG_CACHE_HOME/igavox``, else ``~/.cache/igavox``), in a file named by the
demo, its options and a stamp of igavox's sources, numpy and Python: any change
to the code builds it anew, and nothing else reads the file.  A model larger
than :data:`MAX_BYTES` (the aorta) is built every time.  Library code:
:func:`igavox.demos.build` itself never caches.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import pickle
import sys

__all__ = ["build_cached", "demo_cache_dir", "MAX_BYTES"]

#: models larger than this (bytes of their arrays) are not kept
MAX_BYTES = 256 * 2 ** 20


def demo_cache_dir() -> str:
    """The folder of the kept demo models of this igavox version."""
    from ..version import __version__
    base = os.environ.get("IGAVOX_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "igavox")
    return os.path.join(base, f"demos-{__version__}")


def _key(name: str, options: dict) -> str:
    import numpy as np

    from ..precompile import _stamp
    text = json.dumps([name, options, _stamp(), np.__version__, sys.version], sort_keys=True,
                      default=repr)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _nbytes(model) -> int:
    """Bytes of the arrays a model holds (frames, fields, knots), each array once."""
    import numpy as np
    total, seen, todo = 0, set(), [model]
    while todo:
        obj = todo.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            total += obj.nbytes
        elif isinstance(obj, (list, tuple)):
            todo.extend(obj)
        elif isinstance(obj, dict):
            todo.extend(obj.values())
        elif type(obj).__module__.startswith("igavox.") and hasattr(obj, "__dict__"):
            todo.extend(vars(obj).values())     # igavox's own model objects only
    return total


def build_cached(name: str, **options):
    """:func:`igavox.demos.build` of ``name``, from the cache when it was built before.

    A cache that cannot be read or written (read-only home, a damaged file) only
    means the demo is built.
    """
    from . import build
    folder = demo_cache_dir()
    path = os.path.join(folder, f"{name}-{_key(name, options)}.pickle")
    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError,
            ValueError, TypeError):
        pass
    model = build(name, **options)
    if _nbytes(model) <= MAX_BYTES:
        try:
            os.makedirs(folder, exist_ok=True)
            tmp = f"{path}.{os.getpid()}.tmp"
            with open(tmp, "wb") as fh:
                pickle.dump(model, fh, protocol=5)
            os.replace(tmp, path)
            for old in glob.glob(os.path.join(folder, f"{name}-*.pickle")):
                if old != path:       # an older version of the code's build
                    os.remove(old)
        except OSError:
            pass
    return model
