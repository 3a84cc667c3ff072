"""Sparse labels a person drew on the mosaic, burnt onto its grid: the input of adapting the model to it.

A vector file (GeoPackage, GeoJSON, Shapefile: anything pyogrio reads) whose
features carry a class name in one attribute, reprojected to the mosaic's CRS
(on a nominal grid its coordinates are the grid's local metres, as routes.gpkg
writes them); polygons are burnt as they are, lines buffered to a stroke of
`line_width_m` and points to disks of `point_radius_m`, larger features first
so that a stroke drawn across a polygon stays on top. Or a raster on the
mosaic's grid: one band of class values with 255 unlabelled, or an RGB colour
mask whose unlisted colours are unlabelled. Either way the result is the labels of the
window that holds them, with the feature each pixel came from (a raster's
features are its connected regions of one class), so that whole features can
be held out for validation. Pixel centres decide, as rasterio.features does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
import rasterio.features
from rasterio.windows import Window

from riskflow.classes import NODATA_LABEL
from riskflow.raster.geo import Grid

RASTER_SUFFIXES = (".tif", ".tiff", ".png", ".vrt", ".img")


class SparseLabelsError(ValueError):
    """Sparse labels that cannot be used; the message names the file and the reason in one line."""


@dataclass(frozen=True)
class SparseLabels:
    """Labels (h, w) uint8 (255 = unlabelled) and feature ids (h, w) int32 (−1 = none) of the mosaic window
    whose top-left pixel is (row, col); feature_class[i] is feature i's class."""

    labels: np.ndarray
    features: np.ndarray
    row: int
    col: int
    feature_class: np.ndarray

    @property
    def window(self) -> Window:
        return Window(self.col, self.row, self.labels.shape[1], self.labels.shape[0])

    def pixels_per_class(self, num_classes: int) -> list[int]:
        return np.bincount(self.labels.ravel(), minlength=256)[:num_classes].tolist()


def read_sparse_labels(
    path: str | Path,
    grid: Grid,
    class_names: Sequence[str],
    *,
    attribute: str = "class",
    line_width_m: float = 2.0,
    point_radius_m: float = 2.0,
    colors: Mapping[tuple[int, int, int], int] | None = None,
    min_pixels: int = 1,
) -> SparseLabels:
    """The sparse labels of `path` on `grid`; SparseLabelsError when they are unusable: unknown class names,
    no CRS on a georeferenced mosaic, nothing inside the mosaic, a single class, fewer than `min_pixels`."""
    path = Path(path)
    if not path.is_file():
        raise SparseLabelsError(f"{path}: sparse labels file not found")
    if path.suffix.lower() in RASTER_SUFFIXES:
        out = _from_raster(path, grid, len(class_names), colors)
    else:
        out = _from_vector(path, grid, class_names, attribute, line_width_m, point_radius_m)
    counts = out.pixels_per_class(len(class_names))
    total = sum(counts)
    if total == 0:
        raise SparseLabelsError(f"{path}: no labelled pixel lies inside the mosaic ({grid.height}×{grid.width} px)")
    present = [class_names[i] for i, n in enumerate(counts) if n]
    if len(present) < 2:
        raise SparseLabelsError(f"{path}: every labelled pixel is class {present[0]!r}; adapting needs at least two classes")
    if total < min_pixels:
        raise SparseLabelsError(f"{path}: {total} labelled pixels inside the mosaic, fewer than adapt.min_pixels = {min_pixels}")
    return out


def _from_vector(path: Path, grid: Grid, class_names: Sequence[str], attribute: str, line_width_m: float,
                 point_radius_m: float) -> SparseLabels:  # fmt: skip
    import pyogrio
    import shapely

    try:
        meta, _, wkb, fields = pyogrio.raw.read(path)
    except Exception as e:  # pyogrio raises DataSourceError, DataLayerError, … on unreadable files
        raise SparseLabelsError(f"{path}: not a readable vector file ({' '.join(str(e).split())[:160]})") from None
    names = list(meta["fields"])
    if attribute not in names:
        raise SparseLabelsError(f"{path}: no attribute {attribute!r} (attributes: {', '.join(names) or 'none'}); "
                                "set input.sparse_labels_attribute")  # fmt: skip
    values = fields[names.index(attribute)]
    index = {n: i for i, n in enumerate(class_names)}
    geoms = shapely.from_wkb(wkb)
    keep = [i for i, g in enumerate(geoms) if g is not None and not g.is_empty]
    for i in keep:
        v = values[i]
        if not isinstance(v, str) or v.strip() not in index:
            raise SparseLabelsError(f"{path}: feature {i}: class {v!r} in attribute {attribute!r} is not one of the "
                                    f"job's classes ({', '.join(class_names)})")  # fmt: skip
    geoms = np.asarray(geoms[keep]) if keep else np.empty(0, object)
    classes = np.array([index[values[i].strip()] for i in keep], np.int64)
    if not grid.nominal:
        if not meta.get("crs"):
            raise SparseLabelsError(f"{path}: no CRS, and the mosaic is georeferenced ({grid.crs}); save the layer "
                                    "with its CRS (in QGIS: Export → Save Features As…, CRS of the mosaic)")  # fmt: skip
        geoms = _reproject(geoms, meta["crs"], grid.crs)
    unit = abs(grid.transform.a) / grid.pixel_size  # CRS units per ground metre at the mosaic
    dims = shapely.get_dimensions(geoms) if len(geoms) else np.empty(0, int)
    radius = np.where(dims == 1, line_width_m / 2, point_radius_m) * unit
    geoms = np.where(dims == 2, geoms, shapely.buffer(geoms, radius)) if len(geoms) else geoms
    return _burn(path, grid, geoms, classes)


