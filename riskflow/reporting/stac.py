"""A run as a STAC Item (SpatioTemporal Asset Catalog) in a one-item catalog, written with pystac.

What a catalogue, QGIS's STAC browser or a pipeline reads of a run: its footprint and bbox in WGS84 (none on a
nominal grid, whose local CRS the properties say), its datetime, riskflow's settings as properties, and one
asset per output with its roles. Each raster asset carries the projection extension (EPSG code, shape,
transform) and the raster extension (data type, nodata, statistics of the valid cells, read through the
overviews at ≤ STATS_PX a side); label.tif also the classification extension (each class's value, name,
colour and cost).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pystac
import rasterio
from pystac.extensions.classification import Classification, ClassificationExtension
from pystac.extensions.projection import ProjectionExtension
from pystac.extensions.raster import DataType, RasterBand, RasterExtension, Statistics
from rasterio.warp import transform_geom
from shapely.geometry import box, mapping, shape

STATS_PX = 2048  # the raster statistics' read: at most this many pixels a side
MEDIA_TYPES = {".tif": pystac.MediaType.COG, ".gpkg": pystac.MediaType.GEOPACKAGE, ".geojson": pystac.MediaType.GEOJSON,
               ".html": pystac.MediaType.HTML, ".json": pystac.MediaType.JSON, ".md": "text/markdown",
               ".mcap": "application/x-mcap", ".png": pystac.MediaType.PNG}  # fmt: skip


@dataclass(frozen=True)
class AssetSpec:
    """One output of the run folder: its key in the item, path relative to the run folder, title and roles;
    `classes` [(value, name, '#rrggbb', description)] for a classified raster."""

    key: str
    path: str
    title: str
    roles: tuple[str, ...]
    classes: tuple[tuple[int, str, str, str], ...] = ()


def band_statistics(ds: rasterio.DatasetReader, max_px: int = STATS_PX) -> Statistics:
    """Band 1's statistics over its valid cells (nodata and NaN skipped), from a read at most max_px a side (the
    COG's overviews, as rio-stac does: a large mosaic's statistics cost one overview read, not the mosaic)."""
    f = max(1, -(-max(ds.height, ds.width) // max_px))
    a = ds.read(1, out_shape=(max(1, ds.height // f), max(1, ds.width // f)), masked=True).astype(np.float64)
    v = a.compressed()
    v = v[np.isfinite(v)]
    if not v.size:
        return Statistics.create(valid_percent=0.0)
    return Statistics.create(minimum=float(v.min()), maximum=float(v.max()), mean=float(v.mean()), stddev=float(v.std()),
                             valid_percent=100.0 * v.size / a.size)  # fmt: skip


def _nodata(v: float | None) -> float | str | None:
    if v is None or math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def add_raster_asset(item: pystac.Item, run_dir: Path, spec: AssetSpec, href: str) -> None:
    """A GeoTIFF output as an asset of `item`, with the projection, raster and (for `classes`) classification extensions."""
    asset = pystac.Asset(href, title=spec.title, media_type=MEDIA_TYPES[".tif"], roles=list(spec.roles))
    item.add_asset(spec.key, asset)
    with rasterio.open(run_dir / spec.path) as ds:
        proj = ProjectionExtension.ext(asset, add_if_missing=True)
        epsg = ds.crs.to_epsg() if ds.crs else None
        proj.apply(epsg=epsg, wkt2=None if epsg or not ds.crs else ds.crs.to_wkt(), shape=[ds.height, ds.width],
                   transform=list(ds.transform)[:6])  # fmt: skip
        band = RasterBand.create(data_type=DataType(ds.dtypes[0]), nodata=_nodata(ds.nodata), statistics=band_statistics(ds),
                                 spatial_resolution=abs(ds.transform.a))  # fmt: skip
        RasterExtension.ext(asset, add_if_missing=True).bands = [band]
    if spec.classes:
        ClassificationExtension.ext(asset, add_if_missing=True).classes = [
            Classification.create(value=v, name=name, description=text, color_hint=colour.lstrip("#").upper())
            for v, name, colour, text in spec.classes
        ]


def footprint(crs: Any, bounds: tuple[float, float, float, float]) -> dict:
    """The grid's bounds (left, bottom, right, top) in its CRS as a WGS84 GeoJSON polygon (edges densified)."""
    poly = box(*bounds).segmentize(max(bounds[2] - bounds[0], bounds[3] - bounds[1]) / 4)
    return transform_geom(crs, "EPSG:4326", mapping(poly), precision=7)


def run_item(item_id: str, run_dir: Path, when: datetime, crs: Any, bounds: tuple[float, float, float, float] | None,
             assets: Sequence[AssetSpec], properties: Mapping[str, Any]) -> pystac.Item:  # fmt: skip
    """The run's Item, at run_dir/stac/item.json; `bounds` None for a nominal grid (no geometry)."""
    geometry = footprint(crs, bounds) if bounds is not None else None
    item = pystac.Item(item_id, geometry, list(shape(geometry).bounds) if geometry else None, when, dict(properties))
    epsg = crs.to_epsg() if crs is not None and bounds is not None else None
    ProjectionExtension.ext(item, add_if_missing=True).epsg = epsg
    item.set_self_href(str(run_dir / "stac" / "item.json"))
    for spec in assets:
        href = str(run_dir / spec.path)
        if spec.path.endswith(".tif"):
            add_raster_asset(item, run_dir, spec, href)
        else:
            item.add_asset(spec.key, pystac.Asset(href, title=spec.title, media_type=MEDIA_TYPES[Path(spec.path).suffix], roles=list(spec.roles)))
    return item


def stac_documents(item: pystac.Item, catalog_id: str, description: str) -> dict[str, dict]:
    """{"item.json": the item, "catalog.json": a one-item catalog beside it}, self-contained: links and asset
    hrefs relative, so the folder can move or be served as it is."""
    catalog = pystac.Catalog(catalog_id, description, catalog_type=pystac.CatalogType.SELF_CONTAINED)
    self_href = item.get_self_href()
    catalog.set_self_href(str(Path(self_href).with_name("catalog.json")))
    catalog.add_item(item)
    item.set_self_href(self_href)  # add_item moved it under the catalog's folder layout
    item.make_asset_hrefs_relative()
    return {"item.json": item.to_dict(include_self_link=False, transform_hrefs=True),
            "catalog.json": catalog.to_dict(include_self_link=False, transform_hrefs=True)}  # fmt: skip
