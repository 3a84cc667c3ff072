"""The bad-input cases of tests/workflow/test_bad_inputs.py: the base job and `Case`, which writes one bad input
(real rasters, checkpoints and YAML) in its own folder."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import rasterio
import torch
import yaml
from helpers import TEST_CLASSES

from riskflow.perception import BayesianSegNet, save_checkpoint
from riskflow.synth import SYNTH_CLASSES

SIZE = 128
POINTS = {"frame": "pixel", "vehicles": {"v1": [5, 5], "v2": [5, 120], "v3": [120, 5]},
          "demands": {"d1": [120, 120], "d2": [64, 64]}}
JOB = {
    "name": "bad", "seed": 0,
    "model": {"precision": "fp32"},
    "inference": {"tile": 64, "halo": 16, "samples": 2, "chunk": 2},
    "classes": TEST_CLASSES,
    "points": POINTS,
    "planning": {"lambdas": [0]},
    "assignment": {"alphas": [0.5]},
    "scheduler": "synchronous",
    "output": "out",
    "record": {"mcap": False},
}



class Case:
    """One bad input being built in its own folder: files, then the job that names them."""

    def __init__(self, root: Path, base: Path, predicted: np.ndarray | None = None):
        self.root, self.base, self.predicted = root, base, predicted
        self.paths = {"mosaic": base / "scene/image.tif", "labels": base / "scene/labels.tif", "model": base / "model.pt"}
        with rasterio.open(self.paths["mosaic"]) as ds:
            self.rgb, self.profile = ds.read(), ds.profile

    def raster(self, name: str, data: np.ndarray, **profile) -> Path:
        """Write a GeoTIFF like the scene's mosaic, with `profile` changes (crs=None drops georeferencing)."""
        p = {**self.profile, "count": data.shape[0], "dtype": data.dtype.name, **profile}
        if p.get("crs") is None:
            p.pop("crs", None)
            p.pop("transform", None)
        path = self.root / name
        with rasterio.open(path, "w", **p) as ds:
            ds.write(data)
        return path

    def job(self, text: str | bytes | None = None, **override) -> Path:
        """Write job.yaml: the base job with `override` per section (a dict merges, None removes), or raw text."""
        path = self.root / "job.yaml"
        self.paths["job"] = path
        if text is not None:
            path.write_bytes(text.encode() if isinstance(text, str) else text)
            return path
        job = copy.deepcopy(JOB)
        job["input"] = {"mosaic": str(self.paths["mosaic"]), "labels": str(self.paths["labels"])}
        job["model"]["checkpoint"] = str(self.paths["model"])
        for key, value in override.items():
            if value is None:
                job.pop(key)
            elif isinstance(value, dict) and isinstance(job.get(key), dict):
                job[key] = {**job[key], **value}
            else:
                job[key] = value
        job["input"] = {k: v for k, v in job["input"].items() if v is not None}
        path.write_text(yaml.safe_dump(job, sort_keys=False))
        return path

    def mosaic(self, data: np.ndarray, **profile) -> Path:
        self.paths["mosaic"] = self.raster("mosaic.tif", data, **profile)
        return self.job()

    def labels(self, data: np.ndarray, **profile) -> Path:
        self.paths["labels"] = self.raster("labels.tif", data, **profile)
        return self.job()

    def model_file(self, payload=None, *, model: BayesianSegNet | None = None, classes=None) -> Path:
        """A checkpoint: a raw torch.save'd payload, or a riskflow checkpoint of `model` for `classes`."""
        path = self.paths["model"] = self.root / "model.pt"
        if payload is not None:
            torch.save(payload, path)
        else:
            names = classes or [c.name for c in SYNTH_CLASSES]
            save_checkpoint(path, model, {"classes": [{"name": n, "color": [0, 0, 0]} for n in names]})
        return self.job()

    def points(self, vehicles=None, demands=None, **more) -> Path:
        given = {"vehicles": vehicles, "demands": demands}
        return self.job(points={**POINTS, **{k: v for k, v in given.items() if v is not None}, **more})


def walled_truth(case: Case) -> tuple[int, tuple[int, int]]:
    """A ground-truth class no base point lies on, and a pixel of it over 8 px (4 m) from any other class."""
    from scipy.ndimage import binary_erosion

    with rasterio.open(case.paths["labels"]) as ds:
        t = ds.read(1)
    taken = {int(t[r, c]) for pts in (POINTS["vehicles"], POINTS["demands"]) for r, c in pts.values()}
    for cls in np.unique(t):
        inner = binary_erosion(t == cls, iterations=8)
        if cls not in taken and inner.any():
            r, c = np.argwhere(inner)[0]
            return int(cls), (int(r), int(c))
    raise AssertionError("the scene has no wide patch of a class free of base points")


def rare_class(predicted: np.ndarray) -> tuple[int, tuple[int, int]]:
    """The least frequent predicted class that no base point lies on, and one of its pixels next to another class."""
    taken = {int(predicted[r, c]) for pts in (POINTS["vehicles"], POINTS["demands"]) for r, c in pts.values()}
    counts = np.bincount(predicted.ravel(), minlength=256)[:255]
    cls = min((k for k in np.flatnonzero(counts) if k not in taken), key=lambda k: counts[k])
    edge = (predicted == cls) & (np.roll(predicted, 1, axis=1) != cls)
    r, c = np.argwhere(edge[1:-1, 1:-1])[0] + 1
    return int(cls), (int(r), int(c))


def impassable_classes(cls: int) -> list[dict]:
    return [{**c, "cost": "inf"} if i == cls else c for i, c in enumerate(TEST_CLASSES)]
