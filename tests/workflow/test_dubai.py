"""Real imagery (Dubai aerial set): colour tables, whole-image splits without leakage, the demo job end to end."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
import yaml
from helpers import REPO, SCREENSHOTS, open_in_chromium

from riskflow.classes import parse_color
from riskflow.perception import decode_color_mask
from workflow.cli import main
from workflow.job import load_job

JOB = REPO / "configs/dubai.yaml"
TRAIN_JOB = REPO / "configs/dubai-train.yaml"
SHIPPED = REPO / "data/dubai"
# The colour table of the dataset's README (what the masks contain), and the two colours it leaves without a class.
DOCUMENTED = {"#8429F6": "land", "#E2A929": "water", "#3C1098": "building", "#FEDD3A": "vegetation", "#6EC1E4": "road"}
IGNORED = ["#9B9B9B", "#000000"]  # unlabeled, and the undocumented black


def color_table(job) -> dict[tuple[int, int, int], int]:
    names = [c.name for c in job.classes]
    colors = job.input.label_colors if job.input else job.train.mask_colors
    return {parse_color(c): names.index(n) for c, n in colors.items()}


def read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_jobs_share_the_documented_colour_and_class_tables():
    run, train = load_job(JOB), load_job(TRAIN_JOB)
    assert [c.model_dump() for c in run.classes] == [c.model_dump() for c in train.classes]
    documented = {parse_color(c): n for c, n in DOCUMENTED.items()}
    for table in (run.input.label_colors, train.train.mask_colors):
        assert {parse_color(c): n for c, n in table.items()} == documented


def test_every_documented_colour_decodes_and_the_rest_is_ignored():
    job = load_job(JOB)
    names = [c.name for c in job.classes]
    colours = list(DOCUMENTED) + IGNORED + ["#8429F7"]  # one bit off land: not land
    rgb = np.array([[parse_color(c) for c in colours]], np.uint8).repeat(2, axis=0)
    labels, unknown = decode_color_mask(rgb, color_table(job))
    expected = [names.index(n) for n in DOCUMENTED.values()] + [255] * 3
    np.testing.assert_array_equal(labels, [expected, expected])
    assert unknown == 6


@pytest.mark.parametrize("mask", sorted((SHIPPED / "masks").glob("*.png")), ids=lambda p: p.name)
def test_shipped_masks_lose_only_unlabeled_and_black(mask):
    rgb = read_rgb(mask)
    labels, unknown = decode_color_mask(rgb, color_table(load_job(JOB)))
    ignored = sum(int(np.all(rgb == parse_color(c), axis=-1).sum()) for c in IGNORED)
    assert unknown == ignored == int((labels == 255).sum())
    assert len(np.unique(labels[labels != 255])) >= 3


def test_shipped_imagery_keeps_its_licence_note():
    note = (SHIPPED / "README.md").read_text()
    for words in ("CC0", "Humans in the Loop", "MBRSC", "Semantic segmentation of aerial imagery"):
        assert words in note, words


def _files(folder: Path) -> set[Path]:
    return {p.resolve() for p in folder.iterdir() if p.is_file()}


def test_training_splits_whole_images_and_never_touch_tile_6():
    t = load_job(TRAIN_JOB).train
    train_dirs = [Path(s.images) for s in t.data] + [Path(s.masks) for s in t.data]
    val_dirs = [Path(s.images) for s in t.validation] + [Path(s.masks) for s in t.validation]
    assert {d.parent.name for d in train_dirs} == {"tile1", "tile2", "tile3", "tile4"}
    assert {d.parent.name for d in val_dirs} == {"tile5"}
    if not all(d.is_dir() for d in train_dirs + val_dirs):
        pytest.skip("the shared Dubai data is not beside this checkout")
    train_files = set().union(*map(_files, train_dirs))
    val_files = set().union(*map(_files, val_dirs))
    assert len(train_files) == 72 and len(val_files) == 18  # 36 and 9 image/mask pairs
    assert not train_files & val_files

    def digest(p: Path) -> str:
        return hashlib.sha256(p.read_bytes()).hexdigest()

    seen = {digest(p) for p in train_files | val_files}
    shipped = [p for p in SHIPPED.glob("*/*") if p.suffix in (".jpg", ".png") and p.parent.name != "figures"]
    assert shipped and not {digest(p) for p in shipped} & seen, "a shipped test image is in the training data"


def test_model_was_trained_on_the_configured_split():
    from riskflow.perception import load_checkpoint

    _, meta = load_checkpoint(load_job(JOB).model.checkpoint, classes=list(DOCUMENTED.values()))
    assert len(meta["training"]["train_images"]) == 36 and len(meta["training"]["val_images"]) == 9
    assert len(meta["train_class_pixels"]) == 5 and min(meta["train_class_pixels"]) > 0


def test_dubai_job_validates(capsys):
    assert main(["validate", str(JOB)]) == 0
    out = capsys.readouterr().out
    assert "859×838 px" in out and "3 vehicles, 2 demands" in out and "nominal grid" in out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """configs/dubai.yaml with T = 4 into a temporary folder (paths made absolute)."""
    root = tmp_path_factory.mktemp("dubai")
    job = yaml.safe_load(JOB.read_text())
    for section, key in (("input", "mosaic"), ("input", "labels"), ("model", "checkpoint")):
        job[section][key] = str((JOB.parent / job[section][key]).resolve())
    job["inference"] = {**job["inference"], "samples": 4}
    job["output"] = str(root / "out")
    path = root / "dubai.yaml"
    path.write_text(yaml.safe_dump(job, sort_keys=False))
    assert main(["run", str(path), "--quiet"]) == 0
    return root / "out"


def test_dubai_run_says_the_grid_is_nominal(run):
    assert "NOMINAL GRID — not a real location" in (run / "summary.md").read_text()
    assert json.loads((run / "summary.json").read_text())["grid"]["nominal"] is True
    for name in ("label.tif", "variance.tif", "truth/labels.tif"):
        with rasterio.open(run / name) as ds:
            assert "NOMINAL" in ds.tags()["riskflow_grid"], name
            assert "not a real location" in ds.crs.to_wkt(), name
    assert not (run / "paths.geojson").exists()
    paths = json.loads((run / "paths_nominal_grid.json").read_text())
    assert "NOT WGS84" in paths["riskflow"]["grid"]
    assert len(paths["features"]) >= 6  # every (vehicle, demand) pair has a route
    import pyogrio

    meta = pyogrio.read_info(run / "routes.gpkg", layer="routes")["layer_metadata"]
    assert "NOMINAL" in meta["riskflow_grid"] and "not a real location" in pyogrio.read_info(run / "routes.gpkg", layer="routes")["crs"]
    page = (run / "map.html").read_text()
    assert '"nominal": true' in page and "NOMINAL grid: local metres" in page
    status = open_in_chromium(run / "map.html", SCREENSHOTS / "map_nominal.png")  # Leaflet's CRS.Simple, in metres
    assert "assigned at α = 0.01" in status["layers"] and not any("OpenStreetMap" in n for n in status["layers"])


def test_dubai_run_scores_against_the_colour_mask(run):
    mask = read_rgb(SHIPPED / "masks/image_part_001.png")
    ignored = sum(int(np.all(mask == parse_color(c), axis=-1).sum()) for c in IGNORED)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["stages"]["truth"]["unknown_color_pixels"] == ignored
    seg = json.loads((run / "evaluation.json").read_text())["segmentation"]
    assert seg["pixel_accuracy"] > 0.7 and seg["miou"] > 0.35  # a trained model, not chance
    assert seg["train_pixels"]["road"] > 0 and (run / "figures/class_xent.png").exists()
    for a in json.loads((run / "assignment.json").read_text())["alphas"]:
        assert {s["demand"] for s in a["assignment"]} == {"d1", "d2"}, a["alpha"]
