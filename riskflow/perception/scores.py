"""Segmentation scores against ground truth: confusion matrix, IoU, calibration (ECE) and per-class cross-entropy.

Everything accumulates block by block (confusion matrix, calibration bins,
per-class sums), so a mosaic of any size is scored in bounded memory; training
scores its validation tiles with the same sums.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from riskflow.classes import NODATA_LABEL


@dataclass
class Scores:
    """Running sums over blocks of (prediction, truth, confidence, NLL)."""

    num_classes: int
    bins: int = 15
    confusion: np.ndarray = field(init=False)
    bin_count: np.ndarray = field(init=False)
    bin_conf: np.ndarray = field(init=False)
    bin_correct: np.ndarray = field(init=False)
    nll_sum: np.ndarray = field(init=False)
    nll_count: np.ndarray = field(init=False)

    def __post_init__(self):
        c = self.num_classes
        self.confusion = np.zeros((c, c), np.int64)
        self.bin_count = np.zeros(self.bins, np.int64)
        self.bin_conf = np.zeros(self.bins)
        self.bin_correct = np.zeros(self.bins)
        self.nll_sum = np.zeros(c)
        self.nll_count = np.zeros(c, np.int64)

    def add(self, pred: np.ndarray, truth: np.ndarray, confidence: np.ndarray | None = None, nll: np.ndarray | None = None):
        """Add one block; pixels with nodata in prediction or truth (255) are skipped."""
        c = self.num_classes
        ok = (truth != NODATA_LABEL) & (pred != NODATA_LABEL) & (truth < c) & (pred < c)
        t, p = truth[ok].astype(np.int64), pred[ok].astype(np.int64)
        self.confusion += np.bincount(t * c + p, minlength=c * c).reshape(c, c)
        if confidence is not None:
            conf = confidence[ok].astype(np.float64)
            b = np.clip((conf * self.bins).astype(np.int64), 0, self.bins - 1)
            self.bin_count += np.bincount(b, minlength=self.bins)
            self.bin_conf += np.bincount(b, weights=conf, minlength=self.bins)
            self.bin_correct += np.bincount(b, weights=(t == p).astype(np.float64), minlength=self.bins)
        if nll is not None:
            v = nll[ok].astype(np.float64)
            good = np.isfinite(v)
            self.nll_sum += np.bincount(t[good], weights=v[good], minlength=c)
            self.nll_count += np.bincount(t[good], minlength=c)

    def iou(self) -> np.ndarray:
        """Per-class IoU (NaN for classes absent from both prediction and truth)."""
        tp = np.diag(self.confusion).astype(float)
        union = self.confusion.sum(0) + self.confusion.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, tp / union, np.nan)

    def pixel_accuracy(self) -> float:
        total = self.confusion.sum()
        return float(np.trace(self.confusion) / total) if total else float("nan")

    def ece(self) -> float:
        """Expected calibration error of the confidence (max mean probability) against correctness."""
        n = self.bin_count.sum()
        if not n:
            return float("nan")
        m = self.bin_count > 0
        gap = np.abs(self.bin_correct[m] - self.bin_conf[m]) / self.bin_count[m]
        return float((self.bin_count[m] / n * gap).sum())

    def class_xent(self) -> np.ndarray:
        """Per-class average cross-entropy −log P(true class) over the T samples (NaN without pixels)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.nll_count > 0, self.nll_sum / self.nll_count, np.nan)

    def summary(self, names: list[str]) -> dict:
        iou = self.iou()
        xent = self.class_xent()
        return {
            "pixel_accuracy": self.pixel_accuracy(),
            "miou": float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan"),
            "iou": {n: float(v) for n, v in zip(names, iou)},
            "ece": self.ece(),
            "class_xent": {n: float(v) for n, v in zip(names, xent)},
            "truth_pixels": {n: int(v) for n, v in zip(names, self.confusion.sum(1))},
            "calibration": {
                "bins": self.bins,
                "count": self.bin_count.tolist(),
                "confidence": (self.bin_conf / np.maximum(self.bin_count, 1)).tolist(),
                "accuracy": (self.bin_correct / np.maximum(self.bin_count, 1)).tolist(),
            },
        }
