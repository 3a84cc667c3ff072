"""Training a segmentation network: class-weighted cross-entropy, AdamW, one-cycle schedule, early stopping.

The network is any of riskflow.perception.networks: the Bayesian SegNet learns its
input normalisation from the training pixels' per-channel mean/std; the
pretrained EfficientNet-Lite0 U-Net keeps the encoder's ImageNet scaling and
starts from its ImageNet weights (`pretrained`), with the stem and the first
`freeze_blocks` blocks frozen (weights and batch-norm statistics). Class
weights are median-frequency (SegNet), its square root (milder: a class-
weighted loss makes a network under-confident where it is sure), or none.
The learning rate follows a one-cycle cosine schedule; validation runs with
dropout off over whole images (`ValidationTiles`) after every epoch, the best
checkpoint by validation mIoU is kept and training stops after `patience`
epochs without a better one.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from riskflow.classes import NODATA_LABEL
from riskflow.perception.checkpoint import load_checkpoint, save_checkpoint
from riskflow.perception.datasets import (
    APPEARANCE_EFFECTS,
    RandomWindows,
    ValidationTiles,
    labelled_images,
    pixel_statistics,
)
from riskflow.perception.mc_dropout import resolve_precision
from riskflow.perception.networks import DEFAULT_ARCH, build_model
from riskflow.perception.scores import Scores
from riskflow.seeding import derive_seed

CLASS_WEIGHTINGS = ("median_frequency", "sqrt_median_frequency", "none")


def median_frequency_weights(class_counts: np.ndarray, cap: float | None = None) -> np.ndarray:
    """SegNet's class weights median(freq)/freq(c) from per-image pixel counts (N images, C classes).

    freq(c) = pixels of class c / total labelled pixels of the images where c
    occurs (Eigen & Fergus); classes that never occur get weight 0. `cap`
    bounds the weights: a class of a few hundred pixels would otherwise weigh
    hundreds of times the median and dominate the loss.
    """
    counts = np.asarray(class_counts, dtype=np.float64)
    totals = counts.sum(1, keepdims=True)
    present = counts > 0
    denom = (present * totals).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        freq = np.where(denom > 0, counts.sum(0) / denom, 0.0)
    if not (freq > 0).any():
        raise ValueError("the training labels hold no pixels of any class")
    med = np.median(freq[freq > 0])
    with np.errstate(divide="ignore"):
        weights = np.where(freq > 0, med / freq, 0.0)
    return weights if cap is None else np.minimum(weights, cap)


def class_weights(class_counts: np.ndarray, weighting: str, cap: float | None) -> np.ndarray:
    """Loss weights per class by `weighting` (one of CLASS_WEIGHTINGS); median frequency capped at `cap` first."""
    if weighting not in CLASS_WEIGHTINGS:
        raise ValueError(f"class weighting must be one of {CLASS_WEIGHTINGS}, got {weighting!r}")
    w = median_frequency_weights(class_counts, cap)
    if weighting == "none":
        return (w > 0).astype(np.float64)  # classes absent from training still weigh nothing
    return np.sqrt(w) if weighting == "sqrt_median_frequency" else w


def frozen_modules(model: torch.nn.Module, freeze_blocks: int) -> list[torch.nn.Module]:
    """The encoder's stem and first `freeze_blocks` blocks (pretrained U-Net only; nothing for a SegNet)."""
    encoder = getattr(model, "encoder", None)
    if encoder is None or freeze_blocks <= 0:
        return []
    return [encoder.stem, *encoder.blocks[:freeze_blocks]]


def start_from(model: torch.nn.Module, path) -> None:
    """Load the weights of checkpoint `path` into `model`; its architecture must be the model's."""
    source, _ = load_checkpoint(path)
    if source.arch != model.arch:
        raise ValueError(f"{path}: architecture {source.arch} is not the job's {model.arch}")
    model.load_state_dict(source.state_dict(), strict=True)


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def scores_summary(scores: Scores) -> dict:
    """Pixel accuracy, mIoU (over classes present in prediction or truth) and per-class IoU of a Scores."""
    iou = scores.iou()
    return {
        "pixel_accuracy": scores.pixel_accuracy(),
        "miou": float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan"),
        "per_class_iou": [float(v) for v in iou],
    }


def segmentation_metrics(pred: np.ndarray, target: np.ndarray, num_classes: int) -> dict:
    """Pixel accuracy, mIoU and per-class IoU of label arrays; target 255 = ignore."""
    scores = Scores(num_classes)
    scores.add(np.asarray(pred), np.asarray(target))
    return scores_summary(scores)


def _autocast(device: torch.device, precision: str):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


@torch.no_grad()
def validate(model: torch.nn.Module, tiles: ValidationTiles, device: torch.device, precision: str) -> dict:
    """Dropout-off metrics over every validation tile (padded to the model's multiple, then cropped)."""
    model.eval()
    scores = Scores(model.arch["num_classes"])
    m = model.multiple
    for pixels, labels in tiles:
        h, w = labels.shape
        pad = (0, -w % m, 0, -h % m)
        x = pixels[None].to(device)
        if any(pad):
            x = F.pad(x, pad, mode="reflect" if max(pad) < min(h, w) else "replicate")
        with _autocast(device, precision):
            pred = model(x)[0, :, :h, :w].argmax(0)
        scores.add(pred.to(torch.uint8).cpu().numpy(), labels.numpy().astype(np.uint8))
    return scores_summary(scores)


def train(
    train_sources: Sequence,
    val_sources: Sequence,
    class_names: Sequence[str],
    colors: Sequence[tuple[int, int, int]],
    *,
    arch: dict,
    arch_name: str = DEFAULT_ARCH,
    pretrained: bool = False,
    freeze_blocks: int = 0,
    epochs: int,
    batch_size: int,
    window: int,
    lr: float,
    seed: int,
    out_path,
    windows_per_epoch: int,
    device: str | torch.device = "cpu",
    precision: str = "auto",
    progress: bool = True,
    log: Callable[[dict], None] | None = None,
    max_class_weight: float | None = 10.0,
    class_weighting: str = "median_frequency",
    weight_decay: float = 0.0,
    patience: int | None = None,
    jitter: float = 0.0,
    scale: tuple[float, float] = (1.0, 1.0),
    appearance: float = 0.0,
    appearance_effects: Sequence[str] = APPEARANCE_EFFECTS,
    init=None,
    half: bool = False,
) -> dict:
    """Train network `arch_name` with keywords `arch`; keep the checkpoint of best validation mIoU at `out_path`.

    Sources are GeoTiffPair / MaskFolder / labelled images. `arch` holds the
    constructor's keywords except num_classes (and, for a SegNet, mean and
    std, set from the training pixels). `pretrained` starts the encoder from
    ImageNet. `log`, if given, receives each epoch's record.
    `max_class_weight` caps the median-frequency weights (None: uncapped, as
    in SegNet). `jitter`, `scale`, `appearance` and `appearance_effects` are RandomWindows' colour,
    scale and sensor/light augmentation; `init`, a checkpoint of the same architecture, starts the
    network from its weights (a longer schedule in stages; `pretrained` then does nothing); `half` stores the checkpoint in fp16. Returns {"best_epoch",
    "best", "history", "class_weights", "normalisation", "seconds", "stopped_early"}.
    """
    if len(class_names) != len(colors):
        raise ValueError(f"{len(class_names)} class names but {len(colors)} colours")
    device = torch.device(device)
    precision = resolve_precision(precision, device)
    num_classes = len(class_names)
    train_images, val_images = labelled_images(train_sources), labelled_images(val_sources)
    if not val_images:
        raise ValueError("no validation images")
    stats = pixel_statistics(train_images, num_classes)
    weights = class_weights(stats["class_counts"], class_weighting, max_class_weight)
    learns_normalisation = arch_name == DEFAULT_ARCH
    config = {
        "arch_name": arch_name, "pretrained": pretrained, "freeze_blocks": freeze_blocks,
        "epochs": epochs, "batch_size": batch_size, "window": window, "lr": lr, "seed": seed,
        "windows_per_epoch": windows_per_epoch, "precision": precision, "optimiser": "AdamW",
        "weight_decay": weight_decay, "schedule": "one-cycle cosine", "patience": patience,
        "augmentation": {"dihedral": True, "jitter": jitter, "scale": list(scale), "appearance": appearance,
                         "appearance_effects": list(appearance_effects)},
        "loss": f"cross-entropy, {class_weighting} class weights, ignore 255",
        "class_weights": weights.tolist(), "max_class_weight": max_class_weight,
        "init": None if init is None else {"file": Path(init).name, "sha256": file_sha256(init)},
        "train_images": [im.name for im in train_images], "val_images": [im.name for im in val_images],
    }  # fmt: skip
    meta = {
        "classes": [{"name": n, "color": [int(v) for v in c]} for n, c in zip(class_names, colors)],
        "normalisation": {"mean": stats["mean"], "std": stats["std"]} if learns_normalisation else "architecture's",
        "training": config,
        "input_colour": {"mean": stats["mean"], "std": stats["std"]},  # the reference of inference.adapt: colour
        # training pixels per class: the x axis of the paper's Fig. 4 (cross-entropy against frequency)
        "train_class_pixels": [int(v) for v in np.asarray(stats["class_counts"]).reshape(-1, num_classes).sum(0)],
    }
    windows = RandomWindows(
        train_images, window, windows_per_epoch, derive_seed(seed, "train", "windows"), jitter=jitter, scale=scale,
        appearance=appearance, appearance_effects=appearance_effects,
    )  # fmt: skip
    tiles = ValidationTiles(val_images)
    class_weight = torch.tensor(weights, dtype=torch.float32, device=device)
    history: list[dict] = []
    best: dict | None = None
    stale = 0
    start = time.perf_counter()
    # seeded initialisation and dropout, without touching the caller's global RNG state
    with torch.random.fork_rng(devices=[device.index or 0] if device.type == "cuda" else []):
        torch.manual_seed(derive_seed(seed, "train", "torch"))
        norm = {"mean": stats["mean"], "std": stats["std"]} if learns_normalisation else {}
        model = build_model(arch_name, num_classes, **{**arch, **norm})
        if init is not None:
            start_from(model, init)
        elif pretrained:
            model.load_imagenet_encoder()
        model = model.to(device)
        frozen = frozen_modules(model, freeze_blocks)
        for m in frozen:
            m.requires_grad_(False)
        params = [p for p in model.parameters() if p.requires_grad]
        optimiser = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
        steps = epochs * math.ceil(windows_per_epoch / batch_size)
        schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, lr, total_steps=steps, pct_start=0.1)
        for epoch in range(epochs):
            t0 = time.perf_counter()
            windows.set_epoch(epoch)
            model.train()
            for m in frozen:
                m.eval()  # frozen batch norm keeps its ImageNet statistics
            losses = []
            batches = DataLoader(windows, batch_size=batch_size, shuffle=False, num_workers=0)
            bar = tqdm(batches, desc=f"epoch {epoch + 1}/{epochs}", disable=not progress, leave=False)
            for pixels, labels in bar:
                pixels, labels = pixels.to(device), labels.to(device)
                with _autocast(device, precision):
                    logits = model(pixels)
                loss = F.cross_entropy(logits.float(), labels, weight=class_weight, ignore_index=NODATA_LABEL)
                if not torch.isfinite(loss):
                    continue  # a batch that is all ignore pixels
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
                schedule.step()
                losses.append(loss.item())
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
            t1 = time.perf_counter()
            val = validate(model, tiles, device, precision)
            record = {
                "epoch": epoch + 1,
                "train_loss": float(np.mean(losses)) if losses else float("nan"),
                "val": val,
                "train_seconds": t1 - t0,
                "seconds": time.perf_counter() - t0,
            }
            history.append(record)
            if best is None or val["miou"] > best["val"]["miou"]:
                best, stale = record, 0
                metrics = {"best_epoch": epoch + 1, "val": val, "history": history}
                save_checkpoint(out_path, model, {**meta, "metrics": metrics}, half=half)
            else:
                stale += 1
            if log is not None:
                log(record)
            if patience is not None and stale >= patience:
                break
    return {
        "best_epoch": best["epoch"] if best else None,
        "best": best["val"] if best else None,
        "history": history,
        "class_weights": weights.tolist(),
        "normalisation": meta["normalisation"],
        "seconds": time.perf_counter() - start,
        "stopped_early": len(history) < epochs,
    }
