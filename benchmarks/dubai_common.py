"""Shared set-up of the Dubai benchmarks: the job's class table, the trained model, its uncertainty method and the tile-6 test images."""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskflow.classes import class_costs, parse_color
from riskflow.perception import (
    MaskFolder,
    MaskImage,
    adapt_batchnorm,
    apply_lut,
    channel_quantiles,
    colour_lut,
    grid_windows,
    inference_model,
    load_checkpoint,
    mc_dropout,
    moments_lut,
    stored_temperature,
)
from workflow.job import load_job

REPO = Path(__file__).resolve().parents[1]
JOB = REPO / "configs/dubai.yaml"
DATA = REPO.parent / "shared/data/dubai-aerial"
FIGURES = REPO / "data/dubai/figures"


ADAPT = {  # test-time adaptation → the submodules whose batch norms AdaBN recomputes (None: all)
    "adabn": lambda meta: None,
    "adabn_encoder": lambda meta: ["encoder"],
    "adabn_frozen": lambda meta: ["encoder.stem", *(f"encoder.blocks.{i}" for i in range(meta["training"]["freeze_blocks"]))],
    "adabn_trained": lambda meta: [*(f"encoder.blocks.{i}" for i in range(meta["training"]["freeze_blocks"], 16)), "decoder"],
    "colour": None,  # the pipeline's inference.adapt: colour (channel mean/std)
    "colour_histogram": None,  # per-channel quantiles of the training tiles
}


def training_quantiles(data: Path = DATA, tiles=(1, 2, 3, 4)) -> np.ndarray:
    """(3, L) per-channel quantiles of every pixel of the training tiles (the colour-matching reference)."""
    if data not in _QUANTILES:
        images = [im for t in tiles for im in MaskFolder(data / f"tile{t}/images", data / f"tile{t}/masks", {}).images]
        pixels = np.concatenate([im.read(0, 0, *im.shape)[0].reshape(3, -1) for im in images], 1)
        _QUANTILES[data] = channel_quantiles(pixels)
    return _QUANTILES[data]


_QUANTILES: dict[Path, np.ndarray] = {}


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
    network: object  # the model as loaded, for test-time adaptation
    adapt: str  # the job's inference.adapt
    adapt_weight: float
    colour_reference: dict | None  # the job's inference.colour_reference
    data: Path

    def stats(self, image: np.ndarray, seed: int, samples: int | None = None, method: str | None = None,
              temperature: float | None = None, adapted: tuple | None = None, **kw):  # fmt: skip
        """The tile statistics of `image` by `method` (default: the job's), at the checkpoint's temperature for it;
        `adapted` = (model, colour table or None) from `adaptation` replaces the model and maps the image; by
        default the job's inference.adapt adapts to this image's grid windows, as the pipeline to its mosaic."""
        method = method or self.method
        if temperature is None:
            temperature = stored_temperature(self.meta, method)
        model, lut = adapted or self.adaptation(grid_windows(image), self.adapt, self.adapt_weight)
        if lut is not None:
            image = apply_lut(image, lut)
        return mc_dropout(
            model, image, samples or self.samples, seed, precision=self.precision, method=method,
            temperature=temperature, impassable=self.impassable, **kw,
        )  # fmt: skip

    def adaptation(self, windows: np.ndarray, adapt: str, weight: float = 1.0) -> tuple:
        """(inference model, colour table or None) adapted to `windows` (N, 3, h, w) by `adapt`: '+'-joined ADAPT
        names, "none" for the model as trained. Colour matching first, then AdaBN on the matched windows;
        `weight` w < 1 keeps (1 − w) of the trained batch-norm statistics and of the identity colour map."""
        parts = [] if adapt == "none" else adapt.split("+")
        if any(p not in ADAPT for p in parts):
            raise ValueError(f"adapt: {adapt!r} is not a '+'-joined choice of {list(ADAPT)}")
        lut = None
        if "colour" in parts or "colour_histogram" in parts:
            pixels = np.moveaxis(windows, 1, 0)
            if "colour" in parts:
                lut = moments_lut(pixels, self.colour_reference["mean"], self.colour_reference["std"], weight)
            else:
                matched = colour_lut(pixels, training_quantiles(self.data))
                lut = np.rint((1 - weight) * np.arange(256) + weight * matched).astype(np.uint8)
            windows = np.stack([apply_lut(w, lut) for w in windows])
        modules = [ADAPT[p](self.meta) for p in parts if not p.startswith("colour")]
        if not modules:
            return self.model, lut
        return inference_model(adapt_batchnorm(self.network, windows, modules[0], weight=weight), "cpu", self.precision), lut


def adapted_path(folder: Path, tile: int, image: str, share: float, seed: int) -> Path:
    """Where benchmarks/scribbles.py --save keeps the model adapted to one image's scribbles (dubai_risk.py --adapted)."""
    return folder / f"t{tile}_{Path(image).stem}_{share:g}_{seed}.pt"


def setup(
    data: Path = DATA, precision: str = "auto", method: str | None = None, checkpoint: Path | None = None, tile: int = 6
) -> Setup:
    """Everything from configs/dubai.yaml (classes, colours, costs, seed, T, model) and tile 6 of `data`.

    `checkpoint` replaces the job's model, `tile` the test tile (5: the validation tile, to choose by).
    """
    job = load_job(JOB)
    names = [c.name for c in job.classes]
    table = {parse_color(c): names.index(n) for c, n in job.input.label_colors.items()}
    network, meta = load_checkpoint(checkpoint or job.model.checkpoint, classes=names)
    model = inference_model(network, "cpu", precision)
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
        network=network,
        adapt=job.inference.adapt,
        adapt_weight=job.inference.adapt_weight,
        colour_reference=job.inference.colour_reference(meta),
        data=data,
    )


def adapted_setup(s, path: Path):
    """The setup with the model adapted to one image's scribbles (benchmarks/scribbles.py --save): its weights and
    its refitted temperature, everything else the job's."""
    network, meta = load_checkpoint(path, classes=s.names)
    return dataclasses.replace(s, network=network, meta=meta, model=inference_model(network, "cpu", s.precision),
                               temperature=stored_temperature(meta, s.method))  # fmt: skip


def hash_model(s) -> str:
    """A short hash of the model's weights, naming the cache entries of this model."""
    h = hashlib.blake2b(digest_size=6)
    for v in s.model.state_dict().values():
        h.update(v.float().numpy().tobytes())
    return h.hexdigest()
