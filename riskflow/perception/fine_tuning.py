"""Fine-tuning a trained network on a few labels drawn on the mosaic it is to segment.

Sparse labels placed inside classes teach the prior of the scribbles, not the
image, and a network fitted to them alone forgets what it knew
(/work/shared/DESIGN.md, "Adapting to a mosaic from sparse labels"). So:
windows are centred on labelled pixels, the cross-entropy counts labelled
pixels only, the pretrained encoder's stem and first blocks stay frozen and
every batch norm keeps its statistics, and the unlabelled pixels of each window
are distilled towards the starting model's softmax (KL, weight `distill`);
an L2 pull to the starting weights (`l2`) is the other guard on offer. With
`self_training`, the starting model's most confident predictions of each class
in a batch (the `self_training_share` of its pixels) are pseudo-labels too.
Whole features (polygons, strokes) are held out, a share of each class's, for
early stopping (held-out mIoU, the starting model at step 0 included) and for
refitting the temperature of the job's uncertainty method.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from riskflow.classes import NODATA_LABEL
from riskflow.perception.calibration import fit_temperature
from riskflow.perception.mc_dropout import default_passes, inference_model, model_input, pass_logits, resolve_precision
from riskflow.perception.scores import Scores
from riskflow.perception.training import frozen_modules
from riskflow.seeding import derive_seed, numpy_rng


def held_out_features(feature_class: np.ndarray, share: float, seed: int) -> np.ndarray:
    """Which features (bool per feature) are held out: round(share·n) of each class's n features, at least one
    where a class has two or more and share > 0, never all of a class's."""
    held = np.zeros(len(feature_class), bool)
    rng = numpy_rng(seed, "adapt", "holdout")
    for cls in np.unique(feature_class):
        ids = np.flatnonzero(feature_class == cls)
        k = min(max(round(share * len(ids)), 1 if share > 0 else 0), len(ids) - 1)
        held[rng.permutation(ids)[:k]] = True
    return held


def adaptation_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    teacher: torch.Tensor | None = None,
    distill: float = 0.0,
    pseudo_share: float = 0.0,
    pseudo_weight: float = 0.0,
) -> tuple[torch.Tensor, dict]:
    """The loss of logits (B, C, h, w) against labels (B, h, w) (255 = unlabelled) and its terms.

    Cross-entropy on the labelled pixels only; `distill` · KL(teacher ‖ model) on the unlabelled ones (teacher:
    the starting model's logits); `pseudo_weight` · cross-entropy on the teacher's argmax where its confidence is
    in the top `pseudo_share` of the unlabelled pixels it gives that class in the batch.
    """
    labelled = labels != NODATA_LABEL
    terms = {"labelled": F.cross_entropy(logits, labels, ignore_index=NODATA_LABEL) if labelled.any() else logits.sum() * 0}
    free = ~labelled
    if teacher is not None and distill > 0 and free.any():
        p = teacher.softmax(1)
        kl = (p * (teacher.log_softmax(1) - logits.log_softmax(1))).sum(1)
        terms["distill"] = distill * kl[free].mean()
    if teacher is not None and pseudo_weight > 0 and free.any():
        conf, guess = teacher.softmax(1).max(1)
        pseudo = torch.full_like(labels, NODATA_LABEL)
        for c in guess[free].unique():
            mine = free & (guess == c)
            cut = torch.quantile(conf[mine].float(), 1 - pseudo_share)
            pseudo[mine & (conf >= cut)] = c
        terms["pseudo"] = pseudo_weight * F.cross_entropy(logits, pseudo, ignore_index=NODATA_LABEL)
    total = sum(terms.values())
    return total, {k: float(v.detach()) for k, v in terms.items()}


def validation_windows(held: np.ndarray, size: int, limit: int = 64) -> list[tuple[int, int]]:
    """Centres of ≤ `limit` size × size windows that cover the held-out pixels: each on the first held-out pixel
    (row-major) that no window covers yet."""
    left = held.copy()
    centres = []
    while left.any() and len(centres) < limit:
        r, c = np.argwhere(left)[0]
        centres.append((int(r), int(c)))
        r0, c0 = r - size // 2, c - size // 2
        left[max(r0, 0) : r0 + size, max(c0, 0) : c0 + size] = False
    return centres


