"""The driver's memory: hand freed heap back to the OS between stages, keep it for reuse during inference, report peak RSS.

glibc keeps memory freed by the dask worker threads in their own arenas; the
next stage allocates from the main thread's arena on top of it, so without a
trim a long run's resident size ratchets up with the number of tiles. One
malloc_trim per stage (the same call dask.distributed recommends for its
workers, whose Nanny already sets MALLOC_TRIM_THRESHOLD_) keeps peak memory a
function of the tile and the stage, not of the mosaic.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import resource
import sys
from collections.abc import Iterator
from contextlib import contextmanager


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:  # pragma: no cover - no loadable C library
        return None
    return libc if hasattr(libc, "malloc_trim") else None  # musl has no malloc_trim


_LIBC = _libc()


def release_free_heap() -> None:
    """Return every arena's free pages to the OS (glibc malloc_trim); a no-op elsewhere."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # glibc mallopt parameters
DEFAULT_TRIM, DEFAULT_MMAP_MAX = 128 * 1024, 65536  # glibc's defaults


@contextmanager
def heap_reuse() -> Iterator[None]:
    """While inside, freed memory stays in the heap for the next allocation (no mmap, no automatic trim); on exit
    glibc's defaults return and the free heap goes back to the OS.

    A network pass allocates and frees activations of up to tens of MB; glibc serves each above its mmap
    threshold (32 MB at most) with a fresh mmap, whose every page then faults on first touch — for the
    U-Net's TTA ≈ 10⁵ faults and a third of a tile's CPU time (benchmarks/README.md, perception). Process-wide:
    it reaches the threads of the threads scheduler, not other processes' workers.
    """
    if _LIBC is None:
        yield
        return
    _LIBC.mallopt(M_MMAP_MAX, 0)
    _LIBC.mallopt(M_TRIM_THRESHOLD, 1 << 30)
    try:
        yield
    finally:
        _LIBC.mallopt(M_MMAP_MAX, DEFAULT_MMAP_MAX)
        _LIBC.mallopt(M_TRIM_THRESHOLD, DEFAULT_TRIM)
        _LIBC.malloc_trim(0)


def peak_rss_mb() -> float:
    """This process's peak resident set size so far, in MB (what /usr/bin/time -v reports at exit)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(peak / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)
