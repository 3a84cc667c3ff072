"""The adapt stage in a run: fine-tunes on input.sparse_labels, infer uses model/adapted.pt, the record holds its
curves, a rerun skips it and changed labels rerun it and everything after."""

from __future__ import annotations

import json

import numpy as np
import pyogrio
import pytest
import shapely
from helpers import TEST_CLASSES, make_model, make_scene, read_all, write_job
from mcap.reader import make_reader

from riskflow.perception import load_checkpoint
from workflow.cli import main

ADAPT = {"steps": 6, "batch_size": 2, "window": 64, "lr": 0.05, "holdout": 0.5, "validate_every": 3, "min_pixels": 50}
POINTS = {"frame": "pixel", "vehicles": {"v1": [5, 5], "v2": [5, 120], "v3": [120, 5]}, "demands": {"d1": [120, 120], "d2": [64, 64]}}
X0, Y0 = 500000.0, 4650000.0  # the scene's corner (UTM 33N, 0.5 m pixels)


def write_labels(path, classes):
    """Four 10 m squares, two of each of `classes`, in lon/lat (the scene is UTM 33N)."""
    import pyproj

    boxes = [shapely.box(X0 + x, Y0 - y - 10, X0 + x + 10, Y0 - y) for x, y in ((5, 5), (35, 5), (5, 35), (35, 35))]
    t = pyproj.Transformer.from_crs(32633, 4326, always_xy=True)
    geoms = [shapely.transform(b, lambda xy: np.column_stack(t.transform(xy[:, 0], xy[:, 1]))) for b in boxes]
    names = [classes[0], classes[1], classes[0], classes[1]]
    pyogrio.raw.write(path, shapely.to_wkb(np.asarray(geoms, object)), [np.asarray(names, object)], ["label"],
                      geometry_type="Polygon", crs="EPSG:4326", driver="GPKG")  # fmt: skip
    return path


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    root = tmp_path_factory.mktemp("adapt")
    make_scene(root / "scene", size=128)
    make_model(root / "model.pt")
    names = [c["name"] for c in TEST_CLASSES]
    write_labels(root / "labels.gpkg", [names[9], names[3]])
    inp = {"mosaic": "scene/image.tif", "labels": "scene/labels.tif", "sparse_labels": "labels.gpkg", "sparse_labels_attribute": "label"}
    job = write_job(root, input=inp, adapt=ADAPT, points=POINTS, scheduler="synchronous")
    plain = write_job(root, "plain.yaml", output="plain", points=POINTS, scheduler="synchronous")
    assert main(["infer", str(job), "--quiet"]) == 0
    assert main(["infer", str(plain), "--quiet"]) == 0
    return root, job, names


def test_infer_runs_the_adapted_checkpoint(case):
    root, _, names = case
    manifest = json.loads((root / "out/manifest.json").read_text())
    assert list(manifest["stages"])[:2] == ["adapt", "infer"]
    _, meta = load_checkpoint(root / "out/model/adapted.pt", classes=names)
    record = json.loads((root / "out/model/adapt.json").read_text())
    assert meta["adaptation"]["pixels_per_class"] == record["pixels_per_class"]
    assert sum(record["pixels_per_class"]) == 4 * 20 * 20 and len(record["held_out_features"]) == 2
    assert record["held_out_before"]["step"] == 0 and len(record["curve"]) == ADAPT["steps"]
    assert "mc_dropout" in meta["temperature"]
    assert not np.array_equal(read_all(root / "out/label.tif"), read_all(root / "plain/label.tif"))
    with open(root / "out/infer.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
    assert counts["/adapt/loss"] == ADAPT["steps"] and counts["/adapt/validation"] == 3  # steps 0, 3 and 6


def test_rerun_skips_and_changed_labels_rerun_it_and_everything_after(case):
    root, job, names = case
    assert main(["infer", str(job), "--quiet"]) == 0
    assert json.loads((root / "out/manifest.json").read_text())["last_run"] == {"adapt": "skipped", "infer": "skipped"}
    write_labels(root / "labels.gpkg", [names[9], names[4]])
    assert main(["infer", str(job), "--quiet"]) == 0
    manifest = json.loads((root / "out/manifest.json").read_text())
    assert manifest["last_run"] == {"adapt": "ran", "infer": "ran"}
    assert manifest["stages"]["adapt"]["labelled_pixels"] == 4 * 20 * 20
