"""The adapt stage: the job's checkpoint fine-tuned on input.sparse_labels → model/adapted.pt, which infer then uses.

It sees the mosaic as infer does (input.scale, inference.adapt: colour), only the
window that holds the labels plus half an adapt window around it. Its record
(model/adapt.json: labels, pixels per class, held-out mIoU before and after, the
loss and validation curves) goes to MCAP and into the checkpoint's meta.
"""

from __future__ import annotations

import json

import numpy as np
from rasterio.windows import Window

from riskflow.classes import NODATA_LABEL

from .. import infer as infer_mod
from ..artefacts import ADAPTED
from ..checks import check_sparse_labels
from ..rundir import write_json
from ..run import Run, Stage, section

RECORD = "model/adapt.json"


def applies(job) -> bool:
    return job.input is not None and job.input.sparse_labels is not None


def mosaic_window(run: Run, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pixels (3, h, w) as the model sees them, labels, feature ids) of the labels' window plus a margin."""
    job, grid = run.job, run.grid
    m = job.adapt.window // 2
    r0, c0 = max(labels.row - m, 0), max(labels.col - m, 0)
    r1 = min(labels.row + labels.labels.shape[0] + m, grid.height)
    c1 = min(labels.col + labels.labels.shape[1] + m, grid.width)
    image, valid = infer_mod.read_window(str(run.mosaic), Window(c0, r0, c1 - c0, r1 - r0), scale=run.checked.scale)
    if job.inference.adapt == "colour":
        from riskflow.perception import apply_lut, load_checkpoint

        reference = job.inference.colour_reference(load_checkpoint(job.model.checkpoint)[1])
        lut = infer_mod.colour_table(str(run.mosaic), run.checked.scale, grid.height, grid.width, reference, job.inference.adapt_weight)
        image = np.where(valid, apply_lut(image, np.asarray(lut, np.uint8)), image)
    lab = np.full(image.shape[1:], NODATA_LABEL, np.uint8)
    feat = np.full(image.shape[1:], -1, np.int32)
    h, w = labels.labels.shape
    lab[labels.row - r0 : labels.row - r0 + h, labels.col - c0 : labels.col - c0 + w] = labels.labels
    feat[labels.row - r0 : labels.row - r0 + h, labels.col - c0 : labels.col - c0 + w] = labels.features
    lab[~valid], feat[~valid] = NODATA_LABEL, -1
    return image, lab, feat


def run(run: Run) -> tuple[list[str], dict]:
    from riskflow.perception import fine_tune, file_sha256, load_checkpoint, save_checkpoint

    job, a = run.job, run.job.adapt
    labels = run.checked.sparse_labels or check_sparse_labels(job, run.grid)
    image, lab, feat = mosaic_window(run, labels)
    model, meta = load_checkpoint(job.model.checkpoint, classes=[c.name for c in job.classes])
    run.progress.start("adapt", a.steps, unit="step")
    done = [0]

    def log(entry: dict) -> None:
        run.progress.advance(entry["step"] - done[0])
        done[0] = entry["step"]

    adapted, record = fine_tune(
        model, image, lab, feat, labels.feature_class, steps=a.steps, batch_size=a.batch_size, window=a.window, lr=a.lr,
        seed=job.seed, freeze_blocks=a.freeze_blocks, distill=a.distill, l2=a.l2, holdout=a.holdout,
        validate_every=a.validate_every, self_training=a.self_training, self_training_share=a.self_training_share,
        self_training_weight=a.self_training_weight, method=job.inference.uncertainty, samples=job.inference.samples,
        precision=job.model.precision, log=log,
    )  # fmt: skip
    run.progress.finish()
    source = {"file": str(job.input.sparse_labels), "sha256": file_sha256(job.input.sparse_labels),
              "attribute": job.input.sparse_labels_attribute, "window": [labels.row, labels.col, *labels.labels.shape]}  # fmt: skip
    record = {"labels": source, "classes": [c.name for c in job.classes], **record}
    summary = {k: v for k, v in record.items() if k not in ("curve", "validation")}
    meta = {k: v for k, v in meta.items() if k != "arch"}
    meta["temperature"] = {**(meta.get("temperature") or {}), **record["temperature"]}
    meta["adaptation"] = {"from": {"file": str(job.model.checkpoint), "sha256": file_sha256(job.model.checkpoint)}, **summary}
    path = run.dir.file(ADAPTED)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, adapted, meta)
    write_json(run.dir.file(RECORD), record)
    before, after = record["held_out_before"], record["held_out_after"]
    info = {
        "labelled_pixels": int(sum(record["pixels_per_class"])),
        "features": record["features"],
        "held_out_miou_before": before["miou"] if before else None,
        "held_out_miou_after": after["miou"] if after else None,
        "kept_step": record["kept_step"],
        "cpu_seconds": record["cpu_seconds"],
    }
    return [ADAPTED, RECORD], info


def settings(run: Run) -> tuple:
    job = run.job
    inference = section(job.inference)
    return (
        run.input_hash(job.input.sparse_labels),
        job.input.sparse_labels_attribute,
        job.input.sparse_labels_line_width_m,
        job.input.sparse_labels_point_radius_m,
        job.input.label_colors,
        section(job.adapt),
        run.input_hash(run.mosaic),
        run.input_hash(job.model.checkpoint),
        {k: inference[k] for k in ("uncertainty", "samples", "adapt", "adapt_weight", "adapt_reference")},
        job.seed,
        [c.name for c in job.classes],
        job.model.precision,
        section(job.input.nominal_grid),
        run.checked.scale,
    )


def record(run: Run) -> None:
    """The loss and held-out validation curves on /adapt/loss and /adapt/validation, and one log line."""
    rec = json.loads(run.dir.file(RECORD).read_text())
    for point in rec["curve"]:
        run.rec.json("/adapt/loss", point, "riskflow.AdaptStep")
    for point in rec["validation"]:
        run.rec.json("/adapt/validation", {k: v for k, v in point.items() if k != "per_class_iou"}, "riskflow.AdaptValidation")
    before, after = rec["held_out_before"], rec["held_out_after"]
    scores = f"held-out mIoU {before['miou']:.3f} → {after['miou']:.3f} (step {rec['kept_step']})" if before else "no held-out features"
    run.rec.log("adapt", "info", f"{sum(rec['pixels_per_class'])} labelled pixels in {rec['features']} features; {scores}")


STAGE = Stage("adapt", run, settings, record=record, applies=applies)
