"""One run at a time per run folder: an OS lock that the kernel releases when its holder dies.

`hold(folder)` takes an exclusive, non-blocking `fcntl.flock` on
`folder/.riskflow.lock` before anything else in the folder is written, and
keeps it for the whole run. The holder's pid, host and start time are written
into the lock file so that a second run can say who holds it; the file itself
stays (removing a lock file while another process waits on it would let two
runs hold two different files). A kill -9 or a power cut releases the lock with
the process, so there is never a stale lock to clear by hand. flock works on
local file systems and, on Linux, on NFS (as a POSIX lock on the server).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

LOCK_FILE = ".riskflow.lock"
HOLDER_WAIT_S = 0.5  # how long a refused run waits for a holder that just took the lock to write who it is


class FolderBusy(ValueError):
    """The run folder is held by another run; one line naming the folder and the holder."""


def holder(path: Path) -> str:
    """Who holds the lock at `path`, as written by that holder (it writes just after locking)."""
    deadline = time.monotonic() + HOLDER_WAIT_S
    while True:
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
            return f"pid {info['pid']} on host {info['host']}, started {info['started']}"
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() > deadline:
                return "another process (it has not said who it is)"
            time.sleep(0.02)


@contextlib.contextmanager
def hold(folder: Path, command: str = "run") -> Iterator[Path]:
    """Create `folder` if needed and hold its lock for the block; FolderBusy at once if another run holds it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FolderBusy(
                f"{folder}: run folder is in use by another riskflow run ({holder(path)}); "
                "wait for it to finish or give another --out"
            ) from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock
