"""Where a store's files live: a local directory, or object storage and HTTP through fsspec.

A store path is a local path, a ``file://`` URL (read as the local path it
names), or an fsspec URL (``s3://bucket/run.zarr``, ``gs://...``,
``https://host/run.zarr``, ``memory://...``).  Local paths keep their own
code paths everywhere (atomic renames, the OS file lock); this module gives
the few file operations the store needs (exists, read, write, list, remove)
for both, so that the store code reads the same for either.

fsspec and its protocol packages (s3fs, gcsfs, aiohttp for HTTP) are
imported only when a URL is used: ``import igavox`` never imports them.  A
URL whose protocol needs a missing package fails with one line naming it
and the ``remote`` extra.

Options for the file system (endpoint, credentials, anonymous access) come
from the usual places (``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ...,
fsspec's configuration files and ``FSSPEC_<PROTOCOL>_<OPTION>`` variables)
and from :data:`OPTIONS_ENV` (JSON, set by the CLI's ``--storage-option``),
which child processes (Dask workers) inherit.
"""

from __future__ import annotations

import json
import os
import re
from typing import Any

from ..errors import IgavoxError

__all__ = ["is_url", "normalize", "absolute", "join", "storage_options", "filesystem", "exists",
           "isfile", "read_bytes", "write_bytes", "remove", "find", "size", "zarr_store",
           "remote_errors", "read_only_protocol", "no_store", "check_store_url", "protocol", "OPTIONS_ENV"]

#: JSON object of fsspec storage options used for every URL (``--storage-option``)
OPTIONS_ENV = "IGAVOX_STORAGE_OPTIONS"
_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://")
#: protocol -> the package that implements it for fsspec
_PACKAGES = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs",
             "abfs": "adlfs", "http": "aiohttp", "https": "aiohttp"}
_READ_ONLY = ("http", "https")
#: protocols whose file systems cache listings (``use_listings_cache``)
_LISTING_CACHE = ("s3", "s3a", "gs", "gcs", "http", "https", "az", "abfs")


def is_url(path) -> bool:
    """Whether ``path`` is an fsspec URL other than ``file://`` (a remote store)."""
    m = _SCHEME.match(str(path))
    return bool(m) and m.group(1).lower() != "file"


def protocol(path: str) -> str:
    m = _SCHEME.match(path)
    return m.group(1).lower() if m else "file"


def read_only_protocol(path: str) -> bool:
    """Whether stores at ``path`` can only be read (plain HTTP)."""
    return is_url(path) and protocol(path) in _READ_ONLY


def normalize(path) -> str:
    """The store path as the store code uses it: ``file://`` URLs become their local
    path, URLs lose a trailing slash, local paths are left as given."""
    p = os.fspath(path)
    if p.lower().startswith("file://"):
        p = p[len("file://"):] or "/"
        if p.startswith("localhost/"):
            p = p[len("localhost"):]
        return p.rstrip("/") or "/"
    if is_url(p):
        return p.rstrip("/")
    return p


def absolute(path) -> str:
    """The store path as manifests and caches name it: a URL as given, a local path
    made absolute."""
    p = normalize(path)
    return p if is_url(p) else os.path.abspath(p)


def join(base: str, *parts: str) -> str:
    """``base/part/...``: ``os.path.join`` locally, ``/`` for URLs."""
    if not is_url(base):
        return os.path.join(base, *parts)
    return "/".join([base.rstrip("/"), *(q.strip("/") for q in parts if q)])


def storage_options() -> dict[str, Any]:
    """The fsspec options of :data:`OPTIONS_ENV` (empty when unset)."""
    raw = os.environ.get(OPTIONS_ENV)
    if not raw:
        return {}
    try:
        opts = json.loads(raw)
    except ValueError:
        raise IgavoxError(f"{OPTIONS_ENV}: not a JSON object of storage options") from None
    if not isinstance(opts, dict):
        raise IgavoxError(f"{OPTIONS_ENV}: not a JSON object of storage options")
    return opts


def _missing(url: str, exc: BaseException) -> IgavoxError:
    proto = protocol(url)
    pkg = _PACKAGES.get(proto) or getattr(exc, "name", None) or "its fsspec package"
    how = "'igavox[remote]'" if pkg in ("s3fs", "aiohttp", "fsspec") else pkg
    return IgavoxError(f"{url}: {proto}:// stores need the package {pkg} (pip install "
                       f"{how})")


def _options(url: str) -> dict[str, Any]:
    """The storage options for ``url``: :func:`storage_options`, and no listings cache
    (another process writes the store: what exists must be asked, not remembered)."""
    opts = storage_options()
    if protocol(url) in _LISTING_CACHE:
        opts.setdefault("use_listings_cache", False)
    return opts


def filesystem(url: str):
    """``(fsspec file system, path inside it)`` of a URL (synchronous instance)."""
    try:
        import fsspec
    except ImportError as exc:
        raise _missing(url, exc) from None
    try:
        return fsspec.core.url_to_fs(url, **_options(url))
    except ImportError as exc:
        raise _missing(url, exc) from None
    except ValueError as exc:
        if "protocol" in str(exc).lower():
            raise IgavoxError(f"{url}: unknown storage protocol {protocol(url)!r} "
                              "(fsspec knows none by that name)") from None
        raise IgavoxError(f"{url}: bad storage options ({exc})") from None
    except TypeError as exc:
        raise IgavoxError(f"{url}: bad storage options ({exc})") from None


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}"[:300] if text else type(exc).__name__


