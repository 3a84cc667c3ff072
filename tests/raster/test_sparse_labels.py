"""Sparse labels burnt onto the mosaic's grid: vector layers in another CRS, strokes, points, rasters."""

from __future__ import annotations

import numpy as np
import pyogrio
import pyproj
import pytest
import rasterio
import rasterio.features
import shapely
import shapely.ops
from rasterio.transform import from_origin

from riskflow.raster import Grid, SparseLabelsError, read_sparse_labels

# the reference reprojects point by point with shapely.ops.transform, independently of shapely.transform, which we use
pytestmark = pytest.mark.filterwarnings("ignore:The 'shapely.ops.transform:DeprecationWarning")
NAMES = ["land", "water", "road"]
GRID = Grid(200, 160, from_origin(500000.0, 4650000.0, 0.5, 0.5), rasterio.crs.CRS.from_epsg(32633))


def write_layer(path, geoms, classes, crs="EPSG:4326", attribute="class"):
    pyogrio.raw.write(path, shapely.to_wkb(np.asarray(geoms, object)), [np.asarray(classes, object)], [attribute],
                      geometry_type="Unknown", crs=crs, driver="GPKG" if str(path).endswith(".gpkg") else "GeoJSON")  # fmt: skip
    return path


def to_wgs84(geoms):
    """Geometries given in the grid's CRS (UTM 33N), written out in lon/lat."""
    t = pyproj.Transformer.from_crs(32633, 4326, always_xy=True)
    return [shapely.ops.transform(t.transform, g) for g in geoms]


def full_grid(labels, value):
    out = np.full(GRID.shape, value, labels.labels.dtype)
    out[labels.row : labels.row + labels.labels.shape[0], labels.col : labels.col + labels.labels.shape[1]] = labels.labels
    return out


def test_vector_in_another_crs_lands_on_the_reprojected_geometry(tmp_path):
    x0, y0 = 500000.0, 4650000.0
    utm = [shapely.box(x0 + 5, y0 - 30, x0 + 25, y0 - 10), shapely.box(x0 + 40, y0 - 70, x0 + 70, y0 - 45).buffer(3)]
    path = write_layer(tmp_path / "labels.gpkg", to_wgs84(utm), ["land", "water"])
    got = read_sparse_labels(path, GRID, NAMES)
    # the reference: the file's lon/lat polygons reprojected by pyproj and burnt by rasterio.features over the whole grid
    back = pyproj.Transformer.from_crs(4326, 32633, always_xy=True)
    lonlat = shapely.from_wkb(pyogrio.raw.read(path)[2])
    want = rasterio.features.rasterize(
        [(shapely.ops.transform(back.transform, g), v) for g, v in zip(lonlat, (0, 1))],
        out_shape=GRID.shape, transform=GRID.transform, fill=255, dtype="uint8",
    )  # fmt: skip
    assert (want != 255).sum() > 2000
    np.testing.assert_array_equal(full_grid(got, 255), want)
    assert got.pixels_per_class(3)[:2] == [int((want == 0).sum()), int((want == 1).sum())]
    assert sorted(np.unique(got.features[got.features >= 0])) == [0, 1]


def test_lines_are_strokes_and_points_disks_of_the_given_size(tmp_path):
    x0, y0 = 500000.0, 4650000.0
    line = shapely.LineString([(x0 + 5, y0 - 20), (x0 + 60, y0 - 20)])
    point = shapely.Point(x0 + 30, y0 - 60)
    path = write_layer(tmp_path / "labels.geojson", [line, point], ["road", "water"], crs="EPSG:32633")
    got = read_sparse_labels(path, GRID, NAMES, line_width_m=3.0, point_radius_m=4.0)
    counts = got.pixels_per_class(3)
    assert counts[2] == pytest.approx(55 * 3 / 0.25, rel=0.15)  # a 55 m × 3 m stroke of 0.5 m pixels
    assert counts[1] == pytest.approx(np.pi * 16 / 0.25, rel=0.15)  # a disk of 4 m radius


def test_a_raster_on_the_grid_gives_its_regions_as_features(tmp_path):
    a = np.full(GRID.shape, 255, np.uint8)
    a[10:20, 10:30] = 0
    a[50:60, 10:30] = 0
    a[30:40, 40:90] = 2
    path = tmp_path / "labels.tif"
    with rasterio.open(path, "w", driver="GTiff", width=GRID.width, height=GRID.height, count=1, dtype="uint8",
                       crs=GRID.crs, transform=GRID.transform) as ds:  # fmt: skip
        ds.write(a[None])
    got = read_sparse_labels(path, GRID, NAMES)
    assert (got.row, got.col) == (10, 10)
    np.testing.assert_array_equal(full_grid(got, 255), a)
    assert list(got.feature_class) == [0, 0, 2]


def test_unusable_labels_are_refused_naming_the_file(tmp_path):
    x0, y0 = 500000.0, 4650000.0
    box = shapely.box(x0 + 5, y0 - 30, x0 + 25, y0 - 10)
    path = write_layer(tmp_path / "a.gpkg", [box, box.buffer(-2)], ["land", "tree"], crs="EPSG:32633")
    with pytest.raises(SparseLabelsError, match=r"a\.gpkg: feature 1: class 'tree' .* \(land, water, road\)"):
        read_sparse_labels(path, GRID, NAMES)
    path = write_layer(tmp_path / "b.gpkg", [box, box.buffer(-2)], ["land", "land"], crs="EPSG:32633")
    with pytest.raises(SparseLabelsError, match="b.gpkg: every labelled pixel is class 'land'"):
        read_sparse_labels(path, GRID, NAMES)
