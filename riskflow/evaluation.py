"""Evaluation against ground truth: segmentation scores, calibration, per-class cross-entropy, surprise,
and whether the risk the MC samples predict shows up on the ground (AUROC of P(blocked), assignments'
truth efficiency as a share of the best possible).

Everything accumulates block by block (confusion matrix, calibration bins,
per-class sums), so a mosaic of any size is scored in bounded memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .classes import NODATA_LABEL
from .risk import cvar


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


def path_label_costs(W: sp.csr_matrix, labels_at_pixels: np.ndarray, class_cost_lut: np.ndarray, pixel_size: float) -> np.ndarray:
    """(P,) cost in metres of each path under one label field (e.g. ground truth); inf where it crosses an impassable cell."""
    from .path_samples import sample_costs

    return sample_costs(W, labels_at_pixels[None], class_cost_lut, pixel_size)[:, 0]


def surprise(truth_cost: np.ndarray, predicted_cost: np.ndarray) -> np.ndarray:
    """Cost under ground-truth labels minus cost under the predicted labels along the same path (inf if blocked in truth)."""
    return np.asarray(truth_cost, float) - np.asarray(predicted_cost, float)


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of `score` flagging `positive` (the Mann–Whitney U over both sizes; ties count ½).

    NaN when either class is empty. How well an uncertainty measure ranks the
    pixels the network gets wrong above those it gets right.
    """
    from scipy.stats import rankdata

    score, positive = np.asarray(score, np.float64).ravel(), np.asarray(positive, bool).ravel()
    n_pos = int(positive.sum())
    n_neg = positive.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def truth_shares(truth: np.ndarray, best: np.ndarray, alpha: float) -> dict:
    """An assignment's truth efficiency as a share of the best possible, over scenarios.

    truth, best (n,): per scenario the ground-truth total efficiency of the assignment and
    the best any choice of candidates reaches (scenarios with best 0 are left out). Returns
    n, mean, worst and the lower-tail CVaR_α of the shares over the scenarios.
    """
    truth, best = np.asarray(truth, float), np.asarray(best, float)
    ok = best > 0
    x = truth[ok] / best[ok]
    if not x.size:
        return {"n": 0, "mean": float("nan"), "worst": float("nan"), "cvar": float("nan")}
    return {"n": int(x.size), "mean": float(x.mean()), "worst": float(x.min()), "cvar": float(cvar(x, alpha))}
