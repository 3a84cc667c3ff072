"""Outputs appear atomically: written under a temporary name in the same folder, then renamed.

A reader (or a resumed run) therefore sees either the whole file or none of it,
whatever kills the writer.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


FILE_MODE = _file_mode()  # what open() gives a new file (mkstemp alone would leave 0600)


WRITING = "while writing "  # the note `writing` adds; the CLI's error line names that file


@contextlib.contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """Note `path` on an exception raised inside the block (an inner note wins: it is more precise)."""
    try:
        yield
    except Exception as e:
        if not any(n.startswith(WRITING) for n in getattr(e, "__notes__", ())):
            e.add_note(f"{WRITING}{path}")
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds."""
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
        os.close(fd)
        tmp_path = Path(tmp)
        try:
            yield tmp_path
            os.chmod(tmp_path, FILE_MODE)
            os.replace(tmp_path, path)
        finally:
            tmp_path.unlink(missing_ok=True)