def remote_errors(url: str, doing: str, exc: BaseException) -> IgavoxError:
    """One line for a failed remote operation (no such bucket, host unreachable, ...)."""
    hint = ""
    if isinstance(exc, PermissionError) or "AccessDenied" in str(exc) \
            or "InvalidAccessKeyId" in str(exc) or "SignatureDoesNotMatch" in str(exc):
        hint = "access refused: check the credentials and the bucket's permissions; "
    return IgavoxError(f"{url}: cannot {doing} ({hint}{_why(exc)})")


def _call(url: str, doing: str, fn, *args, missing_ok: bool = False, **kw):
    """``fn(*args)``; its errors (FileNotFoundError apart) as one-line IgavoxError."""
    try:
        return fn(*args, **kw)
    except FileNotFoundError:
        raise
    except IgavoxError:
        raise
    except Exception as exc:   # botocore, aiohttp and fsspec raise many kinds
        if missing_ok and _is_missing(exc):
            raise FileNotFoundError(url) from None
        raise remote_errors(url, doing, exc) from None


def _is_missing(exc: BaseException) -> bool:
    text = f"{type(exc).__name__} {exc}"
    return "404" in text or "NoSuchKey" in text or "Not Found" in text


def exists(path: str) -> bool:
    """Whether a file (object) is at ``path``; locally also a directory."""
    if not is_url(path):
        return os.path.exists(path)
    fs, p = filesystem(path)
    try:
        if protocol(path) in _READ_ONLY:    # HTTP's exists() takes a dead host for a 404
            _call(path, "reach the store", fs.info, p, missing_ok=True)
            return True
        return bool(_call(path, "reach the store", fs.exists, p))
    except FileNotFoundError:
        return False


def isfile(path: str) -> bool:
    """Whether a file (an object) is at ``path``."""
    if not is_url(path):
        return os.path.isfile(path)
    fs, p = filesystem(path)
    try:
        if protocol(path) in _READ_ONLY:    # (as in exists())
            info = _call(path, "reach the store", fs.info, p, missing_ok=True)
            return info.get("type", "file") == "file"
        return bool(_call(path, "reach the store", fs.isfile, p))
    except FileNotFoundError:
        return False


def read_bytes(path: str) -> bytes:
    """The bytes of the file at ``path``.

    Raises
    ------
    FileNotFoundError
        Nothing is there.
    OSError, IgavoxError
        It cannot be read (locally an OSError, remotely one line).
    """
    if not is_url(path):
        with open(path, "rb") as fh:
            return fh.read()
    fs, p = filesystem(path)
    return _call(path, "read", fs.cat_file, p, missing_ok=True)


def write_bytes(path: str, data: bytes) -> None:
    """Write a whole object at once (one PUT: readers see the old or the new bytes)."""
    fs, p = filesystem(path)
    _call(path, "write", fs.pipe_file, p, data)


def remove(path: str) -> None:
    """Remove an object (a no-op when it is not there)."""
    fs, p = filesystem(path)
    try:
        _call(path, "remove", fs.rm_file, p, missing_ok=True)
    except FileNotFoundError:
        pass


def find(base: str) -> list[str]:
    """Paths relative to ``base`` (``/``-separated) of every file below it, sorted."""
    if not is_url(base):
        out = []
        for d, _, files in os.walk(base):
            out.extend(os.path.relpath(os.path.join(d, f), base).replace(os.sep, "/")
                       for f in files)
        return sorted(out)
    fs, p = filesystem(base)
    try:
        found = _call(base, "list", fs.find, p, missing_ok=True)
    except FileNotFoundError:
        return []
    p = p.rstrip("/")
    return sorted(f[len(p) + 1:] for f in found if f.startswith(p + "/"))


def size(path: str) -> int:
    """Bytes of the file at ``path`` (0 when it is not there)."""
    if not is_url(path):
        try:
            return os.path.getsize(path)
        except OSError:
            return 0
    fs, p = filesystem(path)
    try:
        return int(_call(path, "read", fs.size, p, missing_ok=True) or 0)
    except FileNotFoundError:
        return 0


def no_store(path: str) -> IgavoxError:
    """The error for a URL with no root ``zarr.json``: names a missing S3 bucket, or an
    HTTP host that does not answer."""
    if protocol(path) in ("s3", "s3a"):
        fs, p = filesystem(path)
        bucket = p.split("/", 1)[0]
        try:
            there = _call(path, "reach the store", fs.exists, bucket)
        except (FileNotFoundError, IgavoxError):
            there = True
        if not there:
            return IgavoxError(f"{path}: no such voxel store (no bucket {bucket!r} there, "
                               "or no access to it)")
    elif protocol(path) in _READ_ONLY:     # a 404, or a host that does not answer?
        try:
            read_bytes(join(path, "zarr.json"))
        except IgavoxError as exc:
            return exc
        except FileNotFoundError:
            pass
    return IgavoxError(f"{path}: no such voxel store (no zarr.json there)")


def check_store_url(path: str, *, writing: bool) -> None:
    """Raise unless a store is at the URL ``path`` (its root ``zarr.json``), and
    (``writing``) unless its protocol can be written."""
    if writing and read_only_protocol(path):
        raise IgavoxError(f"{path}: {protocol(path)}:// stores are read only")
    if not exists(join(path, "zarr.json")):
        raise no_store(path)


def zarr_store(path: str, *, read_only: bool):
    """The zarr store of a store path: ``LocalStore``, or ``FsspecStore`` for a URL."""
    import zarr
    if not is_url(path):
        return zarr.storage.LocalStore(path, read_only=read_only)
    filesystem(path)            # a missing package or bad options: one line
    try:
        return zarr.storage.FsspecStore.from_url(path, storage_options=_options(path),
                                                 read_only=read_only)
    except ImportError as exc:
        raise _missing(path, exc) from None
