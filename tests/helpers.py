"""Small real inputs for workflow tests: a synthetic scene, an untrained model, a job file."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
import rasterio
import torch
import yaml
from pystac.validation import JsonSchemaSTACValidator

from riskflow.perception import BayesianSegNet, save_checkpoint
from riskflow.synth import SYNTH_CLASSES, write_scene

# Finite costs for every class, so that an untrained model still leaves every pair reachable.
TEST_CLASSES = [
    {"name": c.name, "color": "#%02x%02x%02x" % c.color, "cost": 1.0 + (i % 3)} for i, c in enumerate(SYNTH_CLASSES)
]


REPO = Path(__file__).resolve().parents[1]  # the repository: configs/, data/, docs/

def make_scene(folder: Path, size: int = 256, seed: int = 2, shift: bool = True) -> Path:
    write_scene(folder, size, size, seed, shift=shift)
    return folder


def make_model(path: Path, *, depth: int = 2, width: int = 8, dropout: float = 0.5, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    model = BayesianSegNet(len(SYNTH_CLASSES), width=width, depth=depth, dropout=dropout)
    for m in model.modules():  # non-trivial batch-norm statistics, as after training
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
    save_checkpoint(path, model, {"classes": [{"name": c.name, "color": list(c.color)} for c in SYNTH_CLASSES]})
    return path


BASE_JOB = {
    "name": "t",
    "seed": 0,
    "input": {"mosaic": "scene/image.tif", "labels": "scene/labels.tif"},
    "model": {"checkpoint": "model.pt", "precision": "fp32"},
    "inference": {"tile": 64, "halo": 16, "samples": 4, "chunk": 2},
    "classes": TEST_CLASSES,
    "points": {"frame": "pixel", "vehicles": {"v1": [10, 10], "v2": [10, 240], "v3": [240, 10]}, "demands": {"d1": [240, 240], "d2": [128, 128]}},
    "planning": {"lambdas": [0, 50], "vehicle_radius_m": 0.0},
    "assignment": {"alphas": [0.1, 1.0]},
    "scheduler": "threads",
    "output": "out",
    "record": {"mcap": True, "preview_max_px": 128, "tile_previews": 4},
}


def write_job(folder: Path, name: str = "job.yaml", **override) -> Path:
    job = copy.deepcopy(BASE_JOB)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(job.get(key), dict):
            job[key].update(value)
        else:
            job[key] = value
    path = folder / name
    path.write_text(yaml.safe_dump(job, sort_keys=False))
    return path


def read_all(path: Path) -> np.ndarray:
    with rasterio.open(path) as ds:
        return ds.read()


def assert_same_raster(a: Path, b: Path) -> None:
    """Labels and samples bit for bit; float rasters to 1e-6 relative.

    Float statistics have differed in the last bits between runs in different processes (seen
    once in several runs of the kill/resume test, root cause not found), so they are compared
    to within float32 rounding rather than bitwise.
    """
    x, y = read_all(a), read_all(b)
    if x.dtype.kind == "f":
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-12, equal_nan=True, err_msg=str(a.name))
    else:
        assert np.array_equal(x, y), a.name


SCREENSHOTS = REPO / "outputs" / "test-screenshots"  # kept for people to look at


def open_in_chromium(page: Path, screenshot: Path) -> dict:
    """Open an HTML page in headless Chromium (skip the test where there is none): assert it printed no console
    message and caught no error, save a screenshot (its path printed), and return the page's `window.riskflow`."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("no chromium on PATH (.ci/run installs Debian's chromium with apt-get where it can)")
    flags = [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1200,900",
             "--virtual-time-budget=5000", "--enable-logging=stderr", "--v=0"]  # fmt: skip
    run = subprocess.run([*flags, "--dump-dom", page.resolve().as_uri()], capture_output=True, text=True, timeout=120)
    console = [ln for ln in run.stderr.splitlines() if ":CONSOLE" in ln]
    assert not console, console
    status = json.loads(run.stdout.split('<pre id="riskflow-status">', 1)[1].split("</pre>", 1)[0])
    assert status["errors"] == [], status
    screenshot.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([*flags, f"--screenshot={screenshot}", page.resolve().as_uri()], capture_output=True, timeout=120, check=True)
    assert screenshot.stat().st_size > 10_000
    print(f"\n{page.name} screenshot: {screenshot}")
    return status


def offline_validator() -> JsonSchemaSTACValidator:
    """pystac's JSON-schema validator with every extension schema that pystac's packages ship, keyed by its $id,
    and an empty allow-list: a schema that is not on disk fails validation instead of being fetched."""
    v = JsonSchemaSTACValidator(allow_list=[])
    for path in (files("pystac.extensions") / "json-schema").rglob("*.json"):
        schema = json.loads(path.read_text())
        v.schema_cache[schema["$id"].rstrip("#")] = schema
    return v
