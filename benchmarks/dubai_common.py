"""Shared set-up of the Dubai benchmarks: the job's class table, the trained model, its uncertainty method and the tile-6 test images."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskflow.calibration import stored_temperature
from riskflow.checkpoint import load_checkpoint
from riskflow.classes import class_costs, parse_color
from riskflow.datasets import MaskFolder, MaskImage
from riskflow.mc_dropout import inference_model, mc_dropout
from workflow.job import load_job

REPO = Path(__file__).resolve().parents[1]
JOB = REPO / "configs/dubai.yaml"
DATA = REPO.parent / "shared/data/dubai-aerial"
FIGURES = REPO / "data/dubai/figures"


@dataclass
class Setup:
    """What both benchmarks need: class names, cost table, metres per pixel, model (inference copy), test images,
    and the job's uncertainty method with the checkpoint's temperature for it."""

    names: list[str]
    lut: np.ndarray
    pixel_size: float
    seed: int
    samples: int
    precision: str
    model: object
    meta: dict
    images: list[MaskImage]
    tile: int
    method: str
    temperature: float
    impassable: list[int]

    def stats(self, image: np.ndarray, seed: int, samples: int | None = None, method: str | None = None,
              temperature: float | None = None, **kw):  # fmt: skip
        """The tile statistics of `image` by `method` (default: the job's), at the checkpoint's temperature for it."""
        method = method or self.method
        if temperature is None:
            temperature = stored_temperature(self.meta, method)
        return mc_dropout(
            self.model, image, samples or self.samples, seed, precision=self.precision, method=method,
            temperature=temperature, impassable=self.impassable, **kw,
        )  # fmt: skip


def setup(
    data: Path = DATA, precision: str = "auto", method: str | None = None, checkpoint: Path | None = None, tile: int = 6
) -> Setup:
    """Everything from configs/dubai.yaml (classes, colours, costs, seed, T, model) and tile 6 of `data`.

    `checkpoint` replaces the job's model, `tile` the test tile (5: the validation tile, to choose by).
    """
    job = load_job(JOB)
    names = [c.name for c in job.classes]
    table = {parse_color(c): names.index(n) for c, n in job.input.label_colors.items()}
    model, meta = load_checkpoint(checkpoint or job.model.checkpoint, classes=names)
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
        method=method or job.inference.uncertainty,
        temperature=stored_temperature(meta, method or job.inference.uncertainty),
        impassable=[i for i, c in enumerate(job.class_specs) if not np.isfinite(c.cost)],
    )
