"""Fallback routes (planning.fallback: probable_crossing): when the predicted map walls a vehicle off a demand,
the best route that may cross predicted-impassable ground, at a finite price that grows with its probability.

On the fallback map a cell costs (1 − p)·C(x) + p·penalty, p its mean impassable probability (p_impassable.tif),
C(x) its class cost where the prediction is passable and the dearest passable class's where it is not: a route
may cross ground the network thinks is water, paying most where it is most sure. Cells with p ≥ `sure` stay
walls (and nodata): a pair keeps no route only when every connection crosses ground the model is sure of.
The route is searched like any other (riskflow.planning.candidates) and then sampled like any other, so the
assignment sees its honest efficiencies: mostly blocked where p is high.
"""

from __future__ import annotations

import numpy as np

from riskflow.classes import NODATA_LABEL


def crossing_cost(label: np.ndarray, p_imp: np.ndarray, class_cost_lut: np.ndarray, penalty: float, sure: float) -> np.ndarray:
    """(H, W) float32 fallback cell costs (module notes); +inf where p_imp ≥ sure, p_imp is NaN or the label is nodata."""
    lut = np.asarray(class_cost_lut, dtype=np.float64)
    finite = lut[np.isfinite(lut)]
    top = finite.max() if finite.size else 1.0
    if not (np.isfinite(penalty) and penalty >= top):
        raise ValueError(f"fallback penalty must be finite and ≥ the dearest passable class cost {top:g}, got {penalty}")
    if not 0 < sure <= 1:
        raise ValueError(f"fallback sure level must be in (0, 1], got {sure}")
    own = np.where(np.isfinite(lut), lut, top).astype(np.float32)
    p = np.asarray(p_imp, dtype=np.float32)
    out = (1 - p) * own[label] + p * np.float32(penalty)
    out[~(p < sure) | (label == NODATA_LABEL)] = np.inf  # ~(p < sure): NaN too
    return out.astype(np.float32)


def metres_on(rows, cols, on: np.ndarray, pixel_size: float) -> float:
    """The metres of a path (cells rows, cols) on the cells where `on` is true: each step by its length and the share
    of its two ends on them."""
    on = np.asarray(on, dtype=np.float64)
    steps = np.hypot(np.diff(np.asarray(rows)), np.diff(np.asarray(cols)))
    return float((steps * (on[1:] + on[:-1]) / 2).sum() * pixel_size)


def crossing(rows, cols, impassable: np.ndarray, p_imp: np.ndarray, pixel_size: float) -> dict:
    """What a route crosses of predicted-impassable ground: {impassable_m, mean_p_impassable, at (row, col)}.

    impassable and p_imp are the route's cells' (predicted class impassable, mean impassable probability);
    metres count each step by its length and the share of its two ends on impassable ground; `at` is the
    crossed cell of highest p (None when the route crosses none).
    """
    rows, cols = np.asarray(rows), np.asarray(cols)
    on = np.asarray(impassable, dtype=bool)
    metres = metres_on(rows, cols, on, pixel_size)
    if not on.any():
        return {"impassable_m": 0.0, "mean_p_impassable": None, "at": None}
    idx = np.flatnonzero(on)
    p = np.asarray(p_imp, dtype=np.float64)[idx]
    k = int(idx[np.argmax(np.nan_to_num(p, nan=-1.0))])
    mean = float(np.nanmean(p)) if np.isfinite(p).any() else None
    return {"impassable_m": round(metres, 2), "mean_p_impassable": None if mean is None else round(mean, 3),
            "at": (int(rows[k]), int(cols[k]))}  # fmt: skip