class Windows:
    """Square windows of an image and its labels, padded by half a window (mirrored image, unlabelled pad)."""

    def __init__(self, image: np.ndarray, labels: np.ndarray, size: int):
        self.size, h = size, size // 2
        pad = ((h, size - h), (h, size - h))
        mode = "reflect" if min(image.shape[1:]) > size else "symmetric"
        self.image = np.pad(image, ((0, 0), *pad), mode=mode)
        self.labels = np.pad(labels, pad, constant_values=NODATA_LABEL)

    def at(self, r: int, c: int) -> tuple[np.ndarray, np.ndarray]:
        """The window centred on pixel (r, c) of the unpadded image."""
        s = self.size
        return self.image[:, r : r + s, c : c + s], self.labels[r : r + s, c : c + s]


def _dihedral(pixels: np.ndarray, labels: np.ndarray, rng: np.random.Generator):
    if rng.random() < 0.5:
        pixels, labels = pixels[:, :, ::-1], labels[:, ::-1]
    k = int(rng.integers(4))
    return np.rot90(pixels, k, axes=(1, 2)), np.rot90(labels, k)


@torch.no_grad()
def _held_out_logits(model: nn.Module, windows: Windows, corners, held: np.ndarray, method: str, samples: int,
                     seed: int, precision: str) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Per-pass logits (S, C, N) and labels (N,) of the held-out pixels, each counted once."""
    prepared = inference_model(model, "cpu", precision)
    passes = default_passes(method, model, samples)
    seen = np.zeros_like(held)
    zs, ys = [], []
    s = windows.size
    for k, (r, c) in enumerate(corners):
        pixels, labels = windows.at(r, c)
        mine = np.zeros((s, s), bool)
        r0, c0 = r - s // 2, c - s // 2  # the window's corner in the unpadded frame
        rs, cs = slice(max(r0, 0), r0 + s), slice(max(c0, 0), c0 + s)
        block = held[rs, cs] & ~seen[rs, cs]
        mine[rs.start - r0 : rs.start - r0 + block.shape[0], cs.start - c0 : cs.start - c0 + block.shape[1]] = block
        seen[rs, cs] |= block
        x = model_input(prepared, pixels)
        parts = sorted(pass_logits(prepared, x, passes, seed + k, method), key=lambda p: p[0][0])
        z = torch.cat([z for _, z in parts])[..., :s, :s]
        keep = torch.from_numpy(mine)
        zs.append(z[..., keep])
        ys.append(torch.from_numpy(np.ascontiguousarray(labels))[keep].long())
    return torch.cat(zs, -1), torch.cat(ys)


def held_out_scores(logits: torch.Tensor, labels: torch.Tensor, num_classes: int) -> dict:
    """mIoU over the classes present in the held-out labels, and pixel accuracy, of the mean-probability argmax."""
    pred = logits.softmax(1).mean(0).argmax(0).numpy().astype(np.uint8)
    scores = Scores(num_classes)
    scores.add(pred, labels.numpy().astype(np.uint8))
    present = scores.confusion.sum(1) > 0
    iou = scores.iou()
    return {"miou": float(np.mean(iou[present])), "pixel_accuracy": scores.pixel_accuracy(),
            "per_class_iou": [None if not p else float(v) for v, p in zip(iou, present)]}  # fmt: skip


def fine_tune(
    model: nn.Module,
    image: np.ndarray,
    labels: np.ndarray,
    features: np.ndarray,
    feature_class: np.ndarray,
    *,
    steps: int,
    batch_size: int,
    window: int,
    lr: float,
    seed: int,
    freeze_blocks: int = 3,
    distill: float = 1.0,
    l2: float = 0.0,
    holdout: float = 0.25,
    validate_every: int = 25,
    self_training: bool = False,
    self_training_share: float = 0.2,
    self_training_weight: float = 0.5,
    method: str = "none",
    samples: int = 1,
    precision: str = "auto",
    log: Callable[[dict], None] | None = None,
) -> tuple[nn.Module, dict]:
    """(adapted copy of `model`, record) from pixels (3, H, W) uint8 with sparse labels (H, W) (255 = unlabelled)
    and the feature each labelled pixel came from (H, W) (−1 = none; feature_class[i] is feature i's class).

    The record holds the held-out features, the loss and validation curves, the held-out scores of the starting
    and the kept model, the step kept and the temperature refitted for `method` (None without held-out pixels).
    """
    if window % model.multiple:
        raise ValueError(f"adapt window {window} is not a multiple of {model.multiple}")
    precision = resolve_precision(precision, "cpu")
    t0, cpu0 = time.perf_counter(), time.process_time()
    held_ids = held_out_features(feature_class, holdout, seed)
    held = (features >= 0) & held_ids[np.maximum(features, 0)]
    train_labels = np.where(held, NODATA_LABEL, labels).astype(np.uint8)
    windows = Windows(image, train_labels, window)
    truth = Windows(image, labels, window)
    centres = np.argwhere(train_labels != NODATA_LABEL)
    if not len(centres):
        raise ValueError("no labelled pixel left to train on after holding out features")
    corners = validation_windows(held, window)
    num_classes = model.arch["num_classes"]
    val_seed = derive_seed(seed, "adapt", "validate")
    student = copy.deepcopy(model).float()
    teacher = copy.deepcopy(model).float().eval().requires_grad_(False)
    start = [p.detach().clone() for p in student.parameters()]
    for m in frozen_modules(student, freeze_blocks):
        m.requires_grad_(False)
    params = [p for p in student.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=lr, weight_decay=0.0)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")

    def validate(step: int) -> dict | None:
        if not corners:
            return None
        z, y = _held_out_logits(student, truth, corners, held, "none", 1, val_seed, precision)
        return {"step": step, **held_out_scores(z, y, num_classes)}

    curve, val_curve = [], []
    best = validate(0)
    before = best
    best_state = copy.deepcopy(student.state_dict())
    if best is not None:
        val_curve.append(best)
    with torch.random.fork_rng():
        torch.manual_seed(derive_seed(seed, "adapt", "torch"))
        for step in range(1, steps + 1):
            rng = numpy_rng(seed, "adapt", "batch", step)
            picks = centres[rng.integers(len(centres), size=batch_size)]
            batch = [_dihedral(*windows.at(int(r), int(c)), rng) for r, c in picks]
            x = torch.from_numpy(np.stack([np.ascontiguousarray(p, np.float32) for p, _ in batch]))
            y = torch.from_numpy(np.stack([np.ascontiguousarray(l, np.int64) for _, l in batch]))
            student.train()
            for m in student.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()  # frozen statistics: a batch of a few windows would misestimate them
            with autocast:
                logits = student(x).float()
                teacher_logits = teacher(x).float() if distill > 0 or self_training else None
            loss, terms = adaptation_loss(logits, y, teacher_logits, distill,
                                          self_training_share if self_training else 0.0,
                                          self_training_weight if self_training else 0.0)  # fmt: skip
            if l2 > 0:
                pull = sum(((p - p0) ** 2).sum() for p, p0 in zip(student.parameters(), start) if p.requires_grad)
                loss = loss + l2 * pull
                terms["l2"] = float(l2 * pull.detach())
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            curve.append({"step": step, "loss": float(loss.detach()), **terms})
            if step % validate_every == 0 or step == steps:
                val = validate(step)
                if val is not None:
                    val_curve.append(val)
                    if val["miou"] > best["miou"]:
                        best, best_state = val, copy.deepcopy(student.state_dict())
                if log is not None:
                    log({"step": step, "loss": curve[-1]["loss"], "val": val})
    if best is not None:
        student.load_state_dict(best_state)
    student.eval()
    temperature = None
    if corners:
        z, y = _held_out_logits(student, truth, corners, held, method, samples, val_seed, precision)
        temperature = fit_temperature(z, y)
    counts = np.bincount(labels.ravel(), minlength=256)[:num_classes]
    held_counts = np.bincount(labels[held].ravel(), minlength=256)[:num_classes]
    record = {
        "features": int(len(feature_class)),
        "held_out_features": np.flatnonzero(held_ids).tolist(),
        "pixels_per_class": counts.tolist(),
        "held_out_pixels_per_class": held_counts.tolist(),
        "held_out_before": before,
        "held_out_after": best,
        "kept_step": best["step"] if best else steps,
        "temperature": {method: temperature} if temperature is not None else {},
        "curve": curve,
        "validation": val_curve,
        "seconds": round(time.perf_counter() - t0, 2),
        "cpu_seconds": round(time.process_time() - cpu0, 2),
        "settings": {"steps": steps, "batch_size": batch_size, "window": window, "lr": lr, "freeze_blocks": freeze_blocks,
                     "distill": distill, "l2": l2, "holdout": holdout, "self_training": self_training,
                     "self_training_share": self_training_share, "self_training_weight": self_training_weight,
                     "batch_norm": "frozen", "precision": precision},
    }  # fmt: skip
    return student, record
