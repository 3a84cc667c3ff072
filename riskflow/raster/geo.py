"""Raster geometry: the grid of a mosaic, and points given in its CRS, in lon/lat or as pixels.

Geometry comes from the raster: CRS and affine transform travel with every
output, and a pixel's world position is its centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio._err import CPLE_BaseError
from rasterio.crs import CRS
from rasterio.errors import CRSError, RasterioIOError
from rasterio.transform import Affine
from rasterio.warp import transform as warp_transform

from riskflow.raster.gdal_paths import file_problem, is_virtual

WGS84 = CRS.from_epsg(4326)


class GeoError(ValueError):
    """Bad raster or point input; the message names the file or point at fault."""


@dataclass(frozen=True)
class Grid:
    """A north-up raster grid: size, affine transform, CRS (None for a bare image) and ground pixel size."""

    width: int
    height: int
    transform: Affine
    crs: CRS | None
    nominal: bool = False
    ground_pixel: float | None = None  # metres; read_grid sets it (see read_grid), else |transform.a|

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    @property
    def pixel_size(self) -> float:
        """Ground size of one (square) pixel in metres: the one number every distance in planning uses."""
        return self.ground_pixel if self.ground_pixel is not None else abs(self.transform.a)

    def xy(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of pixel centres."""
        rows = np.asarray(rows, float) + 0.5
        cols = np.asarray(cols, float) + 0.5
        t = self.transform
        return t.a * cols + t.b * rows + t.c, t.d * cols + t.e * rows + t.f

    def rowcol(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (row, col) containing world points."""
        inv = ~self.transform
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        cols = inv.a * x + inv.b * y + inv.c
        rows = inv.d * x + inv.e * y + inv.f
        return np.floor(rows).astype(np.int64), np.floor(cols).astype(np.int64)

    def lonlat(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 lon/lat of world points (for GeoJSON and the Foxglove Map panel)."""
        if self.crs is None:
            raise GeoError("the raster has no CRS: lon/lat are undefined")
        lon, lat = warp_transform(self.crs, WGS84, np.atleast_1d(x).tolist(), np.atleast_1d(y).tolist())
        return np.asarray(lon), np.asarray(lat)

    def bounds(self) -> tuple[float, float, float, float]:
        """(left, bottom, right, top) in world coordinates."""
        t = self.transform
        xs = (t.c, t.c + t.a * self.width)
        ys = (t.f, t.f + t.e * self.height)
        return min(xs), min(ys), max(xs), max(ys)


def nominal_transform(pixel_size: float) -> Affine:
    """North-up transform of a nominal local grid: origin (0, 0) at the top-left corner."""
    return Affine(pixel_size, 0.0, 0.0, 0.0, -pixel_size, 0.0)


SCALE_TOLERANCE = 0.01  # ground pixels must be square and uniform, and CRS metres true, to within 1 %


def read_grid(path: str | Path, *, nominal_crs: str | None = None, nominal_pixel: float | None = None) -> Grid:
    """Open a raster and check it: a non-empty, complete raster file, north-up, square pixels, with a CRS.

    A raster without CRS (or without any georeferencing) is an error unless a
    nominal grid is given, in which case the nominal CRS and pixel size are used
    and the grid is flagged as nominal.

    Distances: the ground pixel size is the CRS's own pixel size when its unit
    is a ground metre (feet converted) to within 1 % at this mosaic, as for UTM
    or a national grid; otherwise (lon/lat degrees, Web Mercator) it is the
    geodesic size of a pixel at the mosaic's centre, provided pixels are square
    and the same size on the ground to within 1 % across the mosaic. A raster
    that is neither is refused with the gdalwarp command that reprojects it.
    """
    if not is_virtual(path):  # a GDAL virtual path (/vsizip/, /vsicurl/, ...) is checked by opening it
        path = Path(path)
        problem = file_problem(path)  # before any open: a FIFO would block forever
        if problem:
            raise GeoError(f"{path}: {problem}")
        if not path.exists():
            raise GeoError(f"{path}: file not found")
        if path.is_file() and path.stat().st_size == 0:
            raise GeoError(f"{path}: file is empty (0 bytes)")
    try:
        with rasterio.open(path) as ds:
            width, height, transform, crs = ds.width, ds.height, ds.transform, ds.crs
            if width and height:
                _check_complete(ds, path)
    except RasterioIOError as e:
        raise GeoError(f"{path}: not a readable raster ({str(e).splitlines()[0]})") from None
    if width == 0 or height == 0:
        raise GeoError(f"{path}: raster is empty ({width}×{height} pixels)")
    if nominal_pixel is not None:
        ncrs = CRS.from_wkt(nominal_crs) if nominal_crs.startswith("LOCAL_CS") else CRS.from_user_input(nominal_crs)
        return Grid(width, height, nominal_transform(nominal_pixel), ncrs, True, float(nominal_pixel))
    if crs is None or transform == Affine.identity():
        raise GeoError(
            f"{path}: raster has no CRS/georeferencing; georeference it (e.g. gdal_translate -a_srs -a_ullr) "
            "or give the job an explicit input.nominal_grid"
        )
    if transform.b != 0 or transform.d != 0:
        raise GeoError(
            f"{path}: rotated or sheared transform {tuple(transform)[:6]}; warp it north-up first "
            "(gdalwarp -t_srs <crs> in.tif out.tif)"
        )
    if transform.e > 0:
        raise GeoError(f"{path}: south-up raster (positive pixel height); warp it north-up first (gdalwarp)")
    if not (crs.is_projected or crs.is_geographic):
        raise GeoError(
            f"{path}: CRS {_crs_name(crs)!r} is a local grid with no link to lon/lat; "
            "give the job an input.nominal_grid to run on it as a nominal grid"
        )
    if crs.is_projected and not math.isclose(abs(transform.a), abs(transform.e), rel_tol=1e-6):
        raise GeoError(f"{path}: non-square pixels {abs(transform.a)} × {abs(transform.e)}; resample to square pixels (gdalwarp -tr)")
    return Grid(width, height, transform, crs, False, _ground_pixel_size(path, transform, crs, width, height))


def _crs_name(crs: CRS) -> str:
    from pyproj import CRS as ProjCRS

    return ProjCRS.from_wkt(crs.to_wkt()).name


def _check_complete(ds, path: Path) -> None:
    """Refuse a truncated file before any work: every GeoTIFF block must lie inside the file.

    Other formats are decoded sequentially, so reading their last row proves the file complete.
    """
    if ds.driver != "GTiff" or is_virtual(path):  # no local size to compare block ends with
        ds.read(window=rasterio.windows.Window(0, ds.height - 1, ds.width, 1))
        return
    size = path.stat().st_size
    bands = [1] if ds.interleaving is not None and ds.interleaving.name == "pixel" else list(ds.indexes)
    for b in bands:
        for (i, j), _ in ds.block_windows(b):
            offset = int(ds.get_tag_item(f"BLOCK_OFFSET_{j}_{i}", "TIFF", bidx=b) or 0)
            length = int(ds.get_tag_item(f"BLOCK_SIZE_{j}_{i}", "TIFF", bidx=b) or 0)
            if offset + length > size:
                raise GeoError(
                    f"{path}: truncated or damaged file: block (row {i}, col {j}) of band {b} ends at byte "
                    f"{offset + length:,} but the file has {size:,} bytes; copy or download it again"
                )


def _ground_pixel_size(path: Path, transform: Affine, crs: CRS, width: int, height: int) -> float:
    """Ground metres per pixel under the rule of :func:`read_grid`, or GeoError saying how to reproject."""
    from pyproj import Geod

    # A one-pixel step along columns and along rows at the centre and the four edge midpoints.
    cols = np.array([width / 2, 0.5, width - 0.5, width / 2, width / 2])
    rows = np.array([height / 2, height / 2, height / 2, 0.5, height - 0.5])
    xs, ys = [], []
    for dc, dr in ((0, 0), (1, 0), (0, 1)):
        x, y = transform @ (cols + dc, rows + dr)
        xs += list(x)
        ys += list(y)
    try:
        lon, lat = (np.asarray(v) for v in warp_transform(crs, WGS84, xs, ys))
    except (CPLE_BaseError, CRSError):
        raise GeoError(f"{path}: PROJ cannot convert CRS {_crs_name(crs)!r} to lon/lat; reproject the mosaic (gdalwarp -t_srs)") from None
    n = cols.size
    geod = Geod(ellps="WGS84")
    along_cols = geod.inv(lon[:n], lat[:n], lon[n : 2 * n], lat[n : 2 * n])[2]
    along_rows = geod.inv(lon[:n], lat[:n], lon[2 * n :], lat[2 * n :])[2]
    ground = float(along_cols[0] + along_rows[0]) / 2
    if crs.is_projected:
        own = abs(transform.a) * crs.linear_units_factor[1]
        if abs(ground / own - 1) <= SCALE_TOLERANCE:
            return own
    steps = np.concatenate([along_cols, along_rows])
    if (steps.max() - steps.min()) / steps.max() <= SCALE_TOLERANCE:
        return ground
    zone = int((lon[0] + 180) // 6) % 60 + 1
    epsg = (32600 if lat[0] >= 0 else 32700) + zone
    what = "geographic (lon/lat degrees)" if crs.is_geographic else "projected"
    finest = min(along_cols[0], along_rows[0])
    raise GeoError(
        f"{path}: {what} CRS {crs.to_string()} has pixels of {along_cols.min():.3g}–{along_cols.max():.3g} m × "
        f"{along_rows.min():.3g}–{along_rows.max():.3g} m on the ground, not square and uniform to within "
        f"{SCALE_TOLERANCE:.0%}; reproject it to metres first, e.g. gdalwarp -t_srs EPSG:{epsg} -tr {finest:.3g} "
        f"{finest:.3g} -r bilinear {Path(path).name} out.tif (UTM zone {zone}{'N' if lat[0] >= 0 else 'S'})"
    )


def points_to_pixels(
    points: dict[str, list[float]], frame: str, grid: Grid, *, what: str = "point"
) -> dict[str, tuple[int, int]]:
    """Map named points given in `frame` ('crs', 'lonlat' or 'pixel' (row, col)) to pixel (row, col).

    Raises GeoError naming the first point outside the raster.
    """
    names = list(points)
    a = np.array([points[n] for n in names], float).reshape(-1, 2)
    if frame == "pixel":
        rows, cols = np.floor(a[:, 0]).astype(np.int64), np.floor(a[:, 1]).astype(np.int64)
    else:
        x, y = a[:, 0], a[:, 1]
        if frame == "lonlat":
            if grid.crs is None or grid.nominal:
                raise GeoError(f"{what} {names[0]!r}: lon/lat points need a georeferenced raster, not a nominal grid")
            xs, ys = warp_transform(WGS84, grid.crs, x.tolist(), y.tolist())
            x, y = np.asarray(xs), np.asarray(ys)
        rows, cols = grid.rowcol(x, y)
    out = {}
    for n, r, c, p in zip(names, rows, cols, a):
        if not (0 <= r < grid.height and 0 <= c < grid.width):
            raise GeoError(
                f"{what} {n!r} at {[float(v) for v in p]} ({frame}) lies outside the raster "
                f"(pixel row {r}, col {c}; raster is {grid.height} rows × {grid.width} cols)"
            )
        out[n] = (int(r), int(c))
    return out
