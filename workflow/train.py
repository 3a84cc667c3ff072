"""`riskflow train`: a segmentation network from the job's training sources into DIR/model.pt, then calibrated and
given its novelty statistics (fitted on the training images); `--fit-novelty-only` adds those to an existing one."""

from __future__ import annotations

import json
import time
from pathlib import Path

from riskflow.classes import parse_color

from .infer import resolve_device
from .job import Job, JobError, TrainSource
from .rundir import write_json


def _sources(job: Job, entries: list[TrainSource], key: str, job_path: Path) -> list:
    from riskflow.perception import GeoTiffPair, MaskFolder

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
    from riskflow.perception import APPEARANCE_EFFECTS, train

    t = job.train
    if t.arch.pretrained:  # before any data is read: the weights package is there and its tensors fit
        from riskflow.perception import EncoderWeightsError, build_model, imagenet_encoder_state

        if not t.arch.name.startswith("efficientnet_"):
            raise JobError(f"{job_path}: train.arch.pretrained: only the efficientnet U-Nets have ImageNet weights")
        try:
            imagenet_encoder_state(build_model(t.arch.name, len(job.classes)).encoder)
        except EncoderWeightsError as e:
            raise JobError(f"{job_path}: train.arch.pretrained: {e}") from None
    if t.novelty.fit:  # before any data is read: the network has the layer novelty is to be fitted on
        check_novelty_layer(job, job_path)
    train_sources = _sources(job, t.data, "data", job_path)
    val_sources = _sources(job, t.validation, "validation", job_path)
    if t.calibrate:
        check_calibration_labels(job, val_sources, job_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    device = resolve_device(job.model.device if job.model else "auto")
    precision = job.model.precision if job.model else "auto"
    names = [c.name for c in job.classes]
    runs = []
    for i in range(t.members):  # a deep ensemble: member i from seed + i
        target = out_dir / ("model.pt" if t.members == 1 else f"member{i}.pt")
        runs.append(train(
            train_sources,
            val_sources,
            names,
            [list(c.color) for c in job.class_specs],
            arch=t.arch.keywords(),
            arch_name=t.arch.name,
            pretrained=t.arch.pretrained,
            freeze_blocks=t.freeze_blocks,
            epochs=t.epochs,
            batch_size=t.batch_size,
            window=t.window,
            lr=t.lr,
            seed=job.seed + i,
            out_path=target,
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
            appearance=t.appearance,
            appearance_effects=t.appearance_effects or APPEARANCE_EFFECTS,
            init=t.init,
            half=t.half,
        ))  # fmt: skip
    metrics = runs[0] if t.members == 1 else combine_members(
        [out_dir / f"member{i}.pt" for i in range(t.members)], out_dir / "model.pt", runs, half=t.half
    )  # fmt: skip
    if t.calibrate:
        from riskflow.perception import calibrate_checkpoint

        metrics["temperature"] = calibrate_checkpoint(
            out_dir / "model.pt", val_sources, t.calibrate, samples=job.inference.samples if job.inference else 20,
            seed=job.seed, device=device, precision=precision, half=t.half,
        )  # fmt: skip
    if t.novelty.fit:
        metrics["novelty"] = fit_novelty(job, out_dir / "model.pt", train_sources, device, precision)
    metrics = {"seconds": round(time.perf_counter() - t0, 1), **metrics}
    write_json(out_dir / "metrics.json", metrics)
    return metrics


def check_calibration_labels(job: Job, val_sources: list, job_path: Path) -> None:
    """train.calibrate fits temperatures on the validation images' labelled pixels: refuse, before training, a
    validation set without one (read once in strips; labels outside the class table are refused too)."""
    from riskflow.perception import labelled_images, pixel_statistics

    images = labelled_images(val_sources)
    try:
        counts = pixel_statistics(images, len(job.classes))["class_counts"]
    except ValueError as e:
        raise JobError(f"{job_path}: train.validation: {e}") from None
    if not counts.any():
        files = ", ".join(str(p) for s in job.train.validation for p in (s.labels, s.masks) if p is not None)
        raise JobError(f"{job_path}: train.calibrate: the validation labels ({files}) have no labelled pixel "
                       "(all 255 or colours outside train.mask_colors) to fit a temperature on; label some or drop train.calibrate")


def check_novelty_layer(job: Job, job_path: Path) -> None:
    """train.novelty.layer names a layer of the network train.arch builds (built on the meta device: no memory)."""
    import torch

    from riskflow.perception import NoveltyError, build_model, feature_count

    with torch.device("meta"):
        model = build_model(job.train.arch.name, len(job.classes), **job.train.arch.keywords())
    try:
        feature_count(model, job.train.novelty.layer)
    except NoveltyError as e:
        raise JobError(f"{job_path}: train.novelty.layer: {e}") from None


def fit_novelty(job: Job, checkpoint: Path, sources: list, device: str, precision: str) -> dict:
    """Fit the novelty statistics on the training `sources` into `checkpoint`; what metrics.json records of them."""
    from riskflow.perception import fit_novelty_checkpoint

    n = job.train.novelty
    t0 = time.perf_counter()
    stats = fit_novelty_checkpoint(
        checkpoint, sources, device=device, precision=precision, half=job.train.half,
        shrinkage=n.shrinkage, relative=n.relative, smoothing=n.smoothing, quantile=n.quantile, layer=n.layer,
    )  # fmt: skip
    return {"method": stats.method, "threshold": stats.threshold, "quantile": stats.quantile,
            "images": len(stats.fitted_on), "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip


def fit_novelty_only(job: Job, job_path: Path, out_dir: Path) -> dict:
    """`riskflow train JOB --fit-novelty-only`: novelty statistics for out_dir/model.pt, trained as it is."""
    from riskflow.perception import CheckpointError, NoveltyError, feature_count, load_checkpoint

    checkpoint = out_dir / "model.pt"
    try:
        feature_count(load_checkpoint(checkpoint, classes=[c.name for c in job.classes])[0], job.train.novelty.layer)
    except (CheckpointError, NoveltyError) as e:
        raise JobError(f"{job_path}: --fit-novelty-only: {e}") from None
    sources = _sources(job, job.train.data, "data", job_path)
    device = resolve_device(job.model.device if job.model else "auto")
    return fit_novelty(job, checkpoint, sources, device, job.model.precision if job.model else "auto")


def combine_members(paths: list[Path], out: Path, runs: list[dict], *, half: bool) -> dict:
    """The members' checkpoints as one deep-ensemble checkpoint at `out` (members' files removed); its metrics."""
    from riskflow.perception import ensemble_of, load_checkpoint, save_checkpoint

    loaded = [load_checkpoint(p) for p in paths]
    meta = {k: v for k, v in loaded[0][1].items() if k not in ("arch", "metrics", "temperature")}
    meta["members"] = [{"training": m["training"], "metrics": m["metrics"]} for _, m in loaded]
    save_checkpoint(out, ensemble_of([m for m, _ in loaded]), meta, half=half)
    for p in paths:
        p.unlink()
    return {"members": runs, "best": runs[0]["best"]}
