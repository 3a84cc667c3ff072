"""A demo run folder as the tools people have read it: QGIS 3.22 (Debian's python3-qgis, offscreen, run by the
system python as a subprocess: tests/qgis_probe.py) and a STAC validator (pystac's JSON-schema validation, with
the core schemas pystac ships and the extensions' schemas its pystac-ext-* packages ship: no network)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pystac
import pytest
import rasterio
from helpers import TEST_CLASSES, offline_validator, write_job

from riskflow.reporting import POINT_COLOURS, hex_colour, lambda_colours
from workflow.cli import main

PROBE = Path(__file__).parents[1] / "qgis_probe.py"
SYSTEM_PYTHON = "/usr/bin/python3"  # python3-qgis is built for Debian's python, not the venv's


@pytest.fixture(scope="module")
def job_path(case):
    return case.parent / "job.yaml"


@pytest.fixture(scope="module")
def case(inputs):
    root = inputs(name="tools")
    classes = [{**c, "cost": float("inf")} if c["name"] == "person" else c for c in TEST_CLASSES]  # some impassable cells
    job = write_job(root, classes=classes, input={"acquired": "2026-02-03T10:30:00+04:00"})
    assert main(["run", str(job), "--quiet"]) == 0
    return root / "out"


def qgis(run: Path) -> dict:
    """What QGIS makes of a run folder (tests/qgis_probe.py); skips where QGIS is not installed."""
    if not Path(SYSTEM_PYTHON).exists() or subprocess.run([SYSTEM_PYTHON, "-c", "import qgis.core"], capture_output=True).returncode:
        pytest.skip("no PyQGIS for /usr/bin/python3 (Debian: apt-get install python3-qgis; .ci/run installs it where it can)")
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen", "XDG_RUNTIME_DIR": str(run.parent)}
    env.pop("PYTHONPATH", None)
    out = subprocess.run([SYSTEM_PYTHON, str(PROBE), str(run)], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_cost_maps_hold_the_impassable_cells_as_nan_nodata_for_gdal_and_rasterio(case):
    """Impassable = the person class here (radius 0: no inflation): exactly those cells are NaN, masked as nodata,
    and GDAL's statistics are the passable cells'."""
    person = [c["name"] for c in TEST_CLASSES].index("person")
    with rasterio.open(case / "label.tif") as ds:
        walls = ds.read(1) == person
    assert 0 < walls.sum() < walls.size
    for path in sorted((case / "cost").glob("*.tif")):
        with rasterio.open(path) as ds:
            a = ds.read(1, masked=True)
            (stats,) = ds.stats(approx=False)
        assert np.isnan(ds.nodata) and np.array_equal(a.mask, walls) and np.array_equal(np.isnan(a.data), walls), path.name
        assert stats.mean == pytest.approx(float(a.mean()), rel=1e-5) and stats.max == pytest.approx(float(a.max()))


def test_qgis_gives_cost_maps_finite_statistics_over_the_passable_cells(case, tmp_path):
    got = qgis(case)
    assert got["qgis"].startswith("3.")
    assert set(got["cost"]) == {p.name for p in (case / "cost").glob("*.tif")}
    for name, stats in got["cost"].items():
        with rasterio.open(case / "cost" / name) as ds:
            a = ds.read(1)
        passable = a[np.isfinite(a)]
        assert stats["valid"] and stats["count"] == passable.size < a.size, (name, stats)
        assert stats["mean"] == pytest.approx(float(passable.mean(dtype=np.float64)), rel=1e-5), (name, stats)
        assert stats["max"] == pytest.approx(float(passable.max()))
    # The control: the same cells stored as +inf with nodata +inf (the old cost maps) give QGIS an infinite mean.
    old = tmp_path / "old"
    (old / "cost").mkdir(parents=True)
    with rasterio.open(case / "cost" / name) as ds:
        profile, a = ds.profile, ds.read(1)
    a[np.isnan(a)] = np.inf
    with rasterio.open(old / "cost" / name, "w", **{**profile, "nodata": np.inf}) as dst:
        dst.write(a, 1)
    assert not np.isfinite(qgis(old)["cost"][name]["mean"])


def test_qgis_applies_the_geopackages_stored_styles(case):
    got = qgis(case)["layers"]
    routes, points = got["routes"], got["points"]
    assert routes["valid"] and routes["renderer"] == "RuleRenderer" and routes["rules"]
    features = json.loads((case / "paths.geojson").read_text())["features"]
    lines = [f["properties"] for f in features if f["geometry"]["type"] == "LineString"]
    by_lambda = {lam: hex_colour(c) for lam, c in lambda_colours([r["lambda"] for r in lines]).items()}
    assert len(routes["feature_rules"]) == routes["features"] == len(lines)
    for row, drawn in zip(lines, routes["feature_rules"]):  # the GeoPackage's feature order is the GeoJSON's
        (i,) = np.flatnonzero(drawn)  # each route is drawn by exactly one rule
        rule = routes["rules"][i]
        assert rule["colour"] == (row["colour"] if row["assigned"] else by_lambda[row["lambda"]]), (row, rule)
        assert (rule["width"] > 1) == row["assigned"] and rule["dashed"] == (row["p_blocked"] >= 0.5)
    assert points["renderer"] == "categorizedSymbol" and points["categories"] == POINT_COLOURS
    assert points["labels"] and points["label_field"] == "name"
    assert routes["sld"]["loaded"] and routes["sld"]["rules"] == len(routes["rules"]), routes["sld"]
    assert points["sld"]["loaded"], points["sld"]


def test_stac_item_and_catalog_validate_and_point_at_the_outputs(case):
    item = pystac.Item.from_file(case / "stac/item.json")
    uris = item.validate(validator=offline_validator())
    assert any("projection" in u for u in uris) and any("raster" in u for u in uris) and any("classification" in u for u in uris)
    catalog = pystac.Catalog.from_file(case / "stac/catalog.json")
    catalog.validate(validator=offline_validator())
    (linked,) = catalog.get_items()
    assert linked.id == item.id and Path(linked.get_self_href()) == (case / "stac/item.json").resolve()
    for key, asset in item.assets.items():
        assert Path(asset.get_absolute_href()).is_file(), (key, asset.href)
    assert item.datetime.isoformat() == "2026-02-03T06:30:00+00:00"  # the imagery's (input.acquired), in UTC as STAC wants
    assert item.properties["riskflow:datetime_of"] == "imagery" and item.properties["riskflow:run_finished"].startswith("20")
    assert {"label", "variance", "cost_lambda_0", "cost_lambda_50", "routes_gpkg", "routes_geojson", "record", "map", "summary"} <= set(item.assets)
    label = item.assets["label"].to_dict()
    assert [(c["value"], c["name"], c["color_hint"], c["description"]) for c in label["classification:classes"]] == [
        (i, c["name"], c["color"].lstrip("#").upper(), "cost inf" if c["name"] == "person" else f"cost {c['cost']:g}")
        for i, c in enumerate(TEST_CLASSES)]  # fmt: skip
    with rasterio.open(case / "label.tif") as ds:
        assert label["proj:code"] == f"EPSG:{ds.crs.to_epsg()}" and label["proj:shape"] == [ds.height, ds.width]
        assert label["proj:transform"] == list(ds.transform)[:6]
    cost = item.assets["cost_lambda_0"].to_dict()["raster:bands"][0]
    assert cost["nodata"] == "nan" and cost["data_type"] == "float32" and 0 < cost["statistics"]["valid_percent"] < 100
    lon0, lat0, lon1, lat1 = item.bbox
    assert -180 <= lon0 < lon1 <= 180 and -90 <= lat0 < lat1 <= 90 and item.geometry["type"] == "Polygon"
    assert item.properties["riskflow:lambdas"] == [0, 50] and item.properties["riskflow:alphas"] and item.properties["riskflow:model"]


def test_an_older_run_folder_with_inf_cost_maps_still_plans_the_same(case, job_path):
    """Cost maps as run folders before NaN stored them (+inf, nodata +inf): the cost stage's fingerprint is
    unchanged, so it is kept, and planning from them gives the same candidates."""
    cands = (case / "plan/candidates.json").read_text()
    saved = {p: p.read_bytes() for p in (case / "cost").glob("*.tif")}
    try:
        for path in saved:
            with rasterio.open(path) as ds:
                profile, a = ds.profile, ds.read(1)
            a[np.isnan(a)] = np.inf
            with rasterio.open(path, "w", **{**profile, "nodata": np.inf}) as dst:
                dst.write(a, 1)
        assert main(["run", str(job_path), "--from", "plan", "--quiet"]) == 0
        log = [json.loads(line) for line in (case / "run.log").read_text().splitlines()]
        last = log[max(i for i, e in enumerate(log) if e.get("event") == "skip" and e["stage"] == "infer") :]
        assert {e["stage"] for e in last if e.get("event") == "skip"} >= {"infer", "cost"}
        assert "plan" in {e["stage"] for e in last if e.get("event") == "start"}
        with rasterio.open(next(iter(saved))) as ds:
            assert ds.nodata == np.inf  # planned from the old maps, not rewritten
        got, want = json.loads((case / "plan/candidates.json").read_text()), json.loads(cands)
        assert got["candidates"] == want["candidates"] and got["unreachable"] == want["unreachable"]
    finally:
        for path, data in saved.items():
            path.write_bytes(data)
