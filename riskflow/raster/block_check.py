"""Every data block a read touches decodes: the deep check of `riskflow validate --deep`, and every run's reads.

GDAL's GeoTIFF reader stops inflating a DEFLATE block once it has the block's
pixels, so it never reads the zlib stream's Adler-32 trailer, and a damaged
block decodes to garbage without an error; a JPEG block of noise decodes with
only a warning (`Corrupt JPEG data`). So a read is checked twice: GDAL's
errors and warnings while it runs are failures (:func:`gdal_complaints`), and
for a local DEFLATE GeoTIFF each block's raw bytes are also inflated by
Python's zlib, which verifies the checksum. A bad block is named by its block
row and column, band and byte range. :func:`check_blocks` reads the whole
file, so it is an explicit option; :func:`read_checked` checks only the blocks
of its window, once per process.
"""

from __future__ import annotations

import contextlib
import logging
import re
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import rasterio
from rasterio.errors import RasterioIOError
from rasterio.windows import Window

from riskflow.raster.gdal_paths import is_virtual
from riskflow.raster.geo import GeoError

DEFLATE = ("deflate", "adobe_deflate")
GDAL_LOGGER = "rasterio._err"  # where rasterio's GDAL error handler logs GDAL's warnings and non-fatal errors
_VERIFIED: set[tuple[str, int, int, int, int]] = set()  # (file, mtime_ns, band, block row, block col) inflated fine


class _Collect(logging.Handler):
    """The GDAL messages logged in one thread (GDAL calls its error handler in the thread that reads)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.thread, self.messages = threading.get_ident(), []

    def emit(self, record):
        if record.thread == self.thread:
            self.messages.append(re.sub(r"^CPLE_\w+:", "", record.getMessage().splitlines()[0]))


@contextlib.contextmanager
def gdal_complaints() -> Iterator[list[str]]:
    """The list of GDAL's warnings and errors raised in this thread while the block runs (not printed)."""
    log = logging.getLogger(GDAL_LOGGER)
    handler = _Collect()
    if log.getEffectiveLevel() > logging.WARNING:
        log.setLevel(logging.WARNING)
    log.addHandler(handler)
    try:
        yield handler.messages
    finally:
        log.removeHandler(handler)


def _damaged(path, where: str, why: str) -> GeoError:
    return GeoError(f"{path}: damaged data: {where} {why}; copy or download it again")


def _deflate_file(ds, path):
    """The raw file of a local DEFLATE GeoTIFF (whose blocks zlib can verify), else None."""
    compression = ds.compression.name.lower() if ds.compression is not None else None
    if ds.driver == "GTiff" and compression in DEFLATE and not is_virtual(path):
        return open(path, "rb")
    return None


def _inflate(ds, raw, path, band: int, i: int, j: int) -> None:
    """Inflate block (i, j) of `band` with zlib (which checks its Adler-32); GeoError naming it if that fails."""
    offset = int(ds.get_tag_item(f"BLOCK_OFFSET_{j}_{i}", "TIFF", bidx=band) or 0)
    size = int(ds.get_tag_item(f"BLOCK_SIZE_{j}_{i}", "TIFF", bidx=band) or 0)
    if not size:
        return
    raw.seek(offset)
    try:
        zlib.decompress(raw.read(size))
    except zlib.error as e:
        raise _damaged(path, f"block (row {i}, col {j}) of band {band} (bytes {offset:,}–{offset + size:,})",
                       f"fails its DEFLATE check ({e})") from None


def _bands(ds) -> list[int]:
    """The bands whose blocks are stored apart: band 1 alone for pixel interleaving."""
    return [1] if ds.interleaving is not None and ds.interleaving.name == "pixel" else list(ds.indexes)


def check_blocks(path: str | Path) -> int:
    """Decode every block of every band; GeoError naming the first that fails. Returns the number of blocks."""
    with rasterio.open(path) as ds:
        pixel = ds.interleaving is not None and ds.interleaving.name == "pixel"
        raw = _deflate_file(ds, path)
        n = 0
        try:
            for b in _bands(ds):
                for (i, j), win in ds.block_windows(b):
                    where = f"block (row {i}, col {j}) of band {b}"
                    with gdal_complaints() as complaints:
                        try:
                            ds.read(list(ds.indexes) if pixel else b, window=win)
                        except RasterioIOError as e:
                            raise _damaged(path, where, f"does not decode ({str(e).splitlines()[0]})") from None
                    if complaints:
                        raise _damaged(path, where, f"does not decode cleanly (GDAL: {complaints[0]})")
                    if raw is not None:
                        _inflate(ds, raw, path, b, i, j)
                    n += 1
        finally:
            if raw is not None:
                raw.close()
    return n


def _blocks_under(ds, window: Window, band: int) -> Iterator[tuple[int, int]]:
    """(block row, block col) of every block of `band` that `window` (clipped to the raster) touches."""
    bh, bw = ds.block_shapes[band - 1]
    r0, c0 = max(0, int(window.row_off)), max(0, int(window.col_off))
    r1 = min(ds.height, int(np.ceil(window.row_off + window.height)))
    c1 = min(ds.width, int(np.ceil(window.col_off + window.width)))
    if r1 > r0 and c1 > c0:
        for i in range(r0 // bh, (r1 - 1) // bh + 1):
            for j in range(c0 // bw, (c1 - 1) // bw + 1):
                yield i, j


def _verify_window(ds, path, window: Window, bands: list[int]) -> None:
    """zlib-check each DEFLATE block under `window` of the bands read (each block once per process)."""
    raw = _deflate_file(ds, path)
    if raw is None:
        return
    stamp = Path(path).stat().st_mtime_ns
    with raw:
        for b in [1] if _bands(ds) == [1] else bands:
            for i, j in _blocks_under(ds, window, b):
                key = (str(path), stamp, b, i, j)
                if key not in _VERIFIED:
                    _inflate(ds, raw, path, b, i, j)
                    _VERIFIED.add(key)


def _locate(path, window: Window, bands: list[int], complaints: list[str]) -> GeoError:
    """The damage GDAL complained of while reading `window`, named by block: each block under it read alone, in a
    fresh dataset (GDAL's block cache would not decode a block twice)."""
    with rasterio.open(path) as ds:
        pixel = _bands(ds) == [1]
        for b in [1] if pixel else bands:
            bh, bw = ds.block_shapes[b - 1]
            for i, j in _blocks_under(ds, window, b):
                with gdal_complaints() as own:
                    ds.read(bands if pixel else b, window=Window(j * bw, i * bh, bw, bh).intersection(Window(0, 0, ds.width, ds.height)))
                if own:
                    return _damaged(path, f"block (row {i}, col {j}) of band {b}", f"does not decode cleanly (GDAL: {own[0]})")
    where = f"the window at pixel (row {int(window.row_off)}, col {int(window.col_off)})"
    return _damaged(path, where, f"does not decode cleanly (GDAL: {complaints[0]})")


def read_checked(ds, path, bands: list[int], window: Window, **read) -> np.ndarray:
    """`ds.read(bands, window=window, **read)`, refused as damaged data (GeoError naming the file and block) when GDAL
    complains while reading or a DEFLATE block under the window fails its checksum."""
    _verify_window(ds, path, window, bands)
    with gdal_complaints() as complaints:
        data = ds.read(bands, window=window, **read)
    if complaints:
        raise _locate(path, window, bands, complaints)
    return data
