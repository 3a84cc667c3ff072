"""riskflow.reporting.stac on small rasters: the Item validates offline (tests/helpers.offline_validator), with the
raster extension's statistics over the valid cells only, and no geometry on a nominal grid."""

import numpy as np
import pytest
import rasterio
from helpers import offline_validator
from rasterio.crs import CRS
from rasterio.transform import from_origin

from riskflow.reporting import AssetSpec, run_item, stac_documents


def write(path, a, crs, nodata):
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(path, "w", driver="GTiff", width=a.shape[1], height=a.shape[0], count=1, dtype=a.dtype, crs=crs,
                       transform=from_origin(500_000, 2_700_000, 2, 2), nodata=nodata, tiled=True, blockxsize=16, blockysize=16) as ds:  # fmt: skip
        ds.write(a, 1)


@pytest.mark.parametrize("nominal", [False, True])
def test_item_validates_with_statistics_over_valid_cells(tmp_path, nominal):
    from datetime import datetime, timezone

    crs = CRS.from_wkt('LOCAL_CS["site grid",UNIT["metre",1]]') if nominal else CRS.from_epsg(32640)
    cost = np.arange(48 * 40, dtype=np.float32).reshape(48, 40)
    cost[:12] = np.nan  # a quarter impassable
    write(tmp_path / "cost/c.tif", cost, crs, np.nan)
    write(tmp_path / "label.tif", np.zeros((48, 40), np.uint8), crs, 255)
    specs = [AssetSpec("cost", "cost/c.tif", "cost", ("data", "cost")),
             AssetSpec("label", "label.tif", "labels", ("data", "labels"), ((0, "road", "#804080", "cost 1"),))]  # fmt: skip
    bounds = None if nominal else (500_000, 2_700_000 - 96, 500_080, 2_700_000)
    item = run_item("r", tmp_path, datetime(2026, 1, 2, tzinfo=timezone.utc), crs, bounds, specs, {"riskflow:lambdas": [0]})
    docs = stac_documents(item, "r-catalog", "test")
    item.validate(validator=offline_validator())
    d = docs["item.json"]
    band = d["assets"]["cost"]["raster:bands"][0]
    valid = cost[np.isfinite(cost)]
    assert band["nodata"] == "nan" and band["statistics"]["valid_percent"] == pytest.approx(75.0)
    assert band["statistics"]["mean"] == pytest.approx(valid.mean()) and band["statistics"]["minimum"] == valid.min()
    assert d["assets"]["cost"]["href"] == "../cost/c.tif" and d["links"][0]["href"] == "./catalog.json"
    if nominal:
        assert d["geometry"] is None and "bbox" not in d and d["properties"]["proj:code"] is None
        assert d["assets"]["cost"]["proj:code"] is None and "site grid" in d["assets"]["cost"]["proj:wkt2"]
    else:
        lon0, lat0, lon1, lat1 = d["bbox"]
        assert 57 <= lon0 < lon1 < 57.01 and 24.3 < lat0 < lat1 < 24.5 and d["properties"]["proj:code"] == "EPSG:32640"
