"""The installed igavox's version (its own module, so that any module can read it
without importing the package's ``__init__`` and everything that imports)."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("igavox")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

__all__ = ["__version__"]
