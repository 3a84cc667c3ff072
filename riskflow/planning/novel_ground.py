"""Novel ground priced as uncertain (issue 27): where novelty (riskflow.perception.novelty) exceeds its threshold,
the network's class is a guess however confident it looks, so the planner should not trust it either way.

novelty_cost: a cost map plus weight · (novelty − threshold)⁺, so routes prefer familiar ground by a price that
grows with how unfamiliar the ground is (walls stay walls; familiar ground is unchanged).
novel_samples: the MC samples with each novel cell's class drawn from a broad prior (the training pixels' class
shares) instead of the network's samples: one draw per block of `block_px` cells and sample, so a novel stretch
blocks or not as a piece of ground would, not as independent pixels would.
"""

from __future__ import annotations

import numpy as np


def novelty_excess(novelty: np.ndarray, threshold: float = 1.0) -> np.ndarray:
    """(novelty − threshold)⁺, 0 where novelty is NaN (no data)."""
    return np.clip(np.nan_to_num(np.asarray(novelty, dtype=np.float32) - np.float32(threshold), nan=0.0), 0, None)


def novelty_cost(cost: np.ndarray, novelty: np.ndarray, weight: float, threshold: float = 1.0) -> np.ndarray:
    """cost + weight · (novelty − threshold)⁺ (float32; +inf stays +inf)."""
    if not (np.isfinite(weight) and weight >= 0):
        raise ValueError(f"novelty weight must be finite and ≥ 0, got {weight}")
    return (np.asarray(cost, dtype=np.float32) + np.float32(weight) * novelty_excess(novelty, threshold)).astype(np.float32)


def novel_samples(samples: np.ndarray, novelty: np.ndarray, prior: np.ndarray, rng: np.random.Generator,
                  threshold: float = 1.0, block_px: int = 8) -> np.ndarray:  # fmt: skip
    """(S, H, W) labels: `samples` with each cell whose novelty exceeds `threshold` drawn from `prior` (C,),
    one draw per sample and block of block_px × block_px cells."""
    prior = np.asarray(prior, dtype=np.float64)
    if prior.ndim != 1 or not np.isfinite(prior).all() or (prior < 0).any() or prior.sum() <= 0:
        raise ValueError("the class prior must be finite, ≥ 0 and not all 0")
    if block_px < 1:
        raise ValueError(f"block_px must be ≥ 1, got {block_px}")
    novel = np.nan_to_num(np.asarray(novelty, dtype=np.float32), nan=0.0) > threshold
    if not novel.any():
        return samples
    s, h, w = samples.shape
    draws = rng.choice(len(prior), size=(s, -(-h // block_px), -(-w // block_px)), p=prior / prior.sum())
    full = np.repeat(np.repeat(draws.astype(samples.dtype), block_px, axis=1), block_px, axis=2)[:, :h, :w]
    return np.where(novel[None], full, samples)