def _reproject(geoms: np.ndarray, source, target) -> np.ndarray:
    import pyproj
    import shapely

    src = pyproj.CRS.from_user_input(source)
    dst = pyproj.CRS.from_user_input(target.to_wkt())
    if src == dst:
        return geoms
    to = pyproj.Transformer.from_crs(src, dst, always_xy=True)
    return shapely.transform(geoms, lambda xy: np.column_stack(to.transform(xy[:, 0], xy[:, 1])))


def _burn(path: Path, grid: Grid, geoms: np.ndarray, classes: np.ndarray) -> SparseLabels:
    """Rasterise the features (largest first) into the window of the grid that holds them."""
    import shapely

    empty = SparseLabels(np.full((0, 0), NODATA_LABEL, np.uint8), np.full((0, 0), -1, np.int32), 0, 0, classes)
    if not len(geoms):
        return empty
    x0, y0, x1, y1 = shapely.total_bounds(geoms)
    cols, rows = ~grid.transform * (np.array([x0, x1]), np.array([y0, y1]))
    r0, c0 = max(math.floor(rows.min()) - 1, 0), max(math.floor(cols.min()) - 1, 0)
    r1, c1 = min(math.ceil(rows.max()) + 1, grid.height), min(math.ceil(cols.max()) + 1, grid.width)
    if r1 <= r0 or c1 <= c0:
        return empty
    order = np.argsort(-shapely.area(geoms), kind="stable")
    transform = rasterio.windows.transform(Window(c0, r0, c1 - c0, r1 - r0), grid.transform)
    features = rasterio.features.rasterize(
        [(geoms[i], int(i)) for i in order], out_shape=(r1 - r0, c1 - c0), transform=transform, fill=-1, dtype="int32"
    )
    labels = np.where(features >= 0, classes[np.maximum(features, 0)], NODATA_LABEL).astype(np.uint8)
    return SparseLabels(labels, features, r0, c0, classes)


def _from_raster(path: Path, grid: Grid, num_classes: int, colors) -> SparseLabels:
    from scipy import ndimage

    with rasterio.open(path) as ds:
        same = (ds.height, ds.width) == grid.shape and (grid.nominal or (ds.transform == grid.transform and ds.crs == grid.crs))
        if not same:
            t, g = ds.transform, grid.transform
            raise SparseLabelsError(f"{path}: sparse-label raster ({ds.height}×{ds.width} px, corner ({t.c:.12g}, {t.f:.12g}), "
                                    f"{ds.crs}) is not on the mosaic's grid ({grid.height}×{grid.width} px, corner "
                                    f"({g.c:.12g}, {g.f:.12g}), {grid.crs})")  # fmt: skip
        if ds.count >= 3:
            if not colors:
                raise SparseLabelsError(f"{path}: an RGB sparse-label raster needs input.label_colors (colour → class)")
            rgb = ds.read([1, 2, 3])
            labels = np.full(grid.shape, NODATA_LABEL, np.uint8)
            for colour, cls in colors.items():
                labels[(rgb == np.array(colour, rgb.dtype)[:, None, None]).all(0)] = cls
        else:
            a = ds.read(1)
            bad = (a != NODATA_LABEL) & ((a < 0) | (a >= num_classes) | (a != np.round(a)))
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise SparseLabelsError(f"{path}: label value {a[r, c]:g} at pixel (row {r}, col {c}) is not a class "
                                        f"(0..{num_classes - 1}, 255 = unlabelled)")  # fmt: skip
            labels = a.astype(np.uint8)
    rows, cols = np.nonzero(labels != NODATA_LABEL)
    if not rows.size:
        return SparseLabels(labels[:0, :0], np.full((0, 0), -1, np.int32), 0, 0, np.empty(0, np.int64))
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    labels = labels[r0:r1, c0:c1]
    features = np.full(labels.shape, -1, np.int32)
    feature_class = []
    for cls in range(num_classes):
        regions, n = ndimage.label(labels == cls, structure=np.ones((3, 3)))
        features[regions > 0] = regions[regions > 0] - 1 + len(feature_class)
        feature_class += [cls] * n
    return SparseLabels(labels, features, int(r0), int(c0), np.array(feature_class, np.int64))
