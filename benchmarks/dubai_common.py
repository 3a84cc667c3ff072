"""Shared set-up of the Dubai benchmarks: the job's class table, the trained model and one tile's images (6: test)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskflow.checkpoint import load_checkpoint
from riskflow.classes import class_costs, parse_color
from riskflow.datasets import MaskFolder, MaskImage
from riskflow.mc_dropout import inference_model
from riskflow.model import BayesianSegNet
from workflow.job import load_job

REPO = Path(__file__).resolve().parents[1]
JOB = REPO / "configs/dubai.yaml"
DATA = REPO.parent / "shared/data/dubai-aerial"
FIGURES = REPO / "data/dubai/figures"


@dataclass
class Setup:
    """What both benchmarks need: class names, cost table, metres per pixel, model (inference copy), test images."""

    names: list[str]
    lut: np.ndarray
    pixel_size: float
    seed: int
    samples: int
    precision: str
    model: BayesianSegNet
    meta: dict
    images: list[MaskImage]
    tile: int


def setup(data: Path = DATA, precision: str = "auto", tile: int = 6) -> Setup:
    """Everything from configs/dubai.yaml (classes, colours, costs, seed, T, model) and one tile of `data`.

    Tile 6 is the test tile (report once per final setting), tile 5 the validation tile (choose on it).
    """
    job = load_job(JOB)
    names = [c.name for c in job.classes]
    table = {parse_color(c): names.index(n) for c, n in job.input.label_colors.items()}
    model, meta = load_checkpoint(job.model.checkpoint, classes=names)
    model = inference_model(model, "cpu", precision)
    test = MaskFolder(data / f"tile{tile}/images", data / f"tile{tile}/masks", table)
    return Setup(
        names=names,
        lut=class_costs(job.class_specs),
        pixel_size=job.input.nominal_grid.pixel_size,
        seed=job.seed,
        samples=job.inference.samples,
        precision=model.inference[1],
        model=model,
        meta=meta,
        images=test.images,
        tile=tile,
    )
