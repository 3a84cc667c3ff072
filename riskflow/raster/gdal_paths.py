"""GDAL virtual file paths (/vsizip/, /vsicurl/, /vsis3/, ...): kept exactly as written, checked by opening them.

pathlib would collapse their `//` (`/vsicurl/https://host/x.tif`, `/vsizip//abs/a.zip/x.tif`)
and no local file exists at them, so they are strings throughout riskflow and
only rasterio (GDAL) opens them. An archive path (`/vsizip/`, `/vsitar/`,
`/vsigzip/`) names a local archive, relative paths resolve against the job file
like any other input.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

PREFIX = "/vsi"
ARCHIVES = ("/vsizip/", "/vsitar/", "/vsigzip/")


def is_virtual(path: str | os.PathLike | None) -> bool:
    """True for a GDAL virtual path (a string starting with /vsi)."""
    return isinstance(path, str) and path.startswith(PREFIX)


def archive(path: str) -> tuple[str, str] | None:
    """(handler, local path after it) of an archive path whose archive is a local file, else None."""
    for handler in ARCHIVES:
        if path.startswith(handler):
            rest = path[len(handler):]
            if rest and not rest.startswith(("{", "vsi", "/vsi")):
                return handler, rest
    return None


def resolve(path: str, base: Path) -> str:
    """A virtual path with a relative local archive made absolute against `base`; others unchanged."""
    found = archive(path)
    if found is None or found[1].startswith("/"):
        return path
    handler, rest = found
    return handler + str((base / rest).resolve())  # handler + "/abs/..." = GDAL's absolute form "/vsizip//abs/..."


def file_problem(path: str | os.PathLike) -> str | None:
    """Why a local path is no file to read, found without opening it (opening a FIFO blocks until a writer
    comes): a symlink loop, a directory, a FIFO, device or socket; None for a regular file or a missing one
    (whose callers say "not found" themselves)."""
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        if e.errno == errno.ENOENT:
            return None
        return "too many levels of symbolic links" if e.errno == errno.ELOOP else f"cannot be read ({e.strerror})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "is a directory, not a file"
    kind = next(k for test, k in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                                  (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")) if test(mode))
    return f"is not a regular file ({kind}); riskflow reads only files"


def local_file(path: str | os.PathLike) -> Path | None:
    """The local file a path reads: itself, the archive file of an archive path, or None (remote)."""
    if not is_virtual(path):
        return Path(path)
    found = archive(path)
    if found is None:
        return None
    inner = Path(found[1])
    return next((p for p in (inner, *inner.parents) if p.is_file()), inner)
