"""File names made from names a job gives (vehicles, demands): safe on every file system, still telling.

A name that is already a short run of letters, digits, '.', '_' and '-' is used as
it is; any other is reduced to those characters, cut to a length every file
system takes, and followed by a short hash of the real name, so two names never
share a file. The real names stay inside the files (titles, JSON, CSV).
"""

from __future__ import annotations

import hashlib
import re

MAX_SLUG = 48  # characters; with a prefix and suffix, far under any file system's 255-byte limit
UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def slug(name: str) -> str:
    """`name` as a file-name part: itself when safe and short, else its safe characters and a hash."""
    safe = UNSAFE.sub("-", name).strip("-.")
    if name and safe == name and len(name) <= MAX_SLUG:
        return name
    digest = hashlib.blake2b(name.encode("utf-8", "surrogatepass"), digest_size=4).hexdigest()
    return f"{safe[:MAX_SLUG - 9]}-{digest}" if safe else digest
