"""Every data block of a raster decodes: the deep check of `riskflow validate --deep`.

GDAL's GeoTIFF reader stops inflating a DEFLATE block once it has the block's
pixels, so it never reads the zlib stream's Adler-32 trailer, and a damaged
block can decode to garbage without an error. This check decodes every block
through GDAL (a decoding error raises) and, for a local DEFLATE GeoTIFF, also
inflates each block's raw bytes with Python's zlib, which verifies the
checksum. The first bad block is named by its block row and column, band and
byte range. It reads the whole file, so it is an explicit option, not part of
every run's checks.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import rasterio
from rasterio.errors import RasterioIOError

from riskflow.raster.gdal_paths import is_virtual
from riskflow.raster.geo import GeoError

DEFLATE = ("deflate", "adobe_deflate")


def check_blocks(path: str | Path) -> int:
    """Decode every block of every band; GeoError naming the first that fails. Returns the number of blocks."""
    with rasterio.open(path) as ds:
        pixel = ds.interleaving is not None and ds.interleaving.name == "pixel"
        bands = [1] if pixel else list(ds.indexes)
        raw = None
        compression = ds.compression.name.lower() if ds.compression is not None else None
        if ds.driver == "GTiff" and compression in DEFLATE and not is_virtual(path):
            raw = open(path, "rb")
        n = 0
        try:
            for b in bands:
                for (i, j), win in ds.block_windows(b):
                    where = f"block (row {i}, col {j}) of band {b}"
                    try:
                        ds.read(list(ds.indexes) if pixel else b, window=win)
                    except RasterioIOError as e:
                        raise GeoError(f"{path}: damaged data: {where} does not decode ({str(e).splitlines()[0]}); copy or download it again") from None
                    if raw is not None:
                        offset = int(ds.get_tag_item(f"BLOCK_OFFSET_{j}_{i}", "TIFF", bidx=b) or 0)
                        size = int(ds.get_tag_item(f"BLOCK_SIZE_{j}_{i}", "TIFF", bidx=b) or 0)
                        if size:
                            raw.seek(offset)
                            try:
                                zlib.decompress(raw.read(size))
                            except zlib.error as e:
                                raise GeoError(
                                    f"{path}: damaged data: {where} (bytes {offset:,}–{offset + size:,}) fails its DEFLATE "
                                    f"check ({e}); copy or download it again"
                                ) from None
                    n += 1
        finally:
            if raw is not None:
                raw.close()
    return n
