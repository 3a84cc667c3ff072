"""Lower-tail CVaR of sampled efficiencies and the auxiliary function H of the SGA.

For S equally likely samples x and 0 < α ≤ 1, CVaR_α(x) is the mean of the
worst α fraction of the samples, the fractional atom at the boundary counted
exactly:  with αS = m + r (m integer, 0 ≤ r < 1) and x sorted ascending,
CVaR_α = (x_1 + … + x_m + r·x_{m+1}) / (αS).  It equals
max_τ H(x, τ) with H(x, τ) = τ − (1/α)·mean((τ − x)₊) (Rockafellar–Uryasev),
attained at τ = VaR_α(x) = x_{⌈αS⌉}, a sample value.
"""

from __future__ import annotations

import math

import numpy as np


def check_alpha(alpha: float) -> float:
    """α as a float, or ValueError unless 0 < α ≤ 1."""
    alpha = float(alpha)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    return alpha


def _tail_count(alpha: float, n: int) -> tuple[int, float]:
    """αn split into whole samples m and the fractional weight r of sample m+1."""
    a = alpha * n
    m = min(int(math.floor(a)), n)
    return m, a - m


def cvar(x: np.ndarray, alpha: float) -> np.ndarray | float:
    """Empirical lower-tail CVaR_α over the last axis of x (samples); O(S) per row."""
    alpha = check_alpha(alpha)
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    if n == 0:
        raise ValueError("cvar needs at least one sample")
    m, r = _tail_count(alpha, n)
    if m == n:
        total = x.sum(axis=-1)
    else:
        part = np.partition(x, m, axis=-1)
        total = part[..., :m].sum(axis=-1)
        if r > 0:  # (0 · -inf would be NaN for a whole-sample tail of blocked costs)
            total = total + r * part[..., m]
    out = total / (alpha * n)
    return float(out) if np.ndim(out) == 0 else out


def value_at_risk(x: np.ndarray, alpha: float) -> np.ndarray | float:
    """VaR_α = the ⌈αS⌉-th smallest sample over the last axis: the τ attaining CVaR_α."""
    alpha = check_alpha(alpha)
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    if n == 0:
        raise ValueError("value_at_risk needs at least one sample")
    m, r = _tail_count(alpha, n)
    k = min(m if r == 0.0 else m + 1, n) - 1
    out = np.partition(x, k, axis=-1)[..., k]
    return float(out) if np.ndim(out) == 0 else out


def H(f: np.ndarray, tau: np.ndarray | float, alpha: float) -> np.ndarray | float:
    """H(τ) = τ − (1/α)·mean_s (τ − f_s)₊ for samples f (S,), broadcast over an array of τ."""
    alpha = check_alpha(alpha)
    f = np.asarray(f, dtype=float)
    tau = np.asarray(tau, dtype=float)
    short = np.maximum(tau[..., None] - f, 0.0).mean(axis=-1)
    out = tau - short / alpha
    return float(out) if np.ndim(out) == 0 else out


def exact_cvar(f: np.ndarray, alpha: float) -> float:
    """CVaR_α(f) = max_τ H(f, τ) evaluated exactly: H at every sample value (sorted, cumulative sums)."""
    alpha = check_alpha(alpha)
    f = np.sort(np.asarray(f, dtype=float).ravel())
    n = f.size
    if n == 0:
        raise ValueError("exact_cvar needs at least one sample")
    below = np.cumsum(f)  # sum of the j+1 smallest
    count = np.arange(1, n + 1)
    h = f - (count * f - below) / (alpha * n)
    return float(h.max())
