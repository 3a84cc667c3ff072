"""Evaluation of the routes against ground truth: surprise, and whether the risk the MC samples predict shows
up on the ground (AUROC of P(blocked), assignments' truth efficiency as a share of the best possible).

The segmentation scores (IoU, calibration, cross-entropy) are riskflow.perception.scores.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from riskflow.assignment import cvar
from riskflow.planning import sample_costs


def path_label_costs(W: sp.csr_matrix, labels_at_pixels: np.ndarray, class_cost_lut: np.ndarray, pixel_size: float) -> np.ndarray:
    """(P,) cost in metres of each path under one label field (e.g. ground truth); inf where it crosses an impassable cell."""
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
