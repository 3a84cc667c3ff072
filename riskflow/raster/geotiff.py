"""The creation options of every GeoTIFF and COG riskflow writes, defined once.

Working rasters are tiled 256² GeoTIFFs compressed with deflate (the predictor
suits the data type); finished rasters are COGs with 512² blocks and overviews.
"""

from __future__ import annotations

import numpy as np


def gtiff_options(dtype: str) -> dict:
    """Creation options of a tiled working GeoTIFF of `dtype` (floating-point predictor for floats)."""
    float_data = np.dtype(dtype).kind == "f"
    return dict(driver="GTiff", dtype=dtype, tiled=True, blockxsize=256, blockysize=256, compress="deflate",
                predictor=3 if float_data else 2, bigtiff="IF_SAFER")  # fmt: skip


def cog_options(overview_resampling: str) -> dict:
    """Options of rasterio.shutil.copy that finish a working GeoTIFF as a COG with overviews.

    DEFLATE (every GIS reads it) at level 1: the float rasters of a 1536² Dubai run come out 2 % larger than at
    GDAL's default level 6 and take 0.6× the CPU time (benchmarks/README.md, issue 28).
    """
    return dict(driver="COG", compress="DEFLATE", level=1, predictor="YES", blocksize=512,
                overview_resampling=overview_resampling, bigtiff="IF_SAFER")  # fmt: skip
