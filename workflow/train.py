"""`riskflow train`: a segmentation network from the job's training sources into DIR/model.pt, then calibrated."""

from __future__ import annotations

import json
import time
from pathlib import Path

from riskflow.classes import parse_color

from .infer import resolve_device
from .job import Job, JobError, TrainSource
from .rundir import write_json


def _sources(job: Job, entries: list[TrainSource], key: str, job_path: Path) -> list:
    from riskflow.datasets import GeoTiffPair, MaskFolder

    names = [c.name for c in job.classes]
    out = []
    for i, s in enumerate(entries):
        for p in (s.image, s.labels, s.images, s.masks):
            if p is not None and not Path(p).exists():
                raise JobError(f"{job_path}: train.{key}.{i}: {p} not found")
        if s.image is not None:
            out.append(GeoTiffPair(s.image, s.labels))
        else:
            if not job.train.mask_colors:
                raise JobError(f"{job_path}: train.mask_colors: needed to decode the colour masks in {s.masks}")
            colors = {parse_color(c): names.index(n) for c, n in job.train.mask_colors.items()}
            out.append(MaskFolder(s.images, s.masks, colors))
    return out


def train_job(job: Job, job_path: Path, out_dir: Path, *, quiet: bool = False) -> dict:
    """Train on the job's sources; keep the best checkpoint (validation mIoU) as out_dir/model.pt."""
    from riskflow.training import train

    t = job.train
    if t.arch.pretrained:  # before any data is read: the weights package is there and its tensors fit
        from riskflow.efficient_unet import EfficientUNet
        from riskflow.efficientnet import EncoderWeightsError, imagenet_encoder_state

        if t.arch.name != "efficientnet_lite0_unet":
            raise JobError(f"{job_path}: train.arch.pretrained: only efficientnet_lite0_unet has ImageNet weights")
        try:
            imagenet_encoder_state(EfficientUNet(len(job.classes)).encoder)
        except EncoderWeightsError as e:
            raise JobError(f"{job_path}: train.arch.pretrained: {e}") from None
    train_sources = _sources(job, t.data, "data", job_path)
    val_sources = _sources(job, t.validation, "validation", job_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    device = resolve_device(job.model.device if job.model else "auto")
    precision = job.model.precision if job.model else "auto"
    metrics = train(
        train_sources,
        val_sources,
        [c.name for c in job.classes],
        [list(c.color) for c in job.class_specs],
        arch=t.arch.keywords(),
        arch_name=t.arch.name,
        pretrained=t.arch.pretrained,
        freeze_blocks=t.freeze_blocks,
        epochs=t.epochs,
        batch_size=t.batch_size,
        window=t.window,
        lr=t.lr,
        seed=job.seed,
        out_path=out_dir / "model.pt",
        windows_per_epoch=t.windows_per_epoch,
        device=device,
        precision=precision,
        progress=not quiet,
        log=lambda record: print(json.dumps({"event": "epoch", **record}), flush=True) if quiet else None,
        max_class_weight=t.max_class_weight,
        class_weighting=t.class_weighting,
        weight_decay=t.weight_decay,
        patience=t.patience,
        jitter=t.jitter,
        scale=tuple(t.scale),
        half=t.half,
    )
    if t.calibrate:
        from riskflow.calibration import calibrate_checkpoint

        metrics["temperature"] = calibrate_checkpoint(
            out_dir / "model.pt", val_sources, t.calibrate, samples=job.inference.samples if job.inference else 20,
            seed=job.seed, device=device, precision=precision, half=t.half,
        )  # fmt: skip
    metrics = {"seconds": round(time.perf_counter() - t0, 1), **metrics}
    write_json(out_dir / "metrics.json", metrics)
    return metrics
