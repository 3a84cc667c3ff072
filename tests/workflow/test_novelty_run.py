"""Novelty through the CLI and the pipeline: `riskflow train --fit-novelty-only` adds the statistics to a checkpoint,
and a run from it writes novelty.tif and says where people look (summary, figure, routes, MCAP)."""

from __future__ import annotations

import json
import re

import numpy as np
import pystac
import rasterio
from helpers import write_job
from mcap.reader import make_reader

from riskflow.perception import load_checkpoint
from workflow.cli import main


def test_fit_novelty_only_then_a_run_reports_the_domain(inputs):
    root = inputs(name="novelty")
    pair = {"image": str(root / "scene/image.tif"), "labels": str(root / "scene/labels.tif")}
    job = write_job(root, train={"data": [dict(pair)], "validation": [dict(pair)]}, report={"novelty_warning_share": 0.0})
    before = load_checkpoint(root / "model.pt")[0].state_dict()
    assert main(["train", str(job), "--fit-novelty-only", "--out", str(root)]) == 0
    model, meta = load_checkpoint(root / "model.pt")
    assert meta["novelty"]["threshold"] > 0 and meta["novelty"]["fitted_on"]
    assert all(np.array_equal(v, model.state_dict()[k]) for k, v in before.items())  # weights unchanged

    assert main(["run", str(job), "--quiet"]) == 0
    out = root / "out"
    with rasterio.open(out / "novelty.tif") as ds:
        novelty = ds.read(1)
    assert np.isfinite(novelty).all() and novelty.shape == (256, 256)
    share = float((novelty > 1).mean())
    assert 0 < share < 0.1  # the model's own training scene: about the fitted 1% above 1
    domain = json.loads((out / "summary.json").read_text())["domain"]
    assert domain["novel_share"] == round(share, 4) and domain["threshold"] == 1.0 and "Mahalanobis" in domain["method"]
    lines = (out / "summary.md").read_text().splitlines()
    assert lines[2].startswith("> **WARNING: this imagery is unlike the model's training data.**")  # share > 0 % warns
    assert "figures/novelty.png" in lines[2] and (out / "figures/novelty.png").exists()
    routes = [f for f in json.loads((out / "paths.geojson").read_text())["features"] if f["geometry"]["type"] == "LineString"]
    assert routes and all(isinstance(f["properties"]["novel_m"], float) for f in routes)
    with open(out / "run.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/maps/novelty" in topics
    page = (out / "map.html").read_text()
    spec = json.loads(re.search(r'id="riskflow-data">(.*?)</script>', page, re.S).group(1).replace("<\\/", "</"))
    images = {im["name"]: im for im in spec["images"]}
    (novel,) = [im for name, im in images.items() if name.startswith("novelty")]
    assert novel["bounds"] == images["predicted labels"]["bounds"] != spec["bounds"]  # warped like the other layers
    item = pystac.Item.from_file(out / "stac/item.json")
    assert "novelty" in item.assets

    # cost.novelty_weight: the cost stage reruns and every map gains weight · (novelty − 1)⁺, walls kept
    before = {p.name: rasterio.open(p).read(1) for p in (out / "cost").glob("cost_lambda_*.tif")}
    job = write_job(root, train={"data": [dict(pair)], "validation": [dict(pair)]}, report={"novelty_warning_share": 0.0},
                    cost={"novelty_weight": 3.0})  # fmt: skip
    assert main(["run", str(job), "--quiet"]) == 0
    excess = np.clip(novelty - 1, 0, None)
    assert (excess > 0).any()
    for name, old in before.items():
        with rasterio.open(out / "cost" / name) as ds:
            new = ds.read(1)
        assert np.array_equal(np.isnan(new), np.isnan(old)), name
        assert np.allclose(new[~np.isnan(new)], (old + 3.0 * excess)[~np.isnan(old)], rtol=1e-5), name


def test_novelty_of_a_tile_at_the_mosaic_edge_ignores_the_fill_beyond_it(tmp_path):
    """The infer stage's tiles read boundless: beyond the mosaic is fill, not imagery; novelty is NaN there and,
    inside, what it is on the mosaic's part of the tile alone."""
    from helpers import make_model, make_scene, novelty_meta

    from riskflow.perception import GeoTiffPair, NoveltyStatistics, inference_model, novelty_map
    from workflow.infer import novelty_within

    scene = make_scene(tmp_path / "scene", size=64, seed=3)
    model = inference_model(load_checkpoint(make_model(tmp_path / "model.pt"))[0], "cpu", "fp32")
    stats = NoveltyStatistics.from_meta({**novelty_meta(12, 8), "smoothing": 2.0})
    image = np.zeros((3, 96, 96), np.uint8)  # the mosaic's 64 × 64 at the tile's top left, fill beyond
    image[:, :64, :64] = GeoTiffPair(scene / "image.tif", scene / "labels.tif").read(0, 0, 64, 64)[0]
    valid = np.zeros((96, 96), bool)
    valid[:64, :64] = True
    got = novelty_within(model, image, valid, stats)
    assert np.isnan(got[~valid]).all()
    assert np.allclose(got[:64, :64], novelty_map(model, image[:, :64, :64], stats))
    assert not np.allclose(got[:64, :64], novelty_map(model, image, stats)[:64, :64])  # the fill would have leaked in
