"""The factories of docs/bad-inputs.md's sparse-label rows (input.sparse_labels), registered as bad_input_factories'."""

from __future__ import annotations

import warnings

import numpy as np
import pyogrio
import shapely
from bad_input_case import Case
from rasterio.transform import Affine

FACTORIES = {}
X0, Y0 = 500000.0, 4650000.0  # the base scene's corner (UTM 33N, 0.5 m pixels, 128 × 128)


def bad(factory):
    FACTORIES[factory.__name__.replace("_", "-")] = factory
    return factory


def layer(c: Case, geoms, values, *, attribute="class", crs="EPSG:32633", min_pixels=None):
    """A GeoPackage of `geoms` with class names `values`, named by the job as input.sparse_labels."""
    path = c.paths["sparse"] = c.root / "labels.gpkg"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pyogrio warns when a layer has no CRS: one case wants exactly that
        pyogrio.raw.write(path, shapely.to_wkb(np.asarray(geoms, object)), [np.asarray(values, object)], [attribute],
                          geometry_type="Polygon", crs=crs, driver="GPKG")  # fmt: skip
    return sparse_job(c, min_pixels)


def sparse_job(c: Case, min_pixels=None):
    adapt = {} if min_pixels is None else {"adapt": {"min_pixels": min_pixels}}
    return c.job(input={"mosaic": str(c.paths["mosaic"]), "labels": str(c.paths["labels"]), "sparse_labels": str(c.paths["sparse"])}, **adapt)


def squares(*corners, side=10.0):
    return [shapely.box(X0 + x, Y0 - y - side, X0 + x + side, Y0 - y) for x, y in corners]


@bad
def sparse_labels_missing(c: Case):
    c.paths["sparse"] = c.root / "labels.gpkg"
    return sparse_job(c)


@bad
def sparse_labels_unknown_class(c: Case):
    return layer(c, squares((5, 5), (30, 30)), ["road", "tree_x"])


@bad
def sparse_labels_no_attribute(c: Case):
    return layer(c, squares((5, 5), (30, 30)), ["road", "tree"], attribute="kind")


@bad
def sparse_labels_no_crs(c: Case):
    return layer(c, squares((5, 5), (30, 30)), ["road", "tree"], crs=None)


@bad
def sparse_labels_outside(c: Case):
    return layer(c, squares((500, 5), (530, 30)), ["road", "tree"])


@bad
def sparse_labels_one_class(c: Case):
    return layer(c, squares((5, 5), (30, 30)), ["road", "road"])


@bad
def sparse_labels_too_few(c: Case):
    return layer(c, squares((5, 5), (30, 30), side=2.0), ["road", "tree"], min_pixels=100)


@bad
def sparse_labels_other_grid(c: Case):
    a = np.full((1, 128, 128), 255, np.uint8)
    a[0, 10:20, 10:20], a[0, 40:50, 40:50] = 0, 3
    t = c.profile["transform"]
    c.paths["sparse"] = c.raster("labels_sparse.tif", a, transform=Affine(t.a, 0, t.c + 1.5, 0, t.e, t.f))
    return sparse_job(c)


@bad
def sparse_labels_other_values(c: Case):
    a = np.full((1, 128, 128), 255, np.uint8)
    a[0, 10:20, 10:20], a[0, 40:50, 40:50] = 0, 77
    c.paths["sparse"] = c.raster("labels_sparse.tif", a)
    return sparse_job(c)
